"""ctypes bindings to OpenNI2's C API, for what the add-on asks without streaming: which sensors are
plugged in (``list_devices``) and what an ``.oni`` recording holds (``oni_info``).

Streaming and tracking run in the native helper (``helper_process``), never here: these calls load
OpenNI2 and its drivers into the calling process, so keep them to quick queries (a USB driver that
misbehaves would take the caller with it; ``helper_process.list_devices_via_helper`` is the
out-of-process alternative). No bpy.

The library is Debian's ``libopenni2-0`` (``libOpenNI2.so.0``), or the file named by
$KINECT_MOCAP_OPENNI2. Layouts are those of OpenNI 2.2's OniCTypes.h (OniDeviceInfo 772 bytes).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

OPENNI2_ENV = "KINECT_MOCAP_OPENNI2"
ONI_API_VERSION = 2002

STATUS_OK, STATUS_TIME_OUT = 0, 102
SENSORS = {"ir": 1, "color": 2, "depth": 3}
_SENSOR_NAMES = {v: k for k, v in SENSORS.items()}
PIXEL_FORMATS = {100: "DEPTH_1_MM", 101: "DEPTH_100_UM", 102: "SHIFT_9_2", 103: "SHIFT_9_3", 200: "RGB888",
                 201: "YUV422", 202: "GRAY8", 203: "GRAY16", 204: "JPEG", 205: "YUYV"}
_PROP_HFOV, _PROP_VFOV, _PROP_VIDEO_MODE, _PROP_MAX_VALUE, _PROP_MIRRORING, _PROP_NUMBER_OF_FRAMES = 1, 2, 3, 4, 7, 8
_MAX_STR = 256


class OpenNIError(OSError):
    """OpenNI2 is missing, or refused a request; ``str()`` says which and why (OpenNI2's own words)."""


class _Version(ctypes.Structure):
    _fields_ = [("major", ctypes.c_int), ("minor", ctypes.c_int), ("maintenance", ctypes.c_int),
                ("build", ctypes.c_int)]


class _DeviceInfo(ctypes.Structure):
    _fields_ = [("uri", ctypes.c_char * _MAX_STR), ("vendor", ctypes.c_char * _MAX_STR),
                ("name", ctypes.c_char * _MAX_STR), ("usbVendorId", ctypes.c_uint16),
                ("usbProductId", ctypes.c_uint16)]


class _VideoMode(ctypes.Structure):
    _fields_ = [("pixelFormat", ctypes.c_int), ("resolutionX", ctypes.c_int), ("resolutionY", ctypes.c_int),
                ("fps", ctypes.c_int)]


class _SensorInfo(ctypes.Structure):
    _fields_ = [("sensorType", ctypes.c_int), ("numSupportedVideoModes", ctypes.c_int),
                ("pSupportedVideoModes", ctypes.POINTER(_VideoMode))]


assert ctypes.sizeof(_DeviceInfo) == 772 and ctypes.sizeof(_VideoMode) == 16 and ctypes.sizeof(_SensorInfo) == 16


@dataclass(frozen=True)
class DeviceInfo:
    uri: str
    vendor: str
    name: str
    usb_vendor_id: int
    usb_product_id: int


@dataclass(frozen=True)
class VideoMode:
    pixel_format: str
    width: int
    height: int
    fps: int


@dataclass
class StreamInfo:
    """One sensor stream of a device or recording."""
    sensor: str                      # "depth", "color" or "ir"
    mode: VideoMode                  # the current (for a recording: the recorded) mode
    supported_modes: list[VideoMode] = field(default_factory=list)
    frames: int | None = None        # recordings only: frames the file says it holds
    hfov_rad: float | None = None
    vfov_rad: float | None = None
    mirrored: bool | None = None
    max_value: int | None = None     # depth: the largest depth value the sensor reports


@dataclass
class OniInfo:
    path: Path
    device_name: str                 # the recording device's name, as the file states it
    streams: list[StreamInfo]

    def stream(self, sensor: str) -> StreamInfo | None:
        return next((s for s in self.streams if s.sensor == sensor), None)

    @property
    def duration_s(self) -> float | None:
        d = self.stream("depth")
        if d is None or not d.frames or not d.mode.fps:
            return None
        return d.frames / d.mode.fps


_lock = threading.RLock()
_lib: ctypes.CDLL | None = None
_initialized = False


def _library_candidates() -> list[str]:
    if os.environ.get(OPENNI2_ENV):
        return [os.environ[OPENNI2_ENV]]
    found = ctypes.util.find_library("OpenNI2")
    return [c for c in ("libOpenNI2.so.0", found, "libOpenNI2.so") if c]


def _load() -> ctypes.CDLL:
    global _lib
    if _lib is not None:
        return _lib
    errors = []
    for name in _library_candidates():
        try:
            lib = ctypes.CDLL(name)
            break
        except OSError as exc:
            errors.append(f"{name}: {exc}")
    else:
        raise OpenNIError("OpenNI2 is not installed (apt-get install libopenni2-0, or set "
                          f"${OPENNI2_ENV} to libOpenNI2.so): " + "; ".join(errors))
    c_int_p, c_void_pp = ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_void_p)
    sig = {
        "oniInitialize": (ctypes.c_int, [ctypes.c_int]),
        "oniGetVersion": (_Version, []),
        "oniGetExtendedError": (ctypes.c_char_p, []),
        "oniGetDeviceList": (ctypes.c_int, [ctypes.POINTER(ctypes.POINTER(_DeviceInfo)), c_int_p]),
        "oniReleaseDeviceList": (ctypes.c_int, [ctypes.POINTER(_DeviceInfo)]),
        "oniDeviceOpen": (ctypes.c_int, [ctypes.c_char_p, c_void_pp]),
        "oniDeviceClose": (ctypes.c_int, [ctypes.c_void_p]),
        "oniDeviceGetInfo": (ctypes.c_int, [ctypes.c_void_p, ctypes.POINTER(_DeviceInfo)]),
        "oniDeviceGetSensorInfo": (ctypes.POINTER(_SensorInfo), [ctypes.c_void_p, ctypes.c_int]),
        "oniDeviceCreateStream": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_int, c_void_pp]),
        "oniStreamDestroy": (None, [ctypes.c_void_p]),
        "oniStreamGetProperty": (ctypes.c_int, [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p, c_int_p]),
    }
    for fn, (restype, argtypes) in sig.items():
        f = getattr(lib, fn)
        f.restype, f.argtypes = restype, argtypes
    _lib = lib
    return lib


