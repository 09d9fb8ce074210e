"""Frame sources for the tracker: colour (RGB uint8) with depth registered to the colour grid (uint16 mm) or
without, each frame with its source timestamp. No bpy.

``open_source(spec)`` picks the kind from SOURCE as ``kinect-mocap track`` takes it:

* an OpenNI2 device URI or ``any``, or a path ending in ``.oni``: colour and depth through the project's
  ctypes bindings (``capture.openni.OpenNIStreams``). Depth is mapped onto the colour grid by the two
  streams' recorded fields of view (or registered by the device, when it can); frames are paired by timestamp.
* a webcam index (``0``, ``1``...) or a video file: colour only, through OpenCV. A video's frames keep their
  presentation timestamps (a variable-frame-rate phone video keeps its true timing).
* a folder in the TUM RGB-D layout: ``rgb.txt`` and ``depth.txt`` ("timestamp_s filename" lines, ``#``
  comments), 8-bit ``rgb/*.png``, 16-bit ``depth/*.png`` on the colour grid with value = metres x depth_scale
  (0 = no reading), and ``camera.json`` ``{"fx","fy","cx","cy","width","height","depth_scale"}``; without it,
  Kinect v1's 525, 525, 319.5, 239.5 and 5000.

Bad input raises ``SourceError`` with one line naming the file or device and a distinct ``code`` (the exit
status of ``kinect-mocap track``, table ``EXIT_MEANINGS``).
"""
from __future__ import annotations

import json
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .pose import KINECT_V1, Intrinsics

EXIT_OK, EXIT_USAGE, EXIT_NO_DEVICE, EXIT_BAD_ONI, EXIT_PORT_IN_USE, EXIT_RUNTIME, EXIT_BAD_VIDEO, \
    EXIT_BAD_FOLDER, EXIT_DEPTH_SIZE, EXIT_CORRUPT_IMAGE, EXIT_NO_TRACKER = 0, 2, 3, 6, 7, 8, 9, 10, 11, 12, 13
EXIT_MEANINGS = {
    EXIT_OK: "finished cleanly",
    EXIT_USAGE: "bad command line, or an output that cannot be written",
    EXIT_NO_DEVICE: "no camera there: no OpenNI2 device at that URI, or a webcam index OpenCV cannot open",
    EXIT_BAD_ONI: "not a playable .oni recording (or one without a colour stream)",
    EXIT_PORT_IN_USE: "port already in use",
    EXIT_RUNTIME: "the source failed while running (camera unplugged, a driver or the tracker stalled)",
    EXIT_BAD_VIDEO: "a video file OpenCV cannot open or decode",
    EXIT_BAD_FOLDER: "an RGB-D folder with missing or mismatched frames (or a bad camera.json)",
    EXIT_DEPTH_SIZE: "depth images of another size than the colour images",
    EXIT_CORRUPT_IMAGE: "an image file that does not decode",
    EXIT_NO_TRACKER: "MediaPipe (or OpenCV) is not installed",
}

TUM_DEFAULT_DEPTH_SCALE = 5000.0
TUM_MAX_PAIR_DT_S = 0.02        # the TUM benchmark's own association tolerance


class SourceError(RuntimeError):
    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


@dataclass
class Frame:
    index: int                      # the source's own numbering (gaps = frames it dropped)
    timestamp_s: float              # the source's clock
    rgb: np.ndarray                 # (H, W, 3) uint8 RGB
    depth_mm: np.ndarray | None     # (H, W) uint16 mm on the colour grid, 0 = no reading; None: no depth
    arrival_s: float = field(default_factory=time.perf_counter)


