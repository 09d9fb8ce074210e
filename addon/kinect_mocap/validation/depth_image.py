"""Depth images of a rendered scene, a Kinect v1 depth noise model, and the TUM RGB-D folder layout.

Pure numpy. The depth is exact: the posed body's triangles are rasterised with a z-buffer in the
same pinhole camera Blender renders the colour with (pixel centres at integer coordinates,
``u = cx + fx X / Z``, ``v = cy - fy Y / Z`` in sensor axes), and the floor and the back wall are
intersected analytically, so depth is registered to colour by construction. Depth is the planar
Z a Kinect reports (along the optical axis), not the distance along the ray.

The noise model, :class:`KinectDepthNoise`, is the structured-light sensor's, applied to that image:

* **disparity noise and quantisation**: depth comes from disparity ``d = f b / z`` (b = 7.5 cm
  baseline, f = 580 px IR focal length) measured to 1/8 pixel; Gaussian noise of ``disparity_sigma_px``
  is added to the disparity, which is then rounded to 1/8 px, so the depth step and the noise both
  grow with z² (about 1.8 cm steps at 2.5 m, 4.7 cm at 4 m);
* **projector shadow**: the IR projector sits ``b`` to the side of the IR camera, so the background
  just beside a foreground edge gets no pattern and no reading (a band whose width in pixels is
  ``f b (1/z_front - 1/z_back)``), found exactly by the ordering test along each row;
* **edge dropouts**: pixels at a depth discontinuity (a 3×3 neighbour more than ``edge_jump_m``
  away) lose their reading with probability ``edge_dropout_p``;
* **random dropouts** with probability ``dropout_p``, and nothing outside ``[min_depth_m, max_depth_m]``.

A reading is written as uint16 metres × ``depth_scale`` (5000, TUM's), 0 = no reading.
"""
from __future__ import annotations

import json
import struct
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera in pixels: Kinect v1's colour camera by default."""
    fx: float = 525.0
    fy: float = 525.0
    cx: float = 319.5
    cy: float = 239.5
    width: int = 640
    height: int = 480
    depth_scale: float = 5000.0

    def as_json(self) -> dict:
        return asdict(self)

    def project(self, points_mm) -> np.ndarray:
        """(..., 3) sensor mm -> (..., 2) pixel (u, v)."""
        p = np.asarray(points_mm, float)
        z = p[..., 2]
        return np.stack([self.cx + self.fx * p[..., 0] / z, self.cy - self.fy * p[..., 1] / z], axis=-1)

    def in_view(self, points_mm, margin_px: float = 0.0) -> np.ndarray:
        """(...,) whether each point is in front of the camera and inside the image by ``margin_px``."""
        uv = self.project(points_mm)
        z = np.asarray(points_mm, float)[..., 2]
        return (z > 0) & (uv[..., 0] >= margin_px - 0.5) & (uv[..., 0] <= self.width - 0.5 - margin_px) & \
            (uv[..., 1] >= margin_px - 0.5) & (uv[..., 1] <= self.height - 0.5 - margin_px)


KINECT_V1 = Intrinsics()


def rasterize_depth(vertices_mm: np.ndarray, triangles: np.ndarray, cam: Intrinsics = KINECT_V1,
                    near_mm: float = 100.0) -> np.ndarray:
    """(H, W) planar depth in mm of the nearest triangle at every pixel centre, inf where none.

    ``vertices_mm`` in sensor axes (X right, Y up, Z away). Perspective-correct: 1/z is interpolated
    linearly in the image. Triangles are processed in groups by the size of their pixel bounding
    box, every candidate pixel of a group tested at once.
    """
    v = np.asarray(vertices_mm, float)
    tri = np.asarray(triangles, np.int64)
    z = v[:, 2]
    keep = (z[tri] > near_mm).all(axis=1)
    tri = tri[keep]
    uv = cam.project(v)
    inv_z = 1.0 / np.where(z > near_mm, z, np.inf)
    p0, p1, p2 = uv[tri[:, 0]], uv[tri[:, 1]], uv[tri[:, 2]]
    iz = inv_z[tri]                                                       # (T, 3)
    lo = np.floor(np.minimum(np.minimum(p0, p1), p2)).astype(np.int64)
    hi = np.ceil(np.maximum(np.maximum(p0, p1), p2)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [cam.width - 1, cam.height - 1])
    size = np.maximum(hi - lo + 1, 0).max(axis=1)
    area = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    ok = (size > 0) & (np.abs(area) > 1e-12)
    buf = np.full(cam.height * cam.width, np.inf)
    largest = int(size.max(initial=0))
    prev, k = 0, 1
    while prev < largest:
        group = ok & (size > prev) & (size <= k)
        if group.any():
            _raster_group(buf, cam.width, cam.height, lo[group], k, p0[group], p1[group], p2[group],
                          area[group], iz[group])
        prev, k = k, 2 * k
    return buf.reshape(cam.height, cam.width)