def _extended_error(lib) -> str:
    raw = lib.oniGetExtendedError()
    text = raw.decode("utf-8", "replace").strip() if raw else ""
    return f" ({text})" if text else ""


def _initialize() -> ctypes.CDLL:
    """OpenNI2, initialised once per process (and shut down at exit)."""
    global _initialized
    with _lock:
        lib = _load()
        if not _initialized:
            rc = lib.oniInitialize(ONI_API_VERSION)
            if rc != STATUS_OK:
                raise OpenNIError(f"OpenNI2 failed to initialise (status {rc}){_extended_error(lib)}")
            # Never oniShutdown(): Debian's 2.2.0.33 segfaults in it now and then (about 1 run in 8,
            # measured) after a recording was opened and closed; the process's exit frees everything.
            _initialized = True
        return lib


def openni_version() -> str:
    """The OpenNI2 runtime's version, e.g. '2.2.0.33'."""
    v = _load().oniGetVersion()
    return f"{v.major}.{v.minor}.{v.maintenance}.{v.build}"


def _text(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def list_devices() -> list[DeviceInfo]:
    """The sensors OpenNI2's drivers see now (empty when none is plugged in)."""
    lib = _initialize()
    with _lock:
        arr = ctypes.POINTER(_DeviceInfo)()
        count = ctypes.c_int(0)
        rc = lib.oniGetDeviceList(ctypes.byref(arr), ctypes.byref(count))
        if rc != STATUS_OK:
            raise OpenNIError(f"OpenNI2 could not list devices (status {rc}){_extended_error(lib)}")
        try:
            return [DeviceInfo(_text(arr[i].uri), _text(arr[i].vendor), _text(arr[i].name), arr[i].usbVendorId,
                               arr[i].usbProductId) for i in range(count.value)]
        finally:
            lib.oniReleaseDeviceList(arr)


def _prop(lib, stream, prop_id, ctype):
    value = ctype()
    size = ctypes.c_int(ctypes.sizeof(value))
    if lib.oniStreamGetProperty(stream, prop_id, ctypes.byref(value), ctypes.byref(size)) != STATUS_OK:
        return None
    return value


def _mode(vm: _VideoMode) -> VideoMode:
    return VideoMode(PIXEL_FORMATS.get(vm.pixelFormat, str(vm.pixelFormat)), vm.resolutionX, vm.resolutionY, vm.fps)


def oni_info(path) -> OniInfo:
    """What an OpenNI2 recording holds: its streams, their modes, frame counts and field of view,
    as OpenNI2's own file driver reads them (nothing is played). Raises ``FileNotFoundError`` for a
    missing file and ``OpenNIError`` naming the file for one OpenNI2 cannot open."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such recording")
    lib = _initialize()
    with _lock:
        dev = ctypes.c_void_p()
        rc = lib.oniDeviceOpen(str(p.resolve()).encode(), ctypes.byref(dev))
        if rc != STATUS_OK:
            raise OpenNIError(f"{p}: not a recording OpenNI2 can open (status {rc}){_extended_error(lib)}")
        try:
            info = _DeviceInfo()
            lib.oniDeviceGetInfo(dev, ctypes.byref(info))
            streams = []
            for sensor in ("depth", "color", "ir"):
                si = lib.oniDeviceGetSensorInfo(dev, SENSORS[sensor])
                if not si:
                    continue
                modes = [_mode(si.contents.pSupportedVideoModes[i]) for i in range(si.contents.numSupportedVideoModes)]
                stream = ctypes.c_void_p()
                if lib.oniDeviceCreateStream(dev, SENSORS[sensor], ctypes.byref(stream)) != STATUS_OK:
                    raise OpenNIError(f"{p}: its {sensor} stream cannot be opened{_extended_error(lib)}")
                try:
                    vm = _prop(lib, stream, _PROP_VIDEO_MODE, _VideoMode)
                    frames = _prop(lib, stream, _PROP_NUMBER_OF_FRAMES, ctypes.c_int)
                    hfov = _prop(lib, stream, _PROP_HFOV, ctypes.c_float)
                    vfov = _prop(lib, stream, _PROP_VFOV, ctypes.c_float)
                    mirror = _prop(lib, stream, _PROP_MIRRORING, ctypes.c_int)
                    max_value = _prop(lib, stream, _PROP_MAX_VALUE, ctypes.c_int)
                    streams.append(StreamInfo(
                        sensor, _mode(vm) if vm is not None else (modes[0] if modes else VideoMode("?", 0, 0, 0)),
                        modes, frames.value if frames is not None else None,
                        hfov.value if hfov is not None else None, vfov.value if vfov is not None else None,
                        bool(mirror.value) if mirror is not None else None,
                        max_value.value if max_value is not None and sensor == "depth" else None))
                finally:
                    lib.oniStreamDestroy(stream)
            return OniInfo(p, _text(info.name), streams)
        finally:
            lib.oniDeviceClose(dev)


# ----------------------------------------------------------------------------------------------
# Streaming colour and depth (for the open tracker, which runs in its own process: `kinect-mocap track`)

class _Frame(ctypes.Structure):
    _fields_ = [("dataSize", ctypes.c_int), ("data", ctypes.c_void_p), ("sensorType", ctypes.c_int),
                ("timestamp", ctypes.c_uint64), ("frameIndex", ctypes.c_int), ("width", ctypes.c_int),
                ("height", ctypes.c_int), ("videoMode", _VideoMode), ("croppingEnabled", ctypes.c_int),
                ("cropOriginX", ctypes.c_int), ("cropOriginY", ctypes.c_int), ("stride", ctypes.c_int)]


assert ctypes.sizeof(_Frame) == 80

_DEVICE_PROP_REGISTRATION, _DEVICE_PROP_PLAYBACK_SPEED, _DEVICE_PROP_PLAYBACK_REPEAT = 5, 100, 101
_REGISTRATION_DEPTH_TO_COLOR = 1


@dataclass
class StreamFrame:
    sensor: str               # "depth" or "color"
    timestamp_us: int
    frame_index: int
    pixels: "object"          # numpy: depth (H, W) uint16 mm, colour (H, W, 3) uint8 RGB


class OpenNIStreams:
    """Colour and depth of one OpenNI2 device or ``.oni`` recording, read with ``oniWaitForAnyStream``.

    A recording plays at ``playback_speed`` (OpenNI2's default 1.0, real time; slower speeds also deliver
    colour and depth together, while manual stepping with colour hangs) with repeat off; its end is reported as
    ``read()`` returning None after ``eof_timeout_s`` without a frame. A live device that delivers nothing
    for ``stall_timeout_s`` raises ``OpenNIError`` (unplugged). ``registered`` says whether the device
    registers depth to colour itself (IMAGE_REGISTRATION); otherwise map depth by the fields of view.
    """

    def __init__(self, uri: str, *, color: bool = True, stall_timeout_s: float = 5.0, eof_timeout_s: float = 1.5,
                 playback_speed: float = 1.0):
        import numpy as np   # noqa: F401 (numpy is needed by read())
        lib = _initialize()
        self._lib = lib
        self._extra_signatures(lib)
        self.uri = uri
        self.is_file = uri.lower().endswith(".oni")
        self.stall_timeout_s = float(stall_timeout_s)
        self.eof_timeout_s = float(eof_timeout_s)
        dev = ctypes.c_void_p()
        target = None if uri == "any" else uri.encode()
        rc = lib.oniDeviceOpen(target, ctypes.byref(dev))
        if rc != STATUS_OK:
            raise OpenNIError(f"{uri}: OpenNI2 cannot open it (status {rc}){_extended_error(lib)}")
        self._dev = dev
        info = _DeviceInfo()
        lib.oniDeviceGetInfo(dev, ctypes.byref(info))
        self.device_name = _text(info.name)
        if self.is_file:
            # Below 1.0 the player still delivers colour and depth together (measured: 9 of 10 frames tracked
            # at 0.2 where 1.0 gave 2 of 10); only manual stepping (-1) hangs with colour.
            speed, repeat = ctypes.c_float(float(playback_speed)), ctypes.c_int(0)
            self.playback_speed = float(playback_speed)
            lib.oniDeviceSetProperty(dev, _DEVICE_PROP_PLAYBACK_SPEED, ctypes.byref(speed), ctypes.sizeof(speed))
            lib.oniDeviceSetProperty(dev, _DEVICE_PROP_PLAYBACK_REPEAT, ctypes.byref(repeat), ctypes.sizeof(repeat))
        self.registered = False
        self.streams: dict[str, ctypes.c_void_p] = {}
        self.info: dict[str, StreamInfo] = {}
        for sensor in ("depth", "color") if color else ("depth",):
            if not lib.oniDeviceGetSensorInfo(dev, SENSORS[sensor]):
                continue
            s = ctypes.c_void_p()
            if lib.oniDeviceCreateStream(dev, SENSORS[sensor], ctypes.byref(s)) != STATUS_OK:
                raise OpenNIError(f"{uri}: its {sensor} stream cannot be opened{_extended_error(lib)}")
            vm = _prop(lib, s, _PROP_VIDEO_MODE, _VideoMode)
            hfov = _prop(lib, s, _PROP_HFOV, ctypes.c_float)
            vfov = _prop(lib, s, _PROP_VFOV, ctypes.c_float)
            mirror = _prop(lib, s, _PROP_MIRRORING, ctypes.c_int)
            self.info[sensor] = StreamInfo(sensor, _mode(vm) if vm is not None else VideoMode("?", 0, 0, 0), [],
                                           None, hfov.value if hfov else None, vfov.value if vfov else None,
                                           bool(mirror.value) if mirror is not None else None)
            self.streams[sensor] = s
        if "depth" not in self.streams and "color" not in self.streams:
            raise OpenNIError(f"{uri}: neither a colour nor a depth stream")
        if not self.is_file and "depth" in self.streams and "color" in self.streams:
            mode = ctypes.c_int(_REGISTRATION_DEPTH_TO_COLOR)
            self.registered = lib.oniDeviceSetProperty(dev, _DEVICE_PROP_REGISTRATION, ctypes.byref(mode),
                                                       ctypes.sizeof(mode)) == STATUS_OK
        self.frames_in_file = {}
        if self.is_file:
            for sensor, s in self.streams.items():
                n = _prop(lib, s, _PROP_NUMBER_OF_FRAMES, ctypes.c_int)
                self.frames_in_file[sensor] = n.value if n is not None else None
        self.started = False
        self._order = list(self.streams)
        self._handles = (ctypes.c_void_p * len(self._order))(*[self.streams[k].value for k in self._order])

    @staticmethod
    def _extra_signatures(lib) -> None:
        c_void_pp = ctypes.POINTER(ctypes.c_void_p)
        for fn, restype, argtypes in (
                ("oniStreamStart", ctypes.c_int, [ctypes.c_void_p]),
                ("oniStreamStop", None, [ctypes.c_void_p]),
                ("oniWaitForAnyStream", ctypes.c_int, [c_void_pp, ctypes.c_int, ctypes.POINTER(ctypes.c_int),
                                                       ctypes.c_int]),
                ("oniStreamReadFrame", ctypes.c_int, [ctypes.c_void_p, ctypes.POINTER(ctypes.POINTER(_Frame))]),
                ("oniFrameRelease", None, [ctypes.POINTER(_Frame)]),
                ("oniDeviceSetProperty", ctypes.c_int, [ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p,
                                                        ctypes.c_int])):
            f = getattr(lib, fn)
            f.restype, f.argtypes = restype, argtypes

    def start(self) -> None:
        """Start the streams (a recording starts playing now: open, then get ready, then start)."""
        if self.started:
            return
        for sensor, s in self.streams.items():
            if self._lib.oniStreamStart(s) != STATUS_OK:
                raise OpenNIError(f"{self.uri}: its {sensor} stream does not start{_extended_error(self._lib)}")
        self.started = True

    def read(self) -> StreamFrame | None:
        """The next frame of either stream; None at the end of a recording."""
        import time

        import numpy as np
        self.start()
        lib = self._lib
        waited = 0.0
        idx = ctypes.c_int(-1)
        while True:
            t0 = time.monotonic()
            rc = lib.oniWaitForAnyStream(self._handles, len(self._order), ctypes.byref(idx), 200)
            if rc == STATUS_OK:
                break
            if rc != STATUS_TIME_OUT:
                raise OpenNIError(f"{self.uri}: waiting for a frame failed (status {rc}){_extended_error(lib)}")
            waited += time.monotonic() - t0
            if self.is_file and waited >= self.eof_timeout_s:
                return None
            if not self.is_file and waited >= self.stall_timeout_s:
                raise OpenNIError(f"{self.uri}: no frame for {waited:.0f} s (unplugged?)")
        sensor = self._order[idx.value]
        fp = ctypes.POINTER(_Frame)()
        rc = lib.oniStreamReadFrame(self.streams[sensor], ctypes.byref(fp))
        if rc != STATUS_OK:
            raise OpenNIError(f"{self.uri}: reading a {sensor} frame failed (status {rc}){_extended_error(lib)}")
        try:
            f = fp.contents
            fmt = f.videoMode.pixelFormat
            w, h, stride = f.width, f.height, f.stride or 0
            raw = ctypes.string_at(f.data, f.dataSize)
            if sensor == "depth":
                if fmt not in (100, 101):
                    raise OpenNIError(f"{self.uri}: depth pixel format {PIXEL_FORMATS.get(fmt, fmt)} is not supported")
                row = stride // 2 if stride else w
                px = np.frombuffer(raw, dtype="<u2")[:row * h].reshape(h, row)[:, :w].copy()
                if fmt == 101:
                    px = px // 10
            else:
                if fmt != 200:
                    raise OpenNIError(f"{self.uri}: colour pixel format {PIXEL_FORMATS.get(fmt, fmt)} is not "
                                      "supported (RGB888 only)")
                row = stride // 3 if stride else w
                px = np.frombuffer(raw, dtype=np.uint8)[:row * h * 3].reshape(h, row, 3)[:, :w].copy()
            return StreamFrame(sensor, int(f.timestamp), int(f.frameIndex), px)
        finally:
            lib.oniFrameRelease(fp)

    def close(self) -> None:
        # Streams are stopped, nothing destroyed: teardown is where OpenNI2's drivers crash (native/README.md).
        for s in self.streams.values():
            self._lib.oniStreamStop(s)
        self.streams = {}
