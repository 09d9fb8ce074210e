"""Run the native capture helper (``kinect-mocap-helper``, native/) as a child process.

The helper talks to OpenNI2 and NiTE2 in its own process so that a driver crash or hang never
blocks Blender: Blender only reads a socket (``StreamClient``). This module finds the binary,
launches it with the configured NiTE2 path and device URI (or ``.oni`` file), waits for it to say
where it listens, keeps its stderr for the UI, and watches it: when no data has arrived for
``no_data_seconds`` it reports that and kills it. ``stop()`` asks it to finish cleanly (SIGTERM:
it sends its end record) and kills it if it does not. Pure Python, no bpy.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import threading
import time
from collections import deque
from pathlib import Path
from typing import Callable

HELPER_NAME = "kinect-mocap-helper"
HELPER_ENV = "KINECT_MOCAP_HELPER"

# The helper's exit codes (native/src/exit_codes.h, native/README.md).
EXIT_OK, EXIT_USAGE, EXIT_NO_DEVICE, EXIT_NITE_NOT_FOUND, EXIT_NITE_ABI, EXIT_BAD_ONI, EXIT_PORT_IN_USE, \
    EXIT_RUNTIME = 0, 2, 3, 4, 5, 6, 7, 8
EXIT_MEANINGS = {
    EXIT_OK: "finished cleanly",
    EXIT_USAGE: "bad helper command line",
    EXIT_NO_DEVICE: "no OpenNI2 device",
    EXIT_NITE_NOT_FOUND: "NiTE2 not found",
    EXIT_NITE_ABI: "NiTE2 library of the wrong version or ABI",
    EXIT_BAD_ONI: "not a playable .oni recording",
    EXIT_PORT_IN_USE: "port already in use",
    EXIT_RUNTIME: "OpenNI2/NiTE2 failed while running",
}

STARTING, RUNNING, EXITED, KILLED = "starting", "running", "exited", "killed"
RAW_RECORDING_CLOSE_SECONDS = 30.0


class HelperError(RuntimeError):
    """The helper could not be started or stopped with an error. ``code`` is its exit code (None
    when it never ran); ``str()`` is one line for the UI."""

    def __init__(self, message: str, code: int | None = None):
        super().__init__(message)
        self.code = code


def _package_root() -> Path:
    return Path(__file__).resolve().parents[1]


def candidate_paths() -> list[Path]:
    """Where ``find_helper`` looks, in order (after an explicit path and $KINECT_MOCAP_HELPER)."""
    pkg = _package_root()
    out = [pkg / "bin" / HELPER_NAME]
    repo = pkg.parents[1]   # addon/kinect_mocap -> the source checkout, when run from it
    out += [repo / "native" / "build" / HELPER_NAME, repo / "build" / "native" / HELPER_NAME]
    which = shutil.which(HELPER_NAME)
    if which:
        out.append(Path(which))
    return out


def find_helper(explicit: str | os.PathLike | None = None) -> Path:
    """The helper executable: ``explicit``, else $KINECT_MOCAP_HELPER, else the first of
    ``candidate_paths()`` that is an executable file. Raises ``FileNotFoundError`` naming every
    place tried."""
    tried: list[Path] = []
    if explicit:
        tried.append(Path(explicit))
    elif os.environ.get(HELPER_ENV):
        tried.append(Path(os.environ[HELPER_ENV]))
    else:
        tried.extend(candidate_paths())
    for p in tried:
        if p.is_file() and os.access(p, os.X_OK):
            return p
    raise FileNotFoundError(f"{HELPER_NAME} not found (build it: cmake -S native -B native/build && cmake --build "
                            f"native/build); looked at: " + ", ".join(str(p) for p in tried))


def helper_command(helper: Path, *, device: str | None = None, oni: str | os.PathLike | None = None,
                   nite: str | os.PathLike | None = None, port: int = 0, host: str = "127.0.0.1",
                   preview_every: int | None = None, preview_width: int | None = None, mirror: bool | None = None,
                   max_frames: int | None = None, smoothing: float | None = None,
                   stall_timeout: float | None = None, speed: float | None = None,
                   parent_pid: int | None = None, record_oni: str | os.PathLike | None = None) -> list[str]:
    """The argv that runs ``helper`` with these settings (exactly one of ``device`` / ``oni``).
    ``parent_pid``: the helper stops when that process is gone (``HelperProcess`` passes its own).
    ``record_oni``: device sources only, the raw depth (and colour) also go to that new .oni file
    through OpenNI2's recorder."""
    if (device is None) == (oni is None):
        raise ValueError("give exactly one of device= (an OpenNI2 URI or 'any') or oni= (a recording path)")
    cmd = [str(helper)]
    cmd += ["--device", str(device)] if device is not None else ["--oni", str(Path(oni).resolve())]
    if nite:
        cmd += ["--nite", str(Path(nite).expanduser())]
    cmd += ["--port", str(int(port)), "--host", host]
    for flag, value in (("--preview-every", preview_every), ("--preview-width", preview_width),
                        ("--max-frames", max_frames), ("--smoothing", smoothing),
                        ("--stall-timeout", stall_timeout), ("--speed", speed), ("--parent-pid", parent_pid)):
        if value is not None:
            cmd += [flag, str(value)]
    if mirror is not None:
        cmd += ["--mirror", "on" if mirror else "off"]
    if record_oni is not None:
        if device is None:
            raise ValueError("record_oni= needs a device source (a recording already is one)")
        cmd += ["--record-oni", str(Path(record_oni).expanduser().resolve())]
    return cmd