def _raster_group(buf, width, height, lo, k, p0, p1, p2, area, iz):
    oy, ox = np.mgrid[0:k, 0:k]
    px = lo[:, 0, None] + ox.reshape(1, -1)                               # (T, k*k)
    py = lo[:, 1, None] + oy.reshape(1, -1)
    # Barycentric coordinates by edge functions, normalised by the signed area.
    w0 = ((p1[:, 0, None] - px) * (p2[:, 1, None] - py) - (p1[:, 1, None] - py) * (p2[:, 0, None] - px)) / area[:, None]
    w1 = ((p2[:, 0, None] - px) * (p0[:, 1, None] - py) - (p2[:, 1, None] - py) * (p0[:, 0, None] - px)) / area[:, None]
    w2 = 1.0 - w0 - w1
    inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0) & (px < width) & (py < height)
    if not inside.any():
        return
    inv = w0 * iz[:, 0, None] + w1 * iz[:, 1, None] + w2 * iz[:, 2, None]
    depth = 1.0 / inv[inside]
    np.minimum.at(buf, (py * width + px)[inside], depth)


def plane_depth(cam: Intrinsics, floor_y_mm: float, wall_z_mm: float | None = None) -> np.ndarray:
    """(H, W) planar depth (mm) of a horizontal floor at sensor height ``floor_y_mm`` (negative: below
    the camera) and a wall facing the camera at depth ``wall_z_mm``; inf where the ray hits neither."""
    v = np.arange(cam.height, dtype=float)[:, None]
    ray_y = -(v - cam.cy) / cam.fy                                        # Y per unit Z
    with np.errstate(divide="ignore", invalid="ignore"):
        floor = np.where(ray_y < -1e-9, floor_y_mm / ray_y, np.inf)
    floor = np.broadcast_to(floor, (cam.height, cam.width)).copy()
    floor[floor <= 0] = np.inf
    if wall_z_mm is not None:
        floor = np.minimum(floor, wall_z_mm)
    return floor


@dataclass(frozen=True)
class KinectDepthNoise:
    disparity_sigma_px: float = 0.07
    quantisation_px: float = 0.125
    focal_px: float = 580.0
    baseline_m: float = 0.075
    edge_jump_m: float = 0.05
    edge_dropout_p: float = 0.5
    dropout_p: float = 0.002
    shadow: bool = True
    min_depth_m: float = 0.5
    max_depth_m: float = 4.5

    @classmethod
    def none(cls) -> "KinectDepthNoise":
        """Exact depth: no noise, no quantisation, no dropouts (only the range limits)."""
        return cls(disparity_sigma_px=0.0, quantisation_px=0.0, edge_dropout_p=0.0, dropout_p=0.0,
                   shadow=False, min_depth_m=0.0, max_depth_m=1e9)


def apply_depth_noise(depth_mm: np.ndarray, noise: KinectDepthNoise = KinectDepthNoise(),
                      rng: np.random.Generator | None = None) -> np.ndarray:
    """(H, W) depth in mm (inf / 0 / NaN = no reading) -> the depth a Kinect v1 reports, mm, 0 = none."""
    rng = rng if rng is not None else np.random.default_rng(0)
    z = np.asarray(depth_mm, float) / 1000.0
    valid = np.isfinite(z) & (z > 0)
    fb = noise.focal_px * noise.baseline_m
    disp = np.where(valid, fb / np.where(valid, z, 1.0), 0.0)
    out_valid = valid.copy()
    if noise.shadow:
        # Projector column of each pixel (projector to the camera's right): a pixel is shadowed when
        # a pixel to its right maps to a smaller projector column (a nearer surface covers its ray).
        proj = np.arange(z.shape[1])[None, :] - disp
        proj = np.where(valid, proj, np.inf)
        right_min = np.minimum.accumulate(proj[:, ::-1], axis=1)[:, ::-1]
        covered = np.empty_like(proj)
        covered[:, :-1] = right_min[:, 1:]
        covered[:, -1] = np.inf
        out_valid &= ~(covered < proj - 1e-9)
    if noise.edge_dropout_p > 0:
        zz = np.where(valid, z, np.inf)
        pad = np.pad(zz, 1, mode="edge")
        h, w = z.shape
        jump = np.zeros_like(z, bool)
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                nb = pad[dy:dy + h, dx:dx + w]
                with np.errstate(invalid="ignore"):
                    jump |= np.abs(nb - zz) > noise.edge_jump_m
        out_valid &= ~(jump & (rng.random(z.shape) < noise.edge_dropout_p))
    if noise.dropout_p > 0:
        out_valid &= rng.random(z.shape) >= noise.dropout_p
    d = disp + (rng.standard_normal(z.shape) * noise.disparity_sigma_px if noise.disparity_sigma_px > 0 else 0.0)
    if noise.quantisation_px > 0:
        d = np.round(d / noise.quantisation_px) * noise.quantisation_px
    with np.errstate(divide="ignore", invalid="ignore"):
        zn = np.where(out_valid & (d > 0), fb / d, 0.0)
    zn[(zn < noise.min_depth_m) | (zn > noise.max_depth_m)] = 0.0
    return zn * 1000.0