class Source:
    kind = "?"
    description = ""                # the take header's "source"
    intrinsics: Intrinsics | None = None    # colour camera's, None: unknown (monocular field of view applies)
    has_depth = False
    mirrored = False
    nominal_fps = 30.0
    live = False
    dropped = 0                     # frames the source had and we never got (a slow reader on a live source)
    warning: str | None = None      # one line for the summary: the source ended oddly but not wrongly

    def extra(self) -> dict:
        return {"source_kind": self.kind}

    def frames(self):
        raise NotImplementedError

    def close(self) -> None:
        pass


# ----------------------------------------------------------------------------------------------
def fov_registration_map(depth_size, depth_fov_rad, color_size, color_fov_rad):
    """Index arrays (rows (Hc,), cols (Wc,)) into the depth image for every colour pixel, for two cameras
    on one axis with these fields of view (horizontal, vertical); -1 where the colour pixel sees outside
    the depth image. Nearest pixel, so a silhouette edge stays a real distance."""
    (wd, hd), (wc, hc) = depth_size, color_size
    (hfd, vfd), (hfc, vfc) = depth_fov_rad, color_fov_rad
    fxd, fyd = (wd / 2) / np.tan(hfd / 2), (hd / 2) / np.tan(vfd / 2)
    fxc, fyc = (wc / 2) / np.tan(hfc / 2), (hc / 2) / np.tan(vfc / 2)
    cols = np.round((np.arange(wc) - (wc - 1) / 2) / fxc * fxd + (wd - 1) / 2).astype(int)
    rows = np.round((np.arange(hc) - (hc - 1) / 2) / fyc * fyd + (hd - 1) / 2).astype(int)
    cols[(cols < 0) | (cols >= wd)] = -1
    rows[(rows < 0) | (rows >= hd)] = -1
    return rows, cols


