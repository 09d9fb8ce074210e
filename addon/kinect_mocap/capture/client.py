"""Receive a capture stream (the native helper, or ``replay``) over TCP without ever blocking or
raising into the caller's UI loop.

A background thread reads the socket, decodes records with ``StreamDecoder`` and
  * appends every skeleton frame to the recorder first (when recording), so nothing captured is
    lost however slowly the UI drains,
  * then puts it in a bounded buffer that drops the oldest frames when full (counted),
  * and keeps the latest image of each kind for the viewport.
The caller polls ``latest()`` / ``drain()`` / ``latest_image()`` and reads ``state`` and
``message``: connecting -> streaming -> ended (the server sent its end record) | disconnected
(the connection dropped) | error (could not connect, or the stream is corrupt) | closed.
"""
from __future__ import annotations

import errno
import os
import select
import socket
import threading
import time
from collections import deque
from dataclasses import replace
from pathlib import Path

import struct

from ..core.take import (EndRecord, ImageRecord, RECORD_HEADER_SIZE, REC_END, REC_FRAME, REC_HEADER, REC_IMAGE,
                         SkeletonFrame, StreamDecoder, TakeFormatError, TakeHeader, TakeWriter)

CONNECTING, STREAMING, ENDED, DISCONNECTED, ERROR, CLOSED = (
    "connecting", "streaming", "ended", "disconnected", "error", "closed")
_RECV = 1 << 16
_PAYLOAD_LENGTH = struct.Struct("<I")   # a record header's payload length, at byte 4 (docs/take_format.md)