def depth_to_png_units(depth_mm: np.ndarray, depth_scale: float = 5000.0) -> np.ndarray:
    """mm (0 / inf / NaN = none) -> uint16 metres × ``depth_scale``, 0 = no reading."""
    d = np.asarray(depth_mm, float)
    ok = np.isfinite(d) & (d > 0)
    v = np.where(ok, np.round(d / 1000.0 * depth_scale), 0.0)
    v[v > 65535] = 0
    return v.astype(np.uint16)


# -- PNG and the TUM layout ------------------------------------------------------------------------

def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def write_png(path, image: np.ndarray, compress: int = 3) -> None:
    """An 8-bit RGB/RGBA/grey or a 16-bit grey PNG from a numpy array (rows top to bottom)."""
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[..., None]
    h, w, c = a.shape
    color = {1: 0, 3: 2, 4: 6}.get(c)
    if color is None or a.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"write_png: need uint8/uint16 with 1, 3 or 4 channels, got {a.dtype} {a.shape}")
    depth = 8 if a.dtype == np.uint8 else 16
    raw = a.astype(">u2" if depth == 16 else np.uint8).reshape(h, -1).view(np.uint8).reshape(h, -1)
    rows = np.concatenate([np.zeros((h, 1), np.uint8), raw], axis=1)
    data = b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, color, 0, 0, 0)) + \
        _chunk(b"IDAT", zlib.compress(rows.tobytes(), compress)) + _chunk(b"IEND", b"")
    Path(path).write_bytes(data)


def read_png(path) -> np.ndarray:
    """The PNGs :func:`write_png` writes (and any non-interlaced 8/16-bit grey/RGB/RGBA PNG)."""
    data = Path(path).read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG")
    pos, idat, hdr = 8, [], None
    while pos < len(data):
        n = struct.unpack(">I", data[pos:pos + 4])[0]
        kind = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        pos += 12 + n
    w, h, depth, color, _, _, interlace = hdr
    c = {0: 1, 2: 3, 6: 4, 4: 2}[color]
    bpp = c * depth // 8
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8).reshape(h, 1 + w * bpp)
    out = np.zeros((h, w * bpp), np.int32)
    prev = np.zeros(w * bpp, np.int32)
    for y in range(h):
        f, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 255
        else:  # Sub / Average / Paeth: row by row in Python (our own files use filter 0)
            cur = np.zeros_like(line)
            for x in range(len(line)):
                a = cur[x - bpp] if x >= bpp else 0
                b = prev[x]
                cc = prev[x - bpp] if x >= bpp else 0
                if f == 1:
                    pred = a
                elif f == 3:
                    pred = (a + b) // 2
                else:
                    p = a + b - cc
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - cc)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else cc)
                cur[x] = (line[x] + pred) & 255
        out[y] = cur
        prev = cur
    if depth == 16:
        arr = out.astype(np.uint8).reshape(h, -1).view(">u2").astype(np.uint16).reshape(h, w, c)
    else:
        arr = out.astype(np.uint8).reshape(h, w, c)
    return arr[..., 0] if c == 1 else arr


def write_tum_index(folder, name: str, times_s, files) -> None:
    """``rgb.txt`` / ``depth.txt``: comment lines, then "timestamp_s filename" per frame."""
    lines = [f"# {name} images", f"# file: '{Path(folder).name}'", "# timestamp filename"]
    lines += [f"{t:.6f} {f}" for t, f in zip(times_s, files)]
    (Path(folder) / f"{name}.txt").write_text("\n".join(lines) + "\n")


def write_camera_json(folder, cam: Intrinsics = KINECT_V1) -> None:
    (Path(folder) / "camera.json").write_text(json.dumps(cam.as_json(), indent=1) + "\n")
