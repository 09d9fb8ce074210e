"""Armatures built from the retarget presets' published bone names and rest poses, for the tests."""
from __future__ import annotations

import numpy as np

from kinect_mocap.core import joints, retarget_map as rmap

from conftest import SHARED_DATA

MPFB_RIGS = SHARED_DATA / "meshes" / "makehuman_mpfb2" / "rigs"


def frames_from(heads, tails, rolls) -> np.ndarray:
    """Blender's bone frames for head -> tail with a roll (the edit-bone convention)."""
    out = []
    for h, t, r in zip(heads, tails, rolls):
        y = (t - h) / np.linalg.norm(t - h)
        ref = np.array([0.0, 0.0, 1.0]) if abs(y[2]) < 0.99 else np.array([0.0, -1.0, 0.0])
        x = np.cross(y, ref)
        x /= np.linalg.norm(x)
        z = np.cross(x, y)
        c, s = np.cos(r), np.sin(r)
        out.append(np.column_stack([c * x - s * z, y, s * x + c * z]))
    return np.array(out)


def preset_rest(preset, pose="T", seed=0, odd_axes=False):
    """(names, parents, heads, tails, rolls) of a preset armature: random rolls (any roll must do);
    with ``odd_axes`` every bone points along world +Y, like an FBX imported without bone orientation."""
    if "skeleton_file" in preset:
        path = MPFB_RIGS / preset["skeleton_file"]
        names, parents, heads, tails, rolls = rmap.mpfb_rest(path)
        if pose != "A":
            heads, tails = _pose_arms(names, parents, heads, tails, preset, pose)
    else:
        names, parents, heads, tails = rmap.preset_rest(preset, pose)
    rng = np.random.default_rng(seed)
    rolls = rng.uniform(-np.pi, np.pi, len(names))
    if odd_axes:
        lengths = np.linalg.norm(tails - heads, axis=1)
        tails = heads + np.array([0.0, 1.0, 0.0]) * np.maximum(lengths, 0.02)[:, None]
    return names, parents, heads, tails, rolls


def _pose_arms(names, parents, heads, tails, preset, pose):
    """An MPFB rig (A-pose in its file) with its arms raised into a T-pose (or lowered)."""
    target = rmap.POSES[pose]
    heads, tails = heads.copy(), tails.copy()
    index = {n: i for i, n in enumerate(names)}
    kids = {n: [] for n in names}
    for n, p in zip(names, parents):
        if p:
            kids[p].append(n)
    for side, sign in (("LEFT", 1.0), ("RIGHT", -1.0)):
        top = preset["map"][f"{side}_SHOULDER"]
        elbow = preset["map"][f"{side}_ELBOW"]
        pivot = heads[index[top]].copy()
        d = heads[index[elbow]] - pivot
        now = np.degrees(np.arctan2(-d[2], abs(d[0])))
        a = np.radians(target - now)
        c, s = np.cos(a), np.sin(a)
        rot = np.array([[c, 0, sign * s], [0, 1, 0], [-sign * s, 0, c]])
        todo = [top]
        while todo:
            n = todo.pop()
            i = index[n]
            heads[i] = pivot + rot @ (heads[i] - pivot)
            tails[i] = pivot + rot @ (tails[i] - pivot)
            todo += kids[n]
    return heads, tails


def skeleton(names, parents, heads, tails, rolls) -> rmap.TargetSkeleton:
    index = {n: i for i, n in enumerate(names)}
    return rmap.TargetSkeleton(list(names), [index.get(p, -1) for p in parents], heads, tails,
                               frames_from(heads, tails, rolls))


def presets_needing_no_data():
    return {k: v for k, v in rmap.load_presets().items() if "skeleton_file" not in v}


def random_capture_motion(fit, frames=20, seed=1, spread=0.6):
    """Captured rotations from rest (F, B, 3, 3) and heads for a random but plausible motion."""
    from kinect_mocap.core.rotations import quat_mul  # noqa: F401  (the module is importable)
    from kinect_mocap.core.solve import forward_kinematics
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(frames, joints.BONE_COUNT, 4)) * np.array([1.0, spread, spread, spread])
    q[..., 0] = np.abs(q[..., 0]) + 1.0
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    loc = rng.normal(scale=0.1, size=(frames, 3))
    _, delta, heads = forward_kinematics(fit, q, loc, return_world=True)
    return q, loc, delta, heads
