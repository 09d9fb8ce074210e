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