def apply_registration(depth: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    out = depth[np.clip(rows, 0, None)[:, None], np.clip(cols, 0, None)[None, :]]
    out[(rows < 0)[:, None] | (cols < 0)[None, :]] = 0
    return out


class OpenNISource(Source):
    """An OpenNI2 device (URI or ``any``) or ``.oni`` recording: colour + depth paired by timestamp."""

    def __init__(self, uri: str, *, stall_timeout_s: float = 5.0, speed: float = 1.0):
        from ..capture import openni
        self.is_file = uri.lower().endswith(".oni")
        self.kind = "oni" if self.is_file else "openni2"
        self.live = not self.is_file
        code = EXIT_BAD_ONI if self.is_file else EXIT_NO_DEVICE
        if self.is_file:
            p = Path(uri)
            if not p.is_file():
                raise SourceError(f"{uri}: no such recording", EXIT_BAD_ONI)
            uri = str(p.resolve())
        try:
            self._streams = openni.OpenNIStreams(uri, stall_timeout_s=stall_timeout_s, playback_speed=speed)
        except openni.OpenNIError as exc:
            raise SourceError(str(exc), code) from exc
        self.speed = float(speed)
        s = self._streams
        self.description = f"{'oni' if self.is_file else 'openni2'}:{uri}"
        if "color" not in s.info:
            raise SourceError(f"{uri}: no colour stream (the tracker runs on colour; depth alone is not enough)",
                              code)
        c = s.info["color"]
        self.color_size = (c.mode.width, c.mode.height)
        self.nominal_fps = float(c.mode.fps or 30)
        self.mirrored = bool(c.mirrored)
        hfc, vfc = c.hfov_rad or np.radians(62.0), c.vfov_rad or np.radians(48.6)
        self.intrinsics = Intrinsics.from_hfov(*self.color_size, np.degrees(hfc), np.degrees(vfc))
        self.has_depth = "depth" in s.info
        self._reg = None
        if self.has_depth:
            d = s.info["depth"]
            self.depth_size = (d.mode.width, d.mode.height)
            if not s.registered or self.depth_size != self.color_size:
                hfd, vfd = d.hfov_rad or hfc, d.vfov_rad or vfc
                self._reg = fov_registration_map(self.depth_size, (hfd, vfd), self.color_size, (hfc, vfc))

    def extra(self) -> dict:
        s = self._streams
        out = {"source_kind": self.kind, "device_name": s.device_name, **({"playback_speed": self.speed}
                                                                          if self.is_file else {}),
               "color": {"width": self.color_size[0], "height": self.color_size[1],
                         "hfov_rad": s.info["color"].hfov_rad, "vfov_rad": s.info["color"].vfov_rad}}
        if self.has_depth:
            out["depth"] = {"width": self.depth_size[0], "height": self.depth_size[1],
                            "hfov_rad": s.info["depth"].hfov_rad, "vfov_rad": s.info["depth"].vfov_rad}
            out["registration"] = "device" if self._reg is None else "fields of view (nearest pixel)"
        return out

    def _register(self, depth):
        return depth if self._reg is None else apply_registration(depth, *self._reg)

    def frames(self):
        from ..capture import openni
        depths: deque = deque(maxlen=8)
        pending: deque = deque()
        # A recording numbers its frames from 1: frames it played before we read one are dropped too.
        last_index = 0 if self.is_file else None
        period_us = 1e6 / max(self.nominal_fps, 1.0)

        def emit(c, final=False):
            nonlocal last_index
            best = None
            if depths:
                best = min(depths, key=lambda d: abs(d.timestamp_us - c.timestamp_us))
                if abs(best.timestamp_us - c.timestamp_us) > 0.75 * period_us:
                    best = None
            if last_index is not None and c.frame_index > last_index + 1:
                self.dropped += c.frame_index - last_index - 1
            last_index = c.frame_index
            return Frame(c.frame_index, c.timestamp_us / 1e6, c.pixels,
                         self._register(best.pixels) if best is not None else None)

        while True:
            try:
                f = self._streams.read()
            except openni.OpenNIError as exc:
                raise SourceError(str(exc), EXIT_RUNTIME) from exc
            if f is None:
                break
            if f.sensor == "depth":
                depths.append(f)
            else:
                pending.append(f)
            # A colour frame is paired once a depth frame at or after it came (or it waited two periods).
            while pending and (not self.has_depth or (depths and depths[-1].timestamp_us >= pending[0].timestamp_us)
                               or (len(pending) > 1 and pending[-1].timestamp_us - pending[0].timestamp_us
                                   > 2 * period_us)):
                yield emit(pending.popleft())
        while pending:
            yield emit(pending.popleft())
        total = self._streams.frames_in_file.get("color")
        if self.is_file and total and last_index is not None and total > last_index:
            self.dropped += total - last_index      # played after the last frame we read

    def close(self) -> None:
        self._streams.close()


class VideoSource(Source):
    """A video file (every frame, presentation timestamps) or a webcam index (live, the newest frame)."""

    def __init__(self, spec: str):
        cv2 = self._cv2 = _import_cv2()
        self.live = spec.isdigit()
        self.kind = "webcam" if self.live else "video"
        if not self.live and not Path(spec).is_file():
            raise SourceError(f"{spec}: no such video file", EXIT_BAD_VIDEO)
        # OpenCV logs every backend it tried for a missing webcam (V4L2, obsensor...) on stderr; our one line
        # says it, so its log is silenced while opening.
        level = cv2.getLogLevel() if hasattr(cv2, "getLogLevel") else None
        if level is not None:
            cv2.setLogLevel(0)
        try:
            self._cap = cv2.VideoCapture(int(spec) if self.live else str(spec))
        finally:
            if level is not None:
                cv2.setLogLevel(level)
        if not self._cap.isOpened():
            if self.live:
                raise SourceError(f"webcam {spec}: OpenCV cannot open it (no camera at that index?)", EXIT_NO_DEVICE)
            raise SourceError(f"{spec}: OpenCV cannot open it as a video", EXIT_BAD_VIDEO)
        self.spec = spec
        self.description = f"webcam:{spec}" if self.live else f"video:{Path(spec).resolve()}"
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        self.nominal_fps = float(fps) if fps and 0 < fps < 1000 else 30.0
        self.frame_count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        self._first = None
        if not self.live:
            # The first frame decoded at open: a file OpenCV opens but cannot decode is one line before the model
            # loads and before a take is started; the frame is kept and tracked first.
            ok, bgr = self._cap.read()
            if not ok:
                self._cap.release()
                raise SourceError(f"{spec}: no frame decodes", EXIT_BAD_VIDEO)
            self._first = (bgr, self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0)

    def extra(self) -> dict:
        return {"source_kind": self.kind, "frames_reported": self.frame_count or None,
                "timestamps": "capture clock" if self.live else "the video's presentation timestamps"}

    def frames(self):
        cv2 = self._cv2
        if self.live:
            yield from self._live_frames()
            return
        index = 0
        while True:
            if self._first is not None:
                (bgr, t), self._first, ok = self._first, None, True
            else:
                ok, bgr = self._cap.read()
                t = self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
            if not ok:
                if index == 0:
                    raise SourceError(f"{self.spec}: no frame decodes", EXIT_BAD_VIDEO)
                # Containers estimate their count (a frame or two either way); far fewer is a cut-off file.
                if self.frame_count and index < 0.9 * self.frame_count - 2:
                    self.warning = (f"{self.spec}: its header says {self.frame_count} frames, {index} decoded "
                                    f"(a truncated or damaged file?)")
                break
            yield Frame(index, t, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), None)
            index += 1

    def _live_frames(self, stall_s: float = 5.0):
        """A grabber thread keeps the newest frame; frames replaced before they were read are dropped."""
        cv2 = self._cv2
        latest: list = [None]
        cond = threading.Condition()
        state = {"stop": False, "failed": False, "count": 0}

        def grab():
            while not state["stop"]:
                ok, bgr = self._cap.read()
                now = time.perf_counter()
                with cond:
                    if not ok:
                        state["failed"] = True
                        cond.notify_all()
                        return
                    if latest[0] is not None:
                        self.dropped += 1
                    latest[0] = (state["count"], time.monotonic(), bgr, now)
                    state["count"] += 1
                    cond.notify_all()

        th = threading.Thread(target=grab, daemon=True)
        th.start()
        try:
            while True:
                with cond:
                    if not cond.wait_for(lambda: latest[0] is not None or state["failed"], timeout=stall_s):
                        raise SourceError(f"webcam {self.spec}: no frame for {stall_s:.0f} s", EXIT_RUNTIME)
                    if latest[0] is None:
                        raise SourceError(f"webcam {self.spec}: stopped delivering frames (unplugged?)",
                                          EXIT_RUNTIME)
                    i, t, bgr, arrival = latest[0]
                    latest[0] = None
                yield Frame(i, t, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), None, arrival)
        finally:
            state["stop"] = True

    def close(self) -> None:
        self._cap.release()