class StreamClient:
    """Connect to ``host:port`` and stream in the background.

    ``recorder`` is a ``TakeWriter`` (the caller owns it and closes it) or a path: a new take is
    created there when the stream's header arrives and closed when the stream stops (an existing
    file is refused at once, before connecting). ``record_images`` also stores image records.
    ``on_frame(frame, arrival, recorded)`` is called on the reader thread for every frame, after it
    was recorded (``arrival``: ``time.monotonic()`` when its bytes arrived): a session's counts and
    rates then cover every frame however slowly the UI drains. It must be quick and never raise.
    """

    def __init__(self, host: str, port: int, buffer_frames: int = 256, recorder=None, *,
                 record_images: bool = False, connect_timeout: float = 5.0, on_frame=None):
        if buffer_frames < 1:
            raise ValueError(f"buffer_frames must be >= 1, got {buffer_frames}")
        self.host, self.port = host, int(port)
        self.name = f"tcp://{host}:{self.port}"
        self.buffer_frames = int(buffer_frames)
        self.connect_timeout = float(connect_timeout)
        self.record_images = record_images
        self.on_frame = on_frame
        self._own_recorder_path: Path | None = None
        self._recorder: TakeWriter | None = None
        if isinstance(recorder, TakeWriter):
            self._recorder = recorder
        elif recorder is not None:
            p = Path(recorder)
            if p.exists():
                raise FileExistsError(f"{p}: refusing to record over an existing file")
            self._own_recorder_path = p
        self.recorder_error: str | None = None
        self.header: TakeHeader | None = None
        self.frames_received = 0
        self.frames_dropped = 0
        self.frames_recorded = 0
        self.bytes_received = 0
        self._state = CONNECTING
        self._message = f"connecting to {host}:{self.port}"
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._frames: deque[SkeletonFrame] = deque()
        self._latest: SkeletonFrame | None = None
        self._images: dict[str, ImageRecord] = {}
        self._stop = threading.Event()
        self._sock: socket.socket | None = None
        self._arrival = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=f"stream-client:{host}:{port}", daemon=True)
        self._thread.start()

    # -- what the UI reads ---------------------------------------------------------------------
    @property
    def state(self) -> str:
        return self._state

    @property
    def message(self) -> str:
        """One human-readable line: what the client is doing, or what went wrong."""
        with self._lock:
            msg = self._message
        if self.recorder_error:
            msg += f" (recording stopped: {self.recorder_error})"
        return msg

    @property
    def running(self) -> bool:
        return self._state in (CONNECTING, STREAMING)

    @property
    def recorder(self) -> TakeWriter | None:
        return self._recorder

    def latest(self) -> SkeletonFrame | None:
        """The newest frame received (drained or not), or None."""
        with self._lock:
            return self._latest

    def drain(self) -> list[SkeletonFrame]:
        """Every buffered frame, oldest first; the buffer is emptied."""
        with self._lock:
            out = list(self._frames)
            self._frames.clear()
        return out

    def latest_image(self, kind: str) -> ImageRecord | None:
        with self._lock:
            return self._images.get(kind)

    def wait_for_frames(self, count: int, timeout: float) -> bool:
        """Block until ``count`` frames have been received in total, or the stream stopped, or timeout."""
        with self._arrived:
            return self._arrived.wait_for(lambda: self.frames_received >= count or not self.running, timeout) \
                and self.frames_received >= count

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the stream to stop by itself; True if it has."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def close(self) -> None:
        """Stop and release everything; safe to call many times, from any thread."""
        self._stop.set()
        sock = self._sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=5)

    def __enter__(self) -> "StreamClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the reader thread ---------------------------------------------------------------------
    def _set(self, state: str, message: str) -> None:
        with self._arrived:
            self._state = state
            self._message = message
            self._arrived.notify_all()

    def _run(self) -> None:
        # The final state is published last, after the recording is closed: a caller that sees
        # "ended" may open the take at once and find it complete.
        final = (CLOSED, "closed")
        try:
            final = self._stream()
        except Exception as exc:  # a bug must still not kill the caller's UI: report it
            final = (ERROR, f"stream client failed: {type(exc).__name__}: {exc}")
        finally:
            if self._sock is not None:
                try:
                    self._sock.close()
                except OSError:
                    pass
            if self._own_recorder_path is not None and self._recorder is not None:
                try:
                    # A stream that stopped without its end record is recorded as cut off, with why.
                    cut = final[1] if final[0] in (DISCONNECTED, ERROR) else None
                    self._recorder.close(interrupted=cut)
                except OSError as exc:
                    self.recorder_error = f"{self._recorder.path}: {exc}"
            self._set(*final)

    def _stream(self) -> tuple[str, str]:
        """Connect and read until the stream stops; returns the final (state, message)."""
        decoder = StreamDecoder(self.name)
        pending = bytearray()   # received bytes the decoder has not yet passed as whole, sound records
        self._raw_base = 0
        try:
            sock = self._connect()
        except OSError as exc:
            return ERROR, f"cannot connect to {self.host}:{self.port}: {exc.strerror or exc}"
        if sock is None:
            return CLOSED, "closed before the stream started"
        self._sock = sock
        sock.settimeout(0.25)   # to notice close() even when the server is silent
        self._set(STREAMING, f"connected to {self.host}:{self.port}, waiting for the stream header")
        while not self._stop.is_set():
            try:
                data = sock.recv(_RECV)
            except socket.timeout:
                continue
            except OSError as exc:
                if self._stop.is_set():
                    break
                return DISCONNECTED, f"connection lost after {self.frames_received} frames: {exc.strerror or exc}"
            if not data:
                return self._end_of_data(decoder)
            self.bytes_received += len(data)
            self._arrival = time.monotonic()
            pending += data
            try:
                records = decoder.feed(data)
            except TakeFormatError as exc:
                self._deliver(exc.partial_records, self._sound_bytes(pending, decoder))
                return ERROR, f"corrupt stream after {self.frames_received} frames: {exc}"
            self._deliver(records, self._sound_bytes(pending, decoder))
            if decoder.ended:
                return ENDED, f"stream ended after {self.frames_received} frames"
        return CLOSED, f"closed after {self.frames_received} frames"

    def _connect(self) -> socket.socket | None:
        """A connected socket, or None if close() came first. Non-blocking with short waits, so
        close() from the UI never waits out a connect timeout."""
        deadline = time.monotonic() + self.connect_timeout
        last: OSError = TimeoutError(errno.ETIMEDOUT, "timed out")
        for family, kind, proto, _, address in socket.getaddrinfo(self.host, self.port, type=socket.SOCK_STREAM):
            sock = socket.socket(family, kind, proto)
            sock.setblocking(False)
            err = sock.connect_ex(address)
            while err in (errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY):
                if self._stop.is_set():
                    sock.close()
                    return None
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    err = errno.ETIMEDOUT
                    break
                _, writable, _ = select.select([], [sock], [], min(0.1, remaining))
                if writable:
                    err = sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err == 0:
                sock.setblocking(True)
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return sock
            sock.close()
            last = OSError(err, os.strerror(err))
        raise last

    def _end_of_data(self, decoder: StreamDecoder) -> tuple[str, str]:
        n = self.frames_received
        if self._stop.is_set():
            return CLOSED, f"closed after {n} frames"
        if decoder.pending_bytes:
            return DISCONNECTED, (f"server closed the connection after {n} frames, inside a record at stream "
                                  f"byte {decoder.offset} ({decoder.pending_bytes} bytes of it)")
        if decoder.header is None:
            return DISCONNECTED, "server closed the connection before sending a stream header"
        return DISCONNECTED, f"server closed the connection after {n} frames (no end-of-stream record)"

    def _sound_bytes(self, pending: bytearray, decoder: StreamDecoder) -> bytes:
        """The bytes of the records the decoder just passed (checksums verified), out of ``pending``."""
        n = decoder.offset - self._raw_base
        raw = bytes(pending[:n])
        del pending[:n]
        self._raw_base = decoder.offset
        return raw

    def _record_raw(self, raw: bytes) -> None:
        """Append the received records to the take as they came (no re-encoding: half the reader's
        work at full speed), except the stream's header (the take has its own, naming where it was
        recorded from), its end record (the take's writer writes its own on close) and, unless
        ``record_images``, image records."""
        if self.recorder_error is not None or not raw:
            return
        try:
            self._open_recorder()
            if self._recorder is None:
                return
            pos, end = 0, len(raw)
            while pos + RECORD_HEADER_SIZE <= end:
                rtype, length = raw[pos + 2], _PAYLOAD_LENGTH.unpack_from(raw, pos + 4)[0]
                size = RECORD_HEADER_SIZE + length
                if rtype == REC_FRAME:
                    self._recorder.append_record(raw[pos:pos + size], _is_frame=True)
                    self.frames_recorded += 1
                elif rtype not in (REC_HEADER, REC_END) and (rtype != REC_IMAGE or self.record_images):
                    self._recorder.append_record(raw[pos:pos + size])
                pos += size
        except (OSError, ValueError) as exc:
            self.recorder_error = str(exc)

    def _open_recorder(self) -> None:
        """The take is opened once the stream's header is known (it names where it was recorded from)."""
        if self._recorder is None and self._own_recorder_path is not None and self.header is not None:
            h = self.header
            self._recorder = TakeWriter(self._own_recorder_path, replace(
                h, extra=dict(h.extra, recorded_from=self.name)))

    def _record(self, rec) -> bool:
        """Append ``rec`` to the take; True if a frame was recorded."""
        if self.recorder_error is not None:
            return False
        try:
            self._open_recorder()
            if self._recorder is None:
                return False
            if isinstance(rec, SkeletonFrame):
                self._recorder.append(rec)
                self.frames_recorded += 1
                return True
            elif isinstance(rec, ImageRecord) and self.record_images:
                self._recorder.append_image(rec.kind, rec.width, rec.height, rec.timestamp_us, rec.pixels)
        except (OSError, ValueError) as exc:
            self.recorder_error = str(exc)
        return False

    def _deliver(self, records, raw: bytes | None = None) -> None:
        """Hand decoded ``records`` on; ``raw``: their bytes, recorded first, as they came (without
        it, each record is encoded again to be recorded)."""
        if raw is not None:
            for rec in records:
                if isinstance(rec, TakeHeader):
                    self.header = rec
            recorded_before = self.frames_recorded
            self._record_raw(raw)   # first: the recording never depends on the UI keeping up
            recorded_now = self.frames_recorded - recorded_before
        for rec in records:
            if isinstance(rec, TakeHeader):
                self.header = rec
                if raw is None:
                    self._record(rec)
                with self._arrived:
                    self._message = f"streaming from {self.host}:{self.port} ({rec.source or 'unnamed source'})"
            elif isinstance(rec, SkeletonFrame):
                if raw is None:
                    recorded = self._record(rec)   # first: the recording never depends on the UI keeping up
                else:
                    recorded = recorded_now > 0
                    recorded_now -= 1
                if self.on_frame is not None:
                    try:
                        self.on_frame(rec, self._arrival, recorded)
                    except Exception:   # a status figure must never stop the recording
                        self.on_frame = None
                with self._arrived:
                    if len(self._frames) >= self.buffer_frames:
                        self._frames.popleft()
                        self.frames_dropped += 1
                    self._frames.append(rec)
                    self._latest = rec
                    self.frames_received += 1
                    self._arrived.notify_all()
            elif isinstance(rec, ImageRecord):
                if raw is None:
                    self._record(rec)
                with self._lock:
                    self._images[rec.kind] = rec
            elif isinstance(rec, EndRecord):
                pass
