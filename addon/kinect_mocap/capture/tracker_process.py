"""Run the open tracker (``kinect-mocap track``, ``tracker/``) as a child process, exactly as the native helper
is run (``helper_process.HelperProcess``: it prints ``LISTENING host port``, streams one client, is watched for
stalls and stopped with SIGTERM): MediaPipe or a camera driver failing never reaches Blender.

The tracker needs MediaPipe, which is not bundled (``TRACKER_INSTALL`` says what to install and where). The
Python that runs it is, in order: the explicit path (the panel's *Tracker Python*), $KINECT_MOCAP_TRACKER_PYTHON,
this checkout's ``.venv/bin/python``, then the Python running this code when it can import MediaPipe. It runs
the tracker of this very package (its parent folder put first on ``sys.path``), so the add-on's own copy of
the tracker is what runs. Pure Python, no bpy.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from .helper_process import EXIT_MEANINGS, HelperError, HelperProcess

TRACKER_PYTHON_ENV = "KINECT_MOCAP_TRACKER_PYTHON"
TRACKER_INSTALL = ("The open tracker needs MediaPipe in a CPython 3.11 or 3.12 (Blender's own Python cannot "
                   "install it from the panel): python3.11 -m venv ~/kinect-mocap-tracker && "
                   "~/kinect-mocap-tracker/bin/pip install mediapipe==0.10.21 opencv-contrib-python==4.11.0.86 "
                   "numpy==1.26.4, then set Tracker Python to ~/kinect-mocap-tracker/bin/python "
                   f"(or ${TRACKER_PYTHON_ENV})")


def _package_root() -> Path:
    return Path(__file__).resolve().parents[1]


def _can_import_mediapipe(python: str) -> bool:
    try:
        return subprocess.run([python, "-c", "import mediapipe, cv2"], capture_output=True, timeout=60).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def find_tracker_python(explicit: str | os.PathLike | None = None, check: bool = True) -> str:
    """The Python that runs the tracker (see the module docstring). Raises HelperError with TRACKER_INSTALL."""
    tried = []
    candidates = []
    if explicit:
        candidates.append(str(Path(explicit).expanduser()))
    elif os.environ.get(TRACKER_PYTHON_ENV):
        candidates.append(os.environ[TRACKER_PYTHON_ENV])
    else:
        venv = _package_root().parents[1] / ".venv" / "bin" / "python"
        candidates += [str(venv), sys.executable]
    for c in candidates:
        tried.append(c)
        if Path(c).is_file() and os.access(c, os.X_OK) and (not check or _can_import_mediapipe(c)):
            return c
    raise HelperError(f"no Python with MediaPipe found (tried {', '.join(tried)}). {TRACKER_INSTALL}")


def tracker_command(python: str, source: str, *, port: int = 0, host: str = "127.0.0.1",
                    max_frames: int | None = None, every: int | None = None, monocular: bool = False,
                    hfov: float | None = None, preview_every: int | None = None, preview_width: int | None = None,
                    stall_timeout: float | None = None, parent_pid: int | None = None) -> list[str]:
    # -c with this package's parent on sys.path: the add-on's own copy of the tracker runs (an installed
    # extension is not on the child Python's path; PYTHONPATH would also leak into everything it imports).
    boot = (f"import sys; sys.path.insert(0, {str(_package_root().parent)!r}); "
            f"from {_package_root().name}.tracker.command import main; sys.exit(main(sys.argv[1:]))")
    cmd = [python, "-c", boot, str(source), "--port", str(int(port)), "--host", host, "-q"]
    for flag, value in (("--max-frames", max_frames), ("--every", every), ("--hfov", hfov),
                        ("--preview-every", preview_every), ("--preview-width", preview_width),
                        ("--stall-timeout", stall_timeout), ("--parent-pid", parent_pid)):
        if value is not None:
            cmd += [flag, str(value)]
    if monocular:
        cmd.append("--monocular")
    return cmd


# The tracker's exit codes where they differ from the helper's (tracker/sources.py EXIT_MEANINGS).
TRACKER_EXIT_MEANINGS = dict(EXIT_MEANINGS)
TRACKER_EXIT_MEANINGS.update({
    3: "no camera there (OpenNI2 device or webcam)", 6: "not a playable .oni recording with colour",
    8: "the source failed while running (unplugged, or stalled)", 9: "a video file OpenCV cannot open",
    10: "an RGB-D folder with missing or mismatched frames", 11: "depth images of another size than colour",
    12: "an image file that does not decode", 13: "MediaPipe (or OpenCV) is not installed",
})


class TrackerProcess(HelperProcess):
    """``HelperProcess`` running the tracker. ``source``: device URI / ``any`` / ``.oni`` / webcam index /
    video file / TUM folder; other settings as ``tracker_command``."""

    def __init__(self, source: str, *, python: str | os.PathLike | None = None, startup_timeout: float = 60.0,
                 no_data_seconds: float = 15.0, **settings):
        # Not HelperProcess.__init__'s helper lookup: set up the same state by hand, with our command.
        self.helper = Path(find_tracker_python(python))
        settings.setdefault("parent_pid", os.getpid())
        src = str(source)
        if not src.isdigit() and src != "any" and Path(src).expanduser().exists():
            src = str(Path(src).expanduser().resolve())
        self.command = tracker_command(str(self.helper), src, **settings)
        self.host = settings.get("host", "127.0.0.1")
        self._init_state(startup_timeout, no_data_seconds)

    def _init_state(self, startup_timeout, no_data_seconds):
        import threading
        from collections import deque
        from .helper_process import STARTING
        self.port = None
        self.startup_timeout = float(startup_timeout)
        self.no_data_seconds = float(no_data_seconds)
        self.state = STARTING
        self.message = "not started"
        self.killed_reason = None
        self._proc = None
        self._stderr = deque(maxlen=200)
        self._listening = threading.Event()
        # Re-entrant: HelperProcess.wait() holds it while _exit_message() reads the stderr tail under it
        # (with a plain Lock a non-zero exit seen by wait() deadlocks).
        self._lock = threading.RLock()
        self._stop_watch = threading.Event()
        self._threads = []

    def _exit_message(self, code):
        if code is None or code < 0:
            return super()._exit_message(code).replace("capture helper", "tracker")
        meaning = TRACKER_EXIT_MEANINGS.get(code, "unknown exit code")
        detail = self._last_error_line() if code != 0 else ""
        return f"tracker exited {code} ({meaning})" + (f": {detail}" if detail else "")


class StartingTracker:
    """The tracker started in a background thread, so the UI never waits for MediaPipe to load or a camera to
    open; a stand-in for the ``StreamClient`` (``client``) until the real one is connected.

    ``client`` answers ``state``/``message``/``header``/``drain()``/``latest_image()``/``close()`` at once
    ('connecting' while starting, 'error' with the tracker's own line when it could not start), and delegates to
    the real client once there; the object itself answers what the capture session asks of a helper
    (``running``, ``returncode``, ``message``, ``stop()``)."""

    def __init__(self, source: str, *, recorder=None, client_options: dict | None = None, **settings):
        import threading
        self.source = source
        self.process: TrackerProcess | None = None
        self.error: str | None = None
        self._real = None
        self._stopped = False
        self._lock = threading.Lock()
        self._recorder = recorder
        self._client_options = dict(client_options or {})
        self._settings = settings
        self.client = _ClientProxy(self)
        self._thread = threading.Thread(target=self._start, name="tracker-start", daemon=True)
        self._thread.start()

    def _start(self) -> None:
        try:
            proc = TrackerProcess(self.source, **self._settings)
            with self._lock:
                if self._stopped:
                    return
                self.process = proc
            proc.start()
            client = proc.connect(recorder=self._recorder, **self._client_options)
            with self._lock:
                if self._stopped:
                    client.close()
                    proc.stop()
                    return
                self._real = client
        except (HelperError, OSError, ValueError) as exc:
            self.error = str(exc)

    def wait_started(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return self._real is not None

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.running

    @property
    def returncode(self):
        return None if self.process is None else self.process.returncode

    @property
    def message(self) -> str:
        if self.error:
            return self.error
        return "starting the tracker" if self.process is None else self.process.message

    @property
    def host(self):
        return "127.0.0.1" if self.process is None else self.process.host

    @property
    def port(self):
        return None if self.process is None else self.process.port

    def stop(self, timeout: float = 3.0):
        with self._lock:
            self._stopped = True
            proc = self.process
        if self._real is not None:
            self._real.close()
        return None if proc is None else proc.stop(timeout)


class _ClientProxy:
    def __init__(self, owner: StartingTracker):
        self._owner = owner

    def __getattr__(self, name):
        real = self._owner._real
        if real is not None:
            return getattr(real, name)
        raise AttributeError(name)

    @property
    def state(self) -> str:
        real = self._owner._real
        if real is not None:
            return real.state
        return "error" if self._owner.error else "connecting"

    @property
    def message(self) -> str:
        real = self._owner._real
        return real.message if real is not None else self._owner.message

    @property
    def header(self):
        real = self._owner._real
        return None if real is None else real.header

    @property
    def bytes_received(self) -> int:
        real = self._owner._real
        return 0 if real is None else real.bytes_received

    @property
    def frames_received(self) -> int:
        real = self._owner._real
        return 0 if real is None else real.frames_received

    def drain(self):
        real = self._owner._real
        return [] if real is None else real.drain()

    def latest(self):
        real = self._owner._real
        return None if real is None else real.latest()

    def latest_image(self, kind):
        real = self._owner._real
        return None if real is None else real.latest_image(kind)

    def close(self) -> None:
        self._owner.stop()


# Per Tracker Python path: [lines (None until the first check ends), when last checked, a check running].
_hint_cache: dict = {}
# A failed check is redone this often while the panel is drawn, so the hint goes once MediaPipe is installed.
HINT_RECHECK_S = 10.0
HINT_LINES = ["The open tracker needs MediaPipe (not bundled). In a terminal:",
              "python3.11 -m venv ~/kinect-mocap-tracker",
              "~/kinect-mocap-tracker/bin/pip install mediapipe==0.10.21",
              "    opencv-contrib-python==4.11.0.86 numpy==1.26.4",
              "then set Tracker Python to ~/kinect-mocap-tracker/bin/python"]


def panel_hint(explicit: str | None) -> list[str]:
    """Lines for the panel when no Python with MediaPipe is found (checked in the background, so drawing
    the panel never waits, and again every HINT_RECHECK_S while it fails): what to install, and where."""
    import threading
    import time
    key = explicit or os.environ.get(TRACKER_PYTHON_ENV, "")
    entry = _hint_cache.setdefault(key, [None, -float("inf"), False])
    lines, checked, running = entry
    if not running and lines != [] and time.monotonic() - checked >= HINT_RECHECK_S:
        entry[2] = True

        def check():
            try:
                find_tracker_python(explicit or None)
                entry[0] = []
            except HelperError:
                entry[0] = list(HINT_LINES)
            finally:
                entry[1], entry[2] = time.monotonic(), False
        threading.Thread(target=check, daemon=True).start()
    return list(entry[0] or [])