def _read_list(path: Path) -> list[tuple[float, str]]:
    if not path.is_file():
        raise SourceError(f"{path}: missing (a TUM RGB-D folder has rgb.txt and depth.txt)", EXIT_BAD_FOLDER)
    out = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        try:
            if len(parts) < 2 or not np.isfinite(float(parts[0])):
                raise ValueError
            out.append((float(parts[0]), parts[1]))
        except ValueError:
            raise SourceError(f"{path}: line {n}: expected 'timestamp_s filename', got {line[:60]!r}",
                              EXIT_BAD_FOLDER) from None
    if not out:
        raise SourceError(f"{path}: lists no frame", EXIT_BAD_FOLDER)
    return out


def _check_camera(intr: Intrinsics, depth_scale: float) -> None:
    """Raises ValueError naming the first field no camera can have (NaN or infinite fields reached the take's
    header and ended in a traceback; a zero or negative focal length tracked nobody, silently)."""
    for name in ("fx", "fy", "cx", "cy"):
        if not np.isfinite(getattr(intr, name)):
            raise ValueError(f"{name} must be a finite number")
    for name in ("fx", "fy", "width", "height"):
        if getattr(intr, name) <= 0:
            raise ValueError(f"{name} must be > 0")
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise ValueError("depth_scale must be a finite number > 0")


