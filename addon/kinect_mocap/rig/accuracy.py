"""Accuracy of a rig against the MakeHuman (MPFB2, CC0) ground truth.

Files (read in place from ``../shared/data/meshes/makehuman_mpfb2/``):
* ``derived/base_body_only.obj``: the closed body (13,380 vertices, same order as ``base.obj``);
* ``derived/gt_bones_<rig>.json``: ``{bone: {"parent", "head", "tail"}}`` in OBJ coordinates;
* ``rigs/weights.<rig>.json``: ``{"weights": {bone: [[vertex, w], ...]}}`` over all 19,158 vertices
  of ``base.obj``; restricted here to the body (index < 13,380).

Metrics (both weight matrices row-normalised first, as Blender's Armature modifier does):
* mean per-vertex L1 error Σ_b |w − w_gt| (0 = identical, 2 = disjoint);
* dominant-bone agreement: share of vertices whose largest weight is on the same bone;
* influence precision / recall, an influence being a weight > ``INFLUENCE`` (0.05: the weight at
  which Blender's pruning ramp ends, and below which a vertex visibly does not follow a bone);
* joint placement error in % of the character's height.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import joints

BODY_VERTICES = 13380
INFLUENCE = 0.05


@dataclass(frozen=True)
class GroundTruth:
    vertices: np.ndarray        # (V,3) OBJ coordinates (Y up, decimetres)
    faces: list                 # polygons (vertex index lists)
    bone_names: tuple[str, ...]
    heads: np.ndarray           # (B,3)
    tails: np.ndarray
    parents: tuple[str, ...]
    weights: np.ndarray         # (V,B) float, rows sum to 1 (body vertices)

    @property
    def height(self) -> float:
        return float(np.ptp(self.vertices[:, 1]))

    def deforming(self) -> np.ndarray:
        """Bones that carry any ground-truth weight (MakeHuman's Root carries none)."""
        return self.weights.sum(0) > 0


def read_obj(path) -> tuple[np.ndarray, list]:
    verts, faces = [], []
    path = Path(path)
    with path.open() as fh:
        for line_no, line in enumerate(fh, 1):
            if line.startswith("v "):
                parts = line.split()
                try:
                    verts.append([float(x) for x in parts[1:4]])
                except ValueError as exc:
                    raise ValueError(f"{path}:{line_no}: bad vertex line {line.strip()!r}") from exc
            elif line.startswith("f "):
                try:
                    faces.append([int(tok.split("/")[0]) - 1 for tok in line.split()[1:]])
                except ValueError as exc:
                    raise ValueError(f"{path}:{line_no}: bad face line {line.strip()!r}") from exc
    return np.asarray(verts, float), faces


def load_makehuman(root, rig: str = "game_engine") -> GroundTruth:
    root = Path(root)
    vertices, faces = read_obj(root / "derived" / "base_body_only.obj")
    bones = json.loads((root / "derived" / f"gt_bones_{rig}.json").read_text())
    names = tuple(bones)
    heads = np.array([bones[b]["head"] for b in names], float)
    tails = np.array([bones[b]["tail"] for b in names], float)
    parents = tuple(bones[b].get("parent", "") for b in names)
    data = json.loads((root / "rigs" / f"weights.{rig}.json").read_text())["weights"]
    w = np.zeros((len(vertices), len(names)))
    index = {b: i for i, b in enumerate(names)}
    for bone, pairs in data.items():
        if bone not in index or not pairs:
            continue
        arr = np.asarray(pairs, float)
        keep = arr[:, 0] < len(vertices)
        w[arr[keep, 0].astype(int), index[bone]] += arr[keep, 1]
    s = w.sum(1, keepdims=True)
    w = np.divide(w, s, out=np.zeros_like(w), where=s > 0)
    return GroundTruth(vertices, faces, names, heads, tails, parents, w)


def _row_normalise(w):
    w = np.asarray(w, float)
    s = w.sum(1, keepdims=True)
    return np.divide(w, s, out=np.zeros_like(w), where=s > 0)


def weight_errors(predicted, truth, threshold: float = INFLUENCE) -> dict:
    """Compare (V,B) weight matrices over the same bones. A vertex the prediction left unweighted
    counts as entirely wrong (L1 = 1 + its truth mass, no dominant bone, all influences missed)."""
    p = _row_normalise(predicted)
    t = _row_normalise(truth)
    unweighted = p.sum(1) == 0
    l1 = np.abs(p - t).sum(1)
    dom_p = np.where(unweighted, -1, p.argmax(1))
    dom_t = t.argmax(1)
    inf_p, inf_t = p > threshold, t > threshold
    tp = np.count_nonzero(inf_p & inf_t)
    return {
        "vertices": int(len(p)),
        "mean_l1": float(l1.mean()),
        "dominant_agreement": float((dom_p == dom_t).mean()),
        "precision": float(tp / max(1, np.count_nonzero(inf_p))),
        "recall": float(tp / max(1, np.count_nonzero(inf_t))),
        "unweighted_vertices": int(unweighted.sum()),
        "influence_threshold": threshold,
    }


# Where each capture joint sits on the MakeHuman game_engine skeleton: the PIVOT its capture bone
# rotates about, which is what the embedding places and what skinning needs (HEAD the skull base,
# HAND the wrist, FOOT the ankle; TORSO half-way between the hip-joint centre and the neck base,
# where the capture spine bends). One definition for every figure (bench_rig, bench_embed, tests).
GAME_ENGINE_JOINTS = {
    "HEAD": "head", "NECK": "neck_01",
    "LEFT_SHOULDER": "upperarm_l", "RIGHT_SHOULDER": "upperarm_r",
    "LEFT_ELBOW": "lowerarm_l", "RIGHT_ELBOW": "lowerarm_r",
    "LEFT_HAND": "hand_l", "RIGHT_HAND": "hand_r",
    "LEFT_HIP": "thigh_l", "RIGHT_HIP": "thigh_r",
    "LEFT_KNEE": "calf_l", "RIGHT_KNEE": "calf_r",
    "LEFT_FOOT": "foot_l", "RIGHT_FOOT": "foot_r",
}


def capture_joints_from_heads(bone_head) -> np.ndarray:
    """(15,3) capture joints from ``bone_head(name) -> (3,)``, the game_engine rig's bone heads."""
    out = np.zeros((joints.JOINT_COUNT, 3))
    for name, bone in GAME_ENGINE_JOINTS.items():
        out[joints.JOINT_INDEX[name]] = bone_head(bone)
    hips = 0.5 * (np.asarray(bone_head("thigh_l"), float) + np.asarray(bone_head("thigh_r"), float))
    out[joints.TORSO] = 0.5 * (hips + np.asarray(bone_head("neck_01"), float))
    return out


def capture_joints_from_truth(gt: GroundTruth) -> np.ndarray:
    """(15,3) ground-truth positions of the capture joints, in ``joints.JOINTS`` order."""
    index = {b: i for i, b in enumerate(gt.bone_names)}
    return capture_joints_from_heads(lambda bone: gt.heads[index[bone]])


def joint_errors(predicted, truth, height: float) -> dict:
    """Per-joint distance in % of ``height``: mean, max and each joint by name."""
    d = np.linalg.norm(np.asarray(predicted, float) - np.asarray(truth, float), axis=1) / height * 100
    return {"mean_percent": float(d.mean()), "max_percent": float(d.max()),
            "per_joint_percent": {name: float(x) for name, x in zip(joints.JOINTS, d)}}
