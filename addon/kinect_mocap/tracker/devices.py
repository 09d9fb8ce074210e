"""What the tracker (and the native helper) can open here: OpenNI2 devices, webcams, and whether NiTE2 was
found and where the search looked. No bpy."""
from __future__ import annotations

import ctypes
import glob
import os
from pathlib import Path

NITE2_ENV = "KINECT_MOCAP_NITE2"


def openni_devices() -> dict:
    from ..capture import openni
    try:
        devs = openni.list_devices()
        return {"available": True, "version": openni.openni_version(),
                "devices": [{"uri": d.uri, "vendor": d.vendor, "name": d.name,
                             "usb": f"{d.usb_vendor_id:04x}:{d.usb_product_id:04x}"} for d in devs]}
    except OSError as exc:        # OpenNIError: not installed, or refused
        return {"available": False, "error": str(exc), "devices": []}


def webcams(max_index: int = 8) -> list[dict]:
    """Webcam indices OpenCV opens and reads a frame from (V4L2 nodes /dev/video*)."""
    try:
        import cv2
    except ImportError as exc:
        return [{"error": f"OpenCV is not installed ({exc})"}]
    nodes = sorted(glob.glob("/dev/video*"))
    indices = sorted({int(n[len("/dev/video"):]) for n in nodes if n[len("/dev/video"):].isdigit()})
    out = []
    for i in indices[:max_index]:
        cap = cv2.VideoCapture(i)
        try:
            if cap.isOpened():
                ok, frame = cap.read()
                if ok:
                    out.append({"index": i, "node": f"/dev/video{i}", "width": int(frame.shape[1]),
                                "height": int(frame.shape[0])})
        finally:
            cap.release()
    return out


def nite2_search(explicit: str | None = None) -> dict:
    """Where NiTE2 is looked for (the add-on's 'NiTE2 library' path, else $KINECT_MOCAP_NITE2; it is never
    searched for elsewhere by the helper, which needs --nite), what was found, and whether it loads."""
    looked = []
    if explicit:
        looked.append(("--nite", explicit))
    if os.environ.get(NITE2_ENV):
        looked.append((f"${NITE2_ENV}", os.environ[NITE2_ENV]))
    # Where NiTE 2.2's own installer and tarball put it (listed so a user knows where to look; the helper
    # is only ever given an explicit path).
    for pattern in ("~/NiTE-Linux-x64-2.2/Redist/libNiTE2.so", "/usr/lib/libNiTE2.so", "/usr/local/lib/libNiTE2.so"):
        looked.append(("usual place", str(Path(pattern).expanduser())))
    results, found = [], None
    for how, path in looked:
        p = Path(path).expanduser()
        entry = {"from": how, "path": str(p), "exists": p.is_file()}
        if p.is_file():
            try:
                lib = ctypes.CDLL(str(p))
                entry["loads"] = True
                entry["test_double"] = hasattr(lib, "kinect_mocap_nite2_test_double")
                if found is None:
                    found = str(p)
            except OSError as exc:
                entry["loads"] = False
                entry["error"] = str(exc)
        results.append(entry)
    return {"found": found, "looked": results}


def report(explicit_nite: str | None = None, probe_webcams: bool = True) -> dict:
    return {"openni2": openni_devices(), "webcams": webcams() if probe_webcams else [],
            "nite2": nite2_search(explicit_nite)}


def format_report(r: dict) -> str:
    lines = []
    o = r["openni2"]
    if o["available"]:
        lines.append(f"OpenNI2 {o['version']}: {len(o['devices'])} device(s)")
        for d in o["devices"]:
            lines.append(f"  {d['uri']}  {d['vendor']} {d['name']} (USB {d['usb']})   kinect-mocap track {d['uri']!r}")
        if not o["devices"]:
            lines.append("  none plugged in (Kinect v1 on Linux needs OpenKinect's libFreenectDriver.so in OpenNI2's "
                         "Drivers/ folder)")
    else:
        lines.append(f"OpenNI2: not available: {o['error']}")
    cams = [c for c in r["webcams"] if "index" in c]
    lines.append(f"Webcams: {len(cams)}")
    for c in r["webcams"]:
        if "index" in c:
            lines.append(f"  {c['index']}  {c['node']} {c['width']}x{c['height']}   kinect-mocap track {c['index']}")
        else:
            lines.append(f"  {c['error']}")
    n = r["nite2"]
    lines.append(f"NiTE2: {'found at ' + n['found'] if n['found'] else 'not found'} (proprietary, not bundled; "
                 "the open tracker needs no NiTE2)")
    for e in n["looked"]:
        state = ("loads" + (" (the project's TEST DOUBLE)" if e.get("test_double") else "")) if e.get("loads") else \
            (f"does not load: {e['error']}" if e["exists"] else "no file")
        lines.append(f"  {e['from']}: {e['path']}: {state}")
    return "\n".join(lines)