def _time_ordered(listing: list[tuple[float, str]], path: Path) -> list[tuple[float, str]]:
    """A listing sorted by timestamp (TUM's own tools associate by time, not by line order; a take's timestamps
    must increase); two frames at one timestamp are refused, naming both."""
    out = sorted(listing, key=lambda e: e[0])
    for (t0, f0), (t1, f1) in zip(out, out[1:]):
        if t1 == t0:
            raise SourceError(f"{path}: {f0} and {f1} have the same timestamp {t0} (timestamps must differ)",
                              EXIT_BAD_FOLDER)
    return out


class TumSource(Source):
    """A TUM RGB-D folder: each colour frame paired with the depth frame nearest in time (within 20 ms)."""
    kind = "tum"
    has_depth = True

    def __init__(self, folder: str):
        cv2 = self._cv2 = _import_cv2()
        self.folder = Path(folder)
        self.description = f"tum:{self.folder.resolve()}"
        cam = self.folder / "camera.json"
        self.depth_scale = TUM_DEFAULT_DEPTH_SCALE
        self.intrinsics = KINECT_V1
        self.camera_source = "Kinect v1 defaults (no camera.json)"
        if cam.exists():
            try:
                if not cam.is_file():
                    raise ValueError("not a file")
                c = json.loads(cam.read_text())
                self.intrinsics = Intrinsics(float(c["fx"]), float(c["fy"]), float(c["cx"]), float(c["cy"]),
                                             int(c["width"]), int(c["height"]))
                self.depth_scale = float(c.get("depth_scale", TUM_DEFAULT_DEPTH_SCALE))
                _check_camera(self.intrinsics, self.depth_scale)
            except (ValueError, KeyError, TypeError, OverflowError) as exc:
                raise SourceError(f"{cam}: expected {{\"fx\",\"fy\",\"cx\",\"cy\",\"width\",\"height\","
                                  f"\"depth_scale\"}} numbers ({exc})", EXIT_BAD_FOLDER) from None
            self.camera_source = "camera.json"
        rgb = _time_ordered(_read_list(self.folder / "rgb.txt"), self.folder / "rgb.txt")
        depth = _time_ordered(_read_list(self.folder / "depth.txt"), self.folder / "depth.txt")
        for listing, name in ((rgb, "rgb.txt"), (depth, "depth.txt")):
            for t, f in listing:
                path = self.folder / f
                if not path.exists() or path.is_dir():     # not is_file(): a pipe or device may serve frames
                    raise SourceError(f"{self.folder / name}: lists {f} (t = {t}), which is missing",
                                      EXIT_BAD_FOLDER)
        dts = np.array([t for t, _ in depth])
        self.pairs = []
        for t, f in rgb:
            k = int(np.argmin(np.abs(dts - t)))
            if abs(dts[k] - t) > TUM_MAX_PAIR_DT_S:
                raise SourceError(f"{self.folder / 'rgb.txt'}: colour frame {f} (t = {t}) has no depth frame within "
                                  f"{TUM_MAX_PAIR_DT_S * 1000:.0f} ms in depth.txt (nearest: {depth[k][1]}, "
                                  f"t = {dts[k]})", EXIT_BAD_FOLDER)
            self.pairs.append((t, f, depth[k][1]))
        if len(rgb) > 1:
            span = rgb[-1][0] - rgb[0][0]
            self.nominal_fps = (len(rgb) - 1) / span if span > 0 else 30.0
        self._check_first_pair()

    def extra(self) -> dict:
        return {"source_kind": self.kind, "camera": self.camera_source, "depth_scale": self.depth_scale,
                "frames": len(self.pairs)}

    def _image(self, name: str, flags) -> np.ndarray:
        path = self.folder / name
        img = self._cv2.imread(str(path), flags)
        if img is None:
            raise SourceError(f"{path}: not a decodable image (corrupt or truncated PNG?)", EXIT_CORRUPT_IMAGE)
        return img

    def _check_first_pair(self) -> None:
        """The first pair read and checked at open (sizes, bit depth, camera.json's size), so a folder that is
        wrong throughout is one line before the model loads and before an empty take is left behind."""
        _, fr, fd = self.pairs[0]
        if all((self.folder / f).is_file() for f in (fr, fd)):     # a pipe is read only when tracked
            next(self._frames(self.pairs[:1]))

    def frames(self):
        yield from self._frames(self.pairs)

    def _frames(self, pairs):
        cv2 = self._cv2
        for i, (t, fr, fd) in enumerate(pairs):
            bgr = self._image(fr, cv2.IMREAD_COLOR)
            depth = self._image(fd, cv2.IMREAD_ANYDEPTH)
            if depth.dtype != np.uint16 or depth.ndim != 2:
                raise SourceError(f"{self.folder / fd}: expected a 16-bit single-channel depth PNG, got "
                                  f"{depth.dtype} with {1 if depth.ndim == 2 else depth.shape[2]} channels",
                                  EXIT_CORRUPT_IMAGE)
            if depth.shape != bgr.shape[:2]:
                raise SourceError(f"{self.folder / fd}: depth is {depth.shape[1]}x{depth.shape[0]} but its colour "
                                  f"frame {fr} is {bgr.shape[1]}x{bgr.shape[0]} (depth must be registered to the "
                                  "colour pixel grid)", EXIT_DEPTH_SIZE)
            if i == 0 and (self.intrinsics.width, self.intrinsics.height) != (bgr.shape[1], bgr.shape[0]) \
                    and self.camera_source == "camera.json":
                raise SourceError(f"{self.folder / 'camera.json'}: says {self.intrinsics.width}x"
                                  f"{self.intrinsics.height}, the images are {bgr.shape[1]}x{bgr.shape[0]}",
                                  EXIT_BAD_FOLDER)
            mm = np.round(depth.astype(np.float64) * (1000.0 / self.depth_scale))
            yield Frame(i, t, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), np.clip(mm, 0, 65535).astype(np.uint16))


