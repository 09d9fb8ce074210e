"""A small self-made biped for the rigging tests: a union of capsules, voxelised, its boundary
taken as a closed quad mesh (no third-party asset, a few thousand vertices, generated in ~10 ms).

``python blender_test_scenes/capsule_figure.py OUT.obj`` writes it as an OBJ (Blender axes: Z up,
facing -Y, metres); tests call :func:`capsule_figure` directly.
"""
from __future__ import annotations

import sys

import numpy as np

# The 15 NiTE joints of the figure (Blender axes, metres), in kinect_mocap.core.joints.JOINTS order.
JOINTS = np.array([
    [0.00, 0.0, 1.68],   # HEAD
    [0.00, 0.0, 1.45],   # NECK
    [0.20, 0.0, 1.42],   # LEFT_SHOULDER (performer's left = +X)
    [-0.20, 0.0, 1.42],  # RIGHT_SHOULDER
    [0.48, 0.0, 1.42],   # LEFT_ELBOW
    [-0.48, 0.0, 1.42],  # RIGHT_ELBOW
    [0.74, 0.0, 1.42],   # LEFT_HAND
    [-0.74, 0.0, 1.42],  # RIGHT_HAND
    [0.00, 0.0, 1.20],   # TORSO
    [0.10, 0.0, 0.95],   # LEFT_HIP
    [-0.10, 0.0, 0.95],  # RIGHT_HIP
    [0.11, 0.0, 0.52],   # LEFT_KNEE
    [-0.11, 0.0, 0.52],  # RIGHT_KNEE
    [0.12, 0.0, 0.10],   # LEFT_FOOT
    [-0.12, 0.0, 0.10],  # RIGHT_FOOT
])

# (start joint, end joint, radius)
CAPSULES = [
    (8, 1, 0.15), ((9, 10), 8, 0.15), (1, 0, 0.06), (0, 0, 0.12),
    (1, 2, 0.06), (2, 4, 0.055), (4, 6, 0.05), (6, 6, 0.06),
    (1, 3, 0.06), (3, 5, 0.055), (5, 7, 0.05), (7, 7, 0.06),
    (9, 11, 0.075), (11, 13, 0.065), (10, 12, 0.075), (12, 14, 0.065),
]


def posed_joints(arm_drop_deg: float = 0.0) -> np.ndarray:
    """The joints with both arms rotated down about the shoulders (0 = T-pose, 90 = arms down)."""
    j = JOINTS.copy()
    a = np.radians(arm_drop_deg)
    for shoulder, chain in ((2, (4, 6)), (3, (5, 7))):
        for k in chain:
            r = j[k] - j[shoulder]
            j[k] = j[shoulder] + np.array([r[0] * np.cos(a), r[1], -abs(r[0]) * np.sin(a)])
    return j


def _point(j, joints_xyz):
    if isinstance(j, tuple):
        return joints_xyz[list(j)].mean(0)
    return joints_xyz[j]


def _inside(points, joints_xyz):
    inside = np.zeros(len(points), bool)
    for a, b, r in CAPSULES:
        pa, pb = _point(a, joints_xyz), _point(b, joints_xyz)
        d = pb - pa
        dd = max(float(d @ d), 1e-12)
        t = np.clip((points - pa) @ d / dd, 0, 1)
        inside |= np.linalg.norm(points - (pa + t[:, None] * d), axis=1) <= r
    return inside


def voxel_surface(occupied: np.ndarray, origin, voxel: float):
    """Boundary quads of a boolean voxel grid -> (vertices (V,3), quads (F,4)), outward-wound."""
    occ = np.pad(occupied, 1)
    nx, ny, nz = occ.shape
    corner_id = lambda i, j, k: (i * (ny + 1) + j) * (nz + 1) + k  # noqa: E731
    quads = []
    for axis in range(3):
        a = np.take(occ, range(occ.shape[axis] - 1), axis=axis)
        b = np.take(occ, range(1, occ.shape[axis]), axis=axis)
        for sign, mask in ((1, a & ~b), (-1, ~a & b)):
            idx = np.argwhere(mask)
            idx[:, axis] += 1               # the face lies on the far side of cell a
            u, v = [(axis + 1) % 3, (axis + 2) % 3]
            c = [idx.copy() for _ in range(4)]
            c[1][:, u] += 1
            c[2][:, u] += 1
            c[2][:, v] += 1
            c[3][:, v] += 1
            order = [0, 1, 2, 3] if sign > 0 else [0, 3, 2, 1]
            quads.append(np.stack([corner_id(*c[o].T) for o in order], 1))
    quads = np.concatenate(quads)
    used, inverse = np.unique(quads, return_inverse=True)
    k = used % (nz + 1)
    j = (used // (nz + 1)) % (ny + 1)
    i = used // ((nz + 1) * (ny + 1))
    verts = (np.stack([i, j, k], 1) - 1) * voxel + np.asarray(origin, float)
    return verts, inverse.reshape(-1, 4)


def capsule_figure(voxel: float = 0.03, arm_drop_deg: float = 0.0):
    """(vertices (V,3), quads (F,4), joints (15,3)) of the figure, Blender axes, metres; the arms
    ``arm_drop_deg`` below horizontal."""
    joints_xyz = posed_joints(arm_drop_deg)
    # The grid is offset from the joints' round coordinates and the surface smoothed, so no face
    # lies exactly in a symmetry plane of the skeleton (exact ties are not what meshes look like).
    lo = np.array([-0.9137, -0.2071, -0.0123])
    hi = np.array([0.9, 0.2, 1.85])
    n = np.ceil((hi - lo) / voxel).astype(int)
    centres = lo + (np.indices(n).reshape(3, -1).T + 0.5) * voxel
    occupied = _inside(centres, joints_xyz).reshape(n)
    verts, quads = voxel_surface(occupied, lo, voxel)
    return smooth(verts, quads, iterations=3), quads, joints_xyz


def smooth(verts, quads, iterations: int = 3, lam: float = 0.5):
    """Umbrella smoothing toward the mean of the quad neighbours (takes the voxel stair-steps off)."""
    i = np.concatenate([quads[:, k] for k in range(4)])
    j = np.concatenate([quads[:, (k + 1) % 4] for k in range(4)])
    v = verts.copy()
    deg = np.bincount(np.concatenate([i, j]), minlength=len(v)).astype(float)
    for _ in range(iterations):
        acc = np.zeros_like(v)
        for k in range(3):
            acc[:, k] = np.bincount(i, weights=v[j, k], minlength=len(v)) + \
                np.bincount(j, weights=v[i, k], minlength=len(v))
        v = v + lam * (acc / deg[:, None] - v)
    return v


def write_obj(path, vertices, faces) -> None:
    with open(path, "w") as fh:
        fh.write("# capsule figure (kinect_mocap test scene, generated)\n")
        # OBJ is Y up: (x, z, -y) so Blender's importer (forward -Z, up Y) restores Blender axes
        for x, y, z in vertices:
            fh.write(f"v {x:.5f} {z:.5f} {-y:.5f}\n")
        for f in faces:
            fh.write("f " + " ".join(str(i + 1) for i in f) + "\n")


if __name__ == "__main__":
    v, f, _ = capsule_figure()
    write_obj(sys.argv[1] if len(sys.argv) > 1 else "capsule_figure.obj", v, f)
    print(f"{len(v)} vertices, {len(f)} quads")