class HelperProcess:
    """One run of the helper. ``start()`` launches it and returns the port it listens on;
    ``watch(progress)`` starts the no-data watchdog; ``stop()`` ends it. ``state``, ``message``,
    ``returncode`` and ``stderr_tail()`` are what the UI shows. Settings are those of
    ``helper_command``; ``helper`` is a path or None to ``find_helper()``."""

    def __init__(self, *, helper: str | os.PathLike | None = None, startup_timeout: float = 20.0,
                 no_data_seconds: float = 5.0, **settings):
        self.helper = find_helper(helper)
        # If Blender dies, the helper stops by itself instead of holding the sensor.
        settings.setdefault("parent_pid", os.getpid())
        self.command = helper_command(self.helper, **settings)
        self.host = settings.get("host", "127.0.0.1")
        self.port: int | None = None
        self.startup_timeout = float(startup_timeout)
        self.no_data_seconds = float(no_data_seconds)
        if settings.get("record_oni"):
            # The helper closes its raw .oni (OpenNI2's recorder, then its in-place fix-up) before its end record:
            # seconds on a busy disk, with no data on the socket. Its own watchdog guards that call.
            self.no_data_seconds = max(self.no_data_seconds, RAW_RECORDING_CLOSE_SECONDS)
        self.state = STARTING
        self.message = "not started"
        self.killed_reason: str | None = None
        self._proc: subprocess.Popen | None = None
        self._stderr: deque[str] = deque(maxlen=200)
        self._listening = threading.Event()
        self._lock = threading.Lock()
        self._stop_watch = threading.Event()
        self._threads: list[threading.Thread] = []

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> int:
        """Launch and wait until the helper listens; returns the port. Raises ``HelperError`` (with
        the helper's exit code and its last error line) if it exits or stays silent first."""
        if self._proc is not None:
            raise HelperError("helper already started")
        self._proc = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True, bufsize=1, start_new_session=True)
        self.message = f"starting {self.helper.name}"
        for target, name in ((self._read_stdout, "stdout"), (self._read_stderr, "stderr")):
            t = threading.Thread(target=target, name=f"helper-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        deadline = time.monotonic() + self.startup_timeout
        while not self._listening.wait(0.05):
            if self._proc.poll() is not None:
                self._join_readers()
                self.state = EXITED
                self.message = self._exit_message(self._proc.returncode)
                raise HelperError(self.message, self._proc.returncode)
            if time.monotonic() > deadline:
                self._kill(f"the helper did not start listening within {self.startup_timeout:g} s")
                raise HelperError(self.message, None)
        self.state = RUNNING
        self.message = f"helper running (pid {self._proc.pid}), listening on {self.host}:{self.port}"
        return self.port

    def watch(self, progress: Callable[[], int], no_data_seconds: float | None = None) -> None:
        """Kill the helper when ``progress()`` (e.g. ``StreamClient.bytes_received``) has not changed
        for ``no_data_seconds``: a driver or NiTE2 hang the helper's own watchdog did not catch."""
        limit = self.no_data_seconds if no_data_seconds is None else float(no_data_seconds)

        def run():
            last, since = progress(), time.monotonic()
            while not self._stop_watch.wait(0.1):
                if self._proc is None or self._proc.poll() is not None:
                    return
                now_value = progress()
                if now_value != last:
                    last, since = now_value, time.monotonic()
                elif time.monotonic() - since > limit:
                    self._kill(f"no data from the capture helper for {limit:g} s: stopped it (pid {self._proc.pid})")
                    return

        t = threading.Thread(target=run, name="helper-watchdog", daemon=True)
        t.start()
        self._threads.append(t)

    def connect(self, **client_options):
        """A ``StreamClient`` on the helper's port, with the no-data watchdog on its byte count:
        the usual way to use a started helper. ``client_options`` go to ``StreamClient``."""
        from .client import StreamClient
        if self.port is None:
            raise HelperError("start() the helper before connecting to it")
        client = StreamClient(self.host, self.port, **client_options)
        self.watch(lambda: client.bytes_received)
        return client

    def stop(self, timeout: float = 3.0) -> int | None:
        """SIGTERM (the helper sends its end record and exits 0), then SIGKILL after ``timeout``.
        Returns the exit code; safe to call many times."""
        self._stop_watch.set()
        proc = self._proc
        if proc is None:
            return None
        if proc.poll() is None:
            try:
                proc.send_signal(signal.SIGTERM)
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self._kill(f"the helper did not stop within {timeout:g} s of SIGTERM: killed it")
            except ProcessLookupError:
                pass
        self.wait(timeout)
        return proc.returncode

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait for the helper to exit by itself; its exit code, or None on timeout."""
        if self._proc is None:
            return None
        try:
            self._proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None
        self._join_readers()
        # The message reads stderr under the lock itself: made before the lock is taken.
        message = self._exit_message(self._proc.returncode)
        with self._lock:
            if self.state != KILLED:
                self.state = EXITED
                self.message = message
        return self._proc.returncode

    def __enter__(self) -> "HelperProcess":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- what the UI reads ---------------------------------------------------------------------
    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc else None

    @property
    def returncode(self) -> int | None:
        return self._proc.poll() if self._proc else None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stderr_tail(self, n: int = 20) -> list[str]:
        with self._lock:
            return list(self._stderr)[-n:]

    # -- internals -----------------------------------------------------------------------------
    def _read_stdout(self) -> None:
        for line in self._proc.stdout:
            parts = line.split()
            if len(parts) == 3 and parts[0] == "LISTENING" and not self._listening.is_set():
                self.port = int(parts[2])
                self._listening.set()

    def _read_stderr(self) -> None:
        for line in self._proc.stderr:
            with self._lock:
                self._stderr.append(line.rstrip("\n"))

    def _join_readers(self) -> None:
        for t in self._threads[:2]:
            t.join(timeout=1.0)

    def _last_error_line(self) -> str:
        with self._lock:
            lines = list(self._stderr)
        for line in reversed(lines):
            if "error:" in line:
                return line.split("error:", 1)[1].strip()
        return lines[-1].strip() if lines else ""

    def _exit_message(self, code: int | None) -> str:
        if code is None:
            return "helper running"
        if code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = str(-code)
            return f"capture helper died of {name}" + (f": {self.killed_reason}" if self.killed_reason else "")
        meaning = EXIT_MEANINGS.get(code, "unknown exit code")
        detail = self._last_error_line() if code != EXIT_OK else ""
        return f"capture helper exited {code} ({meaning})" + (f": {detail}" if detail else "")

    def _kill(self, reason: str) -> None:
        proc = self._proc
        with self._lock:
            self.killed_reason = reason
            self.state = KILLED
            self.message = reason
        if proc is None or proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, signal.SIGKILL)   # its own session: OpenNI2's driver threads go with it
        except (ProcessLookupError, PermissionError):
            proc.kill()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            pass


def list_devices_via_helper(helper: str | os.PathLike | None = None, timeout: float = 15.0) -> list[dict]:
    """OpenNI2's device list, asked of the helper so that a misbehaving USB driver cannot take the
    caller's process with it. Each item: uri, vendor, name, usb_vendor_id, usb_product_id."""
    exe = find_helper(helper)
    try:
        run = subprocess.run([str(exe), "--list-devices"], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise HelperError(f"{exe.name} --list-devices did not answer within {timeout:g} s (a hung USB driver?)")
    if run.returncode not in (EXIT_OK, EXIT_NO_DEVICE):
        raise HelperError(f"{exe.name} --list-devices exited {run.returncode}: {run.stderr.strip()}", run.returncode)
    return [json.loads(line) for line in run.stdout.splitlines() if line.strip()]