def _import_cv2():
    """OpenCV, or the tracker's own 'not installed' line (exit 13) instead of a traceback: MediaPipe needs it
    anyway, and a Python with neither got an ImportError here before the model's own check."""
    try:
        import cv2
    except ImportError as exc:
        from .pose import INSTALL_HINT
        raise SourceError(f"OpenCV is not available ({exc}); {INSTALL_HINT}", EXIT_NO_TRACKER) from exc
    return cv2


VIDEO_SUFFIXES = {".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv", ".3gp"}


def open_source(spec: str, *, oni_speed: float = 1.0) -> Source:
    """SOURCE as ``kinect-mocap track`` takes it -> a Source (raises SourceError): ``any`` or an ``.oni`` path
    (OpenNI2; a recording plays at ``oni_speed``), a webcam index, a TUM folder, a video file; anything else is
    taken for an OpenNI2 device URI."""
    p = Path(spec)
    if spec == "any" or spec.lower().endswith(".oni"):
        return OpenNISource(spec, speed=oni_speed)
    if spec.isdigit():
        return VideoSource(spec)
    if p.is_dir():
        return TumSource(spec)
    if p.is_file():
        return VideoSource(spec)
    if p.suffix.lower() in VIDEO_SUFFIXES:
        raise SourceError(f"{spec}: no such video file", EXIT_BAD_VIDEO)
    return OpenNISource(spec)
