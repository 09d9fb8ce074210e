"""Serve a take over TCP with the capture protocol, in real time: a stand-in for the native helper
and a camera, for the UI, the tests and demos without hardware.

Each client that connects gets the whole stream from the start: the take's header record, then its
frames (and images) paced by their timestamps divided by ``speed`` (0 = as fast as the socket
takes them: TCP back-pressure, so every frame exactly once), then an end record, then the server
closes that connection. With ``loop`` the take restarts instead of ending, timestamps and frame
indices continuing so time never runs backwards downstream.

    python -m kinect_mocap.capture.replay TAKE [--host H] [--port N] [--speed S] [--loop]
"""
from __future__ import annotations

import argparse
import socket
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

from ..core.take import (Take, TakeHeader, encode_end, encode_frame, encode_header, encode_image, read_take,
                         stream_order)

_CHUNK = 64 << 10   # at speed 0, records are sent in batches of about this many bytes


def _as_take(take) -> Take:
    if isinstance(take, Take):
        return take
    path = Path(take)
    from ..core.importers import load_any   # any importable recording can be replayed
    return load_any(path) if path.suffix.lower() != ".kmt" else read_take(path, load_images=True)


class ReplayServer:
    """A listening socket and a thread per connected client. ``port`` is the bound port (useful with
    port 0); ``stop()`` closes everything and waits for the threads."""

    def __init__(self, take, host: str = "127.0.0.1", port: int = 0, speed: float = 1.0, loop: bool = False):
        if speed < 0:
            raise ValueError(f"speed must be >= 0 (0 = as fast as possible), got {speed}")
        self.take = _as_take(take)
        self.speed = float(speed)
        self.loop = bool(loop)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._clients: set[socket.socket] = set()
        self._threads: list[threading.Thread] = []
        self.connections = 0
        self.frames_sent = 0
        self._listener = socket.create_server((host, port), reuse_port=False)
        self._listener.settimeout(0.2)
        self.host, self.port = self._listener.getsockname()[:2]
        # Frames in their own order, images merged in by time: the order every client receives.
        frames, images = self.take.frames, self.take.images
        self._order = [((frames[i] if is_frame else images[i]).timestamp_us, is_frame, i)
                       for is_frame, i in stream_order(frames, images)]
        self._accept_thread = threading.Thread(target=self._accept_loop, name=f"replay:{self.port}", daemon=True)
        self._accept_thread.start()

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    @property
    def active_clients(self) -> int:
        """Clients being served right now."""
        with self._lock:
            return len(self._clients)

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except socket.timeout:
                continue
            except OSError:
                break   # listener closed by stop()
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._clients.add(conn)
                self.connections += 1
                t = threading.Thread(target=self._serve, args=(conn,), name=f"replay:{self.port}:client",
                                     daemon=True)
                self._threads.append(t)
            t.start()

    def _records(self):
        """(timestamp_us, record bytes, is_frame) in stream order, forever when looping."""
        frames, images = self.take.frames, self.take.images
        if not self._order:
            return
        stamps = [ts for ts, _, _ in self._order]
        t_first = min(stamps)
        span = max(stamps) - t_first
        steps = [b[0] - a[0] for a, b in zip(self._order, self._order[1:]) if b[0] > a[0]]
        period = sorted(steps)[len(steps) // 2] if steps else 33_333
        index_span = (frames[-1].frame_index - frames[0].frame_index + 1) if frames else 0
        lap = 0
        while True:
            dt = lap * (span + period)
            di = lap * index_span
            for ts, is_frame, i in self._order:
                if is_frame:
                    f = frames[i]
                    if lap:
                        f = replace(f, timestamp_us=f.timestamp_us + dt, frame_index=f.frame_index + di)
                    yield ts + dt, encode_frame(f), True
                else:
                    im = images[i]
                    yield ts + dt, encode_image(im.kind, im.width, im.height, im.timestamp_us + dt, im.pixels), False
            if not self.loop:
                return
            lap += 1

    def _serve(self, conn: socket.socket) -> None:
        sent = 0
        try:
            header = self.take.header
            extra = dict(header.extra, replayed_by="kinect_mocap.capture.replay", speed=self.speed)
            conn.sendall(encode_header(TakeHeader(header.version, header.source, header.mirrored,
                                                  header.nominal_fps, header.created_utc, extra)))
            start = time.monotonic()
            t0 = self._order[0][0] if self._order else 0
            batch: list[bytes] = []
            size = 0
            for ts, record, is_frame in self._records():
                if self._stop.is_set():
                    return
                if self.speed > 0:
                    due = start + (ts - t0) * 1e-6 / self.speed
                    delay = due - time.monotonic()
                    if delay > 0 and self._stop.wait(delay):
                        return
                    conn.sendall(record)
                else:
                    batch.append(record)
                    size += len(record)
                    if size >= _CHUNK:
                        conn.sendall(b"".join(batch))
                        batch, size = [], 0
                sent += is_frame
                with self._lock:
                    self.frames_sent += is_frame
            batch.append(encode_end(sent))
            conn.sendall(b"".join(batch))
            conn.shutdown(socket.SHUT_WR)
        except OSError:
            pass   # the client went away: nothing to report on the server side
        finally:
            with self._lock:
                self._clients.discard(conn)
            conn.close()

    def stop(self) -> None:
        self._stop.set()
        try:
            self._listener.close()
        except OSError:
            pass
        with self._lock:
            clients = list(self._clients)
            threads = list(self._threads)
        for c in clients:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._accept_thread.join(timeout=5)
        for t in threads:
            t.join(timeout=5)

    def __enter__(self) -> "ReplayServer":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def serve_take(take, host: str = "127.0.0.1", port: int = 0, speed: float = 1.0, loop: bool = False) -> ReplayServer:
    """Start serving ``take`` (a ``Take`` or a path to any importable recording); returns at once."""
    return ReplayServer(take, host, port, speed, loop)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m kinect_mocap.capture.replay",
                                     description="Serve a take (or any importable skeleton recording) over TCP "
                                                 "with the kinect_mocap capture protocol, in real time.")
    parser.add_argument("take", metavar="TAKE", help="a .kmt take or a file kinect_mocap imports")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=0, help="TCP port (default 0: any free port, printed)")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed; 0 = as fast as possible")
    parser.add_argument("--loop", action="store_true", help="restart the take at its end instead of ending")
    args = parser.parse_args(argv)
    from ..core.importers import ImportFormatError
    from ..core.take import TakeFormatError
    try:
        if not Path(args.take).is_file():
            raise ValueError(f"{args.take}: no such file")
        server = serve_take(args.take, args.host, args.port, args.speed, args.loop)
    except (ValueError, OSError, ImportFormatError, TakeFormatError) as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 2
    print(f"replay: serving {args.take} ({len(server.take.frames)} frames) on {server.address}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
