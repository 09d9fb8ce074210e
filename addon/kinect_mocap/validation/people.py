"""The MakeHuman body posed by optical mocap: vertices and the 15 capture joints per frame, pure numpy.

This is what the tracker validation renders (``blender/render_people.py`` turns it into pixels): the
MakeHuman (MPFB2, CC0) base mesh from ``../shared/data/meshes/makehuman_mpfb2/`` with its
ground-truth ``game_engine`` rig and ground-truth skin weights, driven by a BVH clip and skinned by
linear blend skinning. The truth of every rendered frame is the posed rig's own capture joints
(``rig.accuracy.GAME_ENGINE_JOINTS``: HEAD the skull base, NECK neck_01, TORSO half-way between the
hip centre and neck_01, HAND the wrist, FOOT the ankle), so truth and pixels come from one skeleton.

Retargeting is by directions, which works whatever a file's rest pose is (Bandai Namco's zero pose
lays every chain along X; CMU's is a T-pose): each limb bone swings from where its parent carries
it onto the direction between the two BVH joints it spans (no twist of its own); the lower and the
upper trunk take a full frame from the spine direction and the hip / shoulder line. Bone lengths
are the MakeHuman body's; the root travel is the clip's scaled by the ratio of leg lengths.

World space here is Blender's (metres, Z up, right-handed) with the camera at the origin looking
along +Y, so ``core.joints.blender_to_nite`` turns a world point into sensor millimetres.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core import joints
from ..rig.accuracy import GAME_ENGINE_JOINTS
from .bvh import BvhClip, detect_convention, is_reference_frame, load_bvh

MAKEHUMAN_DIR = ("meshes", "makehuman_mpfb2")
BODY_GROUPS = ("body", "helper-l-eye", "helper-r-eye")
DM_TO_M = 0.1

# Semantic points of each BVH naming convention ({s}: L/R side letter, {Side}: Left/Right).
_POINTS = {
    "bandai_namco": {
        "hip": "UpperLeg_{s}", "knee": "LowerLeg_{s}", "ankle": "Foot_{s}", "toe": "Toes_{s}",
        "toe_end": "Toes_{s}_End", "clav": "Shoulder_{s}", "shoulder": "UpperArm_{s}",
        "elbow": "LowerArm_{s}", "wrist": "Hand_{s}", "hand_end": "Hand_{s}_End",
        "mid": "Chest", "neck": "Neck", "head": "Head", "head_end": "Head_End",
    },
    "cmu_motionbuilder": {
        "hip": "{Side}UpLeg", "knee": "{Side}Leg", "ankle": "{Side}Foot", "toe": "{Side}ToeBase",
        "toe_end": "{Side}ToeBase_End", "clav": "{Side}Shoulder", "shoulder": "{Side}Arm",
        "elbow": "{Side}ForeArm", "wrist": "{Side}Hand", "hand_end": "{s}Fingers",
        "mid": "Spine", "neck": "Spine1", "head": "Head", "head_end": "Head_End",
    },
    "cmu_3dsmax": {
        "hip": "{Side}Hip", "knee": "{Side}Knee", "ankle": "{Side}Ankle", "toe": "{Side}Toe",
        "toe_end": "{Side}Toe_End", "clav": "{Side}Collar", "shoulder": "{Side}Shoulder",
        "elbow": "{Side}Elbow", "wrist": "{Side}Wrist", "hand_end": "{s}Fingers",
        "mid": "Chest", "neck": "Chest2", "head": "Head", "head_end": "Head_End",
    },
}
# MakeHuman game_engine bone -> the two semantic points it spans ({S}: l/r bone suffix).
_LIMBS = {
    "neck_01": ("neck", "head"), "head": ("head", "head_end"),
    "clavicle_{S}": ("clav_{S}", "shoulder_{S}"), "upperarm_{S}": ("shoulder_{S}", "elbow_{S}"),
    "lowerarm_{S}": ("elbow_{S}", "wrist_{S}"), "hand_{S}": ("wrist_{S}", "hand_end_{S}"),
    "thigh_{S}": ("hip_{S}", "knee_{S}"), "calf_{S}": ("knee_{S}", "ankle_{S}"),
    "foot_{S}": ("ankle_{S}", "toe_{S}"), "ball_{S}": ("toe_{S}", "toe_end_{S}"),
}
_LOWER_TRUNK = ("pelvis", "spine_01")   # frame: hip centre -> mid spine, hip line
_UPPER_TRUNK = ("spine_02", "spine_03")  # frame: mid spine -> neck base, shoulder line


def supported_conventions() -> tuple[str, ...]:
    return tuple(_POINTS)


def _expand_limbs() -> dict[str, tuple[str, str]]:
    out = {}
    for bone, (a, b) in _LIMBS.items():
        if "{S}" in bone:
            for s in ("l", "r"):
                out[bone.replace("{S}", s)] = (a.replace("{S}", s), b.replace("{S}", s))
        else:
            out[bone] = (a, b)
    return out


LIMB_BONES = _expand_limbs()


def semantic_points(clip: BvhClip, convention: str) -> dict[str, int]:
    """Semantic point name (``hip_l``, ``mid``...) -> the clip's joint index."""
    if convention not in _POINTS:
        raise ValueError(f"{clip.source}: no retargeting table for the {convention!r} naming convention "
                         f"(supported: {', '.join(_POINTS)})")
    lookup = {n.split(":")[-1]: i for i, n in enumerate(clip.names)}
    out = {}
    for key, template in _POINTS[convention].items():
        sides = (("l", "L", "Left"), ("r", "R", "Right")) if "{" in template else ((None, None, None),)
        for low, short, long in sides:
            name = template.replace("{s}", short or "").replace("{Side}", long or "")
            if name not in lookup:
                raise ValueError(f"{clip.source}: joint {name!r} missing for the {convention} retargeting")
            out[key if low is None else f"{key}_{low}"] = lookup[name]
    return out


# -- the body -----------------------------------------------------------------------------------

def obj_to_world(points_dm) -> np.ndarray:
    """MakeHuman OBJ coordinates (Y up, facing +Z, decimetres) -> Blender axes metres, facing -Y."""
    p = np.asarray(points_dm, float)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1) * DM_TO_M


@dataclass
class Body:
    rest: np.ndarray            # (V, 3) rest vertices, world metres (performer facing -Y, soles at z=0)
    faces: list                 # polygons over ``rest`` (quads and triangles)
    face_group: np.ndarray      # (P,) index into ``groups`` of each polygon's OBJ group
    groups: tuple[str, ...]
    bone_names: tuple[str, ...]
    parents: np.ndarray         # (B,) parent bone index, -1 for the root
    heads: np.ndarray           # (B, 3) rest bone heads, world metres
    tails: np.ndarray
    weights: np.ndarray         # (V, B) rows sum to 1
    face_bone: np.ndarray = field(default=None)  # (P,) the bone carrying most of each polygon's weight

    def __post_init__(self):
        if self.face_bone is None:
            dominant = self.weights.argmax(axis=1)
            self.face_bone = np.array([np.bincount(dominant[f], minlength=len(self.bone_names)).argmax()
                                       for f in self.faces])

    def bone(self, name: str) -> int:
        return self.bone_names.index(name)

    @property
    def triangles(self) -> np.ndarray:
        """(T, 3) the polygons fanned into triangles."""
        tris = []
        for f in self.faces:
            for k in range(1, len(f) - 1):
                tris.append((f[0], f[k], f[k + 1]))
        return np.asarray(tris, np.int64)


def load_body(shared_data, rig: str = "game_engine") -> Body:
    """The MakeHuman base body with its eyes and hair cap, the rig's bones and the GT skin weights."""
    root = Path(shared_data).joinpath(*MAKEHUMAN_DIR)
    obj = root / "base.obj"
    if not obj.is_file():
        raise FileNotFoundError(f"MakeHuman base mesh not found: {obj}")
    verts, faces, fgroups = [], [], []
    group = None
    with obj.open() as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append(line.split()[1:4])
            elif line.startswith("g "):
                group = line.split(None, 1)[1].strip()
            elif line.startswith("f ") and group in BODY_GROUPS:
                faces.append([int(tok.split("/")[0]) - 1 for tok in line.split()[1:]])
                fgroups.append(BODY_GROUPS.index(group))
    verts = np.asarray(verts, float)
    used = np.unique(np.concatenate([np.asarray(f) for f in faces]))
    remap = np.full(len(verts), -1, np.int64)
    remap[used] = np.arange(len(used))
    faces = [list(remap[f]) for f in faces]
    rest = obj_to_world(verts[used])

    bones = json.loads((root / "derived" / f"gt_bones_{rig}.json").read_text())
    names = tuple(bones)
    index = {b: i for i, b in enumerate(names)}
    heads = obj_to_world(np.array([bones[b]["head"] for b in names], float))
    tails = obj_to_world(np.array([bones[b]["tail"] for b in names], float))
    parents = np.array([index.get(bones[b].get("parent") or "", -1) for b in names], np.int64)
    data = json.loads((root / "rigs" / f"weights.{rig}.json").read_text())["weights"]
    w = np.zeros((len(verts), len(names)))
    for bone, pairs in data.items():
        if bone in index and pairs:
            arr = np.asarray(pairs, float)
            w[arr[:, 0].astype(np.int64), index[bone]] += arr[:, 1]
    w = w[used]
    s = w.sum(axis=1, keepdims=True)
    if (s <= 0).any():
        raise ValueError(f"{root}: {int((s <= 0).sum())} body vertices carry no skin weight")
    w /= s
    sole = rest[:, 2].min()
    shift = np.array([0.0, 0.0, -sole])
    return Body(rest + shift, faces, np.asarray(fgroups), BODY_GROUPS, names, parents,
                heads + shift, tails + shift, w)


def _order(parents: np.ndarray) -> list[int]:
    """Bone indices with every parent before its children."""
    done, order = set(), []
    while len(order) < len(parents):
        for b, p in enumerate(parents):
            if b not in done and (p < 0 or p in done):
                done.add(b)
                order.append(b)
    return order


# -- rotations ----------------------------------------------------------------------------------

def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


def swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(F, 3, 3) the smallest rotations taking unit vectors ``a`` (F, 3) onto ``b`` (F, 3)."""
    a, b = _unit(a), _unit(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    c = np.einsum("fi,fi->f", a, b)
    # Opposite vectors: any axis perpendicular to a.
    anti = (s < 1e-9) & (c < 0)
    if anti.any():
        perp = np.cross(a[anti], np.array([1.0, 0.0, 0.0]))
        weak = np.linalg.norm(perp, axis=-1) < 1e-6
        perp[weak] = np.cross(a[anti][weak], np.array([0.0, 1.0, 0.0]))
        axis[anti] = _unit(perp)
        s[anti] = 0.0
    k = _unit(axis)
    kx = np.zeros(a.shape[:-1] + (3, 3))
    kx[..., 0, 1], kx[..., 0, 2] = -k[..., 2], k[..., 1]
    kx[..., 1, 0], kx[..., 1, 2] = k[..., 2], -k[..., 0]
    kx[..., 2, 0], kx[..., 2, 1] = -k[..., 1], k[..., 0]
    eye = np.broadcast_to(np.eye(3), kx.shape)
    angle = np.arctan2(s, c)
    sa, ca = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return eye + sa * kx + (1.0 - ca) * (kx @ kx)


def frame_from(up: np.ndarray, side: np.ndarray) -> np.ndarray:
    """(..., 3, 3) orthonormal frames, columns (side, up, side x up)."""
    y = _unit(up)
    x = _unit(side - y * np.einsum("...i,...i->...", side, y)[..., None])
    return np.stack([x, y, np.cross(x, y)], axis=-1)


# -- a clip on the body -------------------------------------------------------------------------

@dataclass
class Placement:
    """Where the performer stands relative to the camera (world = Blender axes, camera at origin
    looking +Y): hip-centre travel centred ``distance_m`` in front of the camera, floor
    ``camera_height_m`` below it, facing the camera at the first frame turned by ``yaw_deg`` to
    their left; pushed back until nothing comes nearer than ``min_depth_m``."""
    distance_m: float = 2.6
    camera_height_m: float = 0.9
    yaw_deg: float = 0.0
    min_depth_m: float = 1.3


@dataclass
class PosedClip:
    body: Body
    frame_rows: np.ndarray      # (F,) the BVH rows posed
    time_s: np.ndarray          # (F,) seconds from the first posed row
    rotations: np.ndarray       # (F, B, 3, 3) each bone's world rotation from its rest
    heads: np.ndarray           # (F, B, 3) posed bone heads, world metres
    floor_z: float              # world height of the floor
    source: str = ""
    convention: str = ""
    scale: float = 1.0          # MakeHuman leg length / the clip's

    def __len__(self) -> int:
        return len(self.frame_rows)

    def vertices(self, i: int) -> np.ndarray:
        """(V, 3) the skinned body at posed frame ``i``, world metres (linear blend skinning)."""
        b = self.body
        rot = self.rotations[i]                                   # (B, 3, 3)
        trans = self.heads[i] - np.einsum("bij,bj->bi", rot, b.heads)
        blend = b.weights @ np.concatenate([rot.reshape(-1, 9), trans], axis=1)   # (V, 12)
        return np.einsum("vij,vj->vi", blend[:, :9].reshape(-1, 3, 3), b.rest) + blend[:, 9:]

    def joints_world(self) -> np.ndarray:
        """(F, 15, 3) the capture joints on the posed rig, world metres."""
        index = {n: i for i, n in enumerate(self.body.bone_names)}
        out = np.zeros((len(self), joints.JOINT_COUNT, 3))
        for name, bone in GAME_ENGINE_JOINTS.items():
            out[:, joints.JOINT_INDEX[name]] = self.heads[:, index[bone]]
        hips = 0.5 * (self.heads[:, index["thigh_l"]] + self.heads[:, index["thigh_r"]])
        out[:, joints.TORSO] = 0.5 * (hips + self.heads[:, index["neck_01"]])
        return out

    def joints_mm(self) -> np.ndarray:
        """(F, 15, 3) the capture joints in sensor millimetres (NiTE axes)."""
        return joints.blender_to_nite(self.joints_world())


def pose_clip(body: Body, clip: BvhClip | str | Path, frames=None, every: int = 1,
              placement: Placement = Placement(), convention: str | None = None) -> PosedClip:
    """The body driven by a BVH clip: bone rotations and heads for the chosen rows.

    ``frames``: a slice / index array of BVH rows (default: all but a converter's T-pose reference
    frame), then every ``every``-th of them.
    """
    if not isinstance(clip, BvhClip):
        clip = load_bvh(clip)
    convention = convention or detect_convention(clip.names)
    pts_index = semantic_points(clip, convention)
    start = 1 if is_reference_frame(clip) else 0
    rows = np.arange(clip.frame_count)[start:]
    if frames is not None:
        rows = rows[frames] if isinstance(frames, slice) else np.asarray(frames, np.int64)
    rows = rows[::max(1, int(every))]
    if len(rows) == 0:
        raise ValueError(f"{clip.source}: no frames to pose")
    pos = clip.global_positions(rows)                              # file units and axes
    first = clip.global_positions(slice(start, start + 1))[0]
    p = {k: pos[:, j] for k, j in pts_index.items()}
    p0 = {k: first[j] for k, j in pts_index.items()}

    # File axes -> world: the performer's up, left and forward at the clip's first frame.
    hipc0 = 0.5 * (p0["hip_l"] + p0["hip_r"])
    up_file = p0["neck"] - hipc0
    axis = int(np.argmax(np.abs(up_file)))
    up_v = np.zeros(3)
    up_v[axis] = math.copysign(1.0, up_file[axis])
    left0 = (p0["hip_l"] - p0["hip_r"]) + (p0["shoulder_l"] - p0["shoulder_r"])
    left0 = _unit(left0 - up_v * (left0 @ up_v))
    fwd0 = np.cross(left0, up_v)
    a = math.radians(placement.yaw_deg)
    left_w = np.array([math.cos(a), math.sin(a), 0.0])
    fwd_w = np.array([math.sin(a), -math.cos(a), 0.0])
    to_world = np.stack([left_w, fwd_w, [0.0, 0.0, 1.0]], axis=1) @ np.stack([left0, fwd0, up_v])
    pw = {k: v @ to_world.T for k, v in p.items()}

    # Scale: the body's legs over the clip's.
    bi = {n: i for i, n in enumerate(body.bone_names)}
    def body_len(a_, b_):
        return float(np.linalg.norm(body.heads[bi[a_]] - body.heads[bi[b_]]))
    mh_leg = body_len("thigh_l", "calf_l") + body_len("calf_l", "foot_l")
    clip_leg = float(np.linalg.norm(p0["knee_l"] - p0["hip_l"]) + np.linalg.norm(p0["ankle_l"] - p0["knee_l"]))
    if not clip_leg > 0:
        raise ValueError(f"{clip.source}: the clip's legs have no length")
    scale = mh_leg / clip_leg
    pw = {k: v * scale for k, v in pw.items()}

    f = len(rows)
    nb = len(body.bone_names)
    rot = np.zeros((f, nb, 3, 3))
    heads = np.zeros((f, nb, 3))
    hipc = 0.5 * (pw["hip_l"] + pw["hip_r"])
    rest_dir = body.tails - body.heads
    side_rest = np.array([1.0, 0.0, 0.0])
    lower_rest = frame_from(body.heads[bi["spine_02"]] - body.heads[bi["pelvis"]], side_rest)
    upper_rest = frame_from(body.heads[bi["neck_01"]] - body.heads[bi["spine_02"]], side_rest)
    lower = frame_from(pw["mid"] - hipc, pw["hip_l"] - pw["hip_r"]) @ lower_rest.T
    upper = frame_from(pw["neck"] - pw["mid"], pw["shoulder_l"] - pw["shoulder_r"]) @ upper_rest.T
    for b in _order(body.parents):
        name = body.bone_names[b]
        parent = body.parents[b]
        g_parent = rot[:, parent] if parent >= 0 else np.broadcast_to(np.eye(3), (f, 3, 3))
        if name in _LOWER_TRUNK:
            rot[:, b] = lower
        elif name in _UPPER_TRUNK:
            rot[:, b] = upper
        elif name in LIMB_BONES:
            ha, ta = LIMB_BONES[name]
            carried = np.einsum("fij,j->fi", g_parent, rest_dir[b])
            rot[:, b] = swing(carried, pw[ta] - pw[ha]) @ g_parent
        else:  # Root, fingers: rigid with the parent
            rot[:, b] = g_parent
        if parent >= 0:
            heads[:, b] = heads[:, parent] + np.einsum("fij,j->fi", g_parent, body.heads[b] - body.heads[parent])
    # Translate so the body's hip centre follows the clip's.
    body_hipc = 0.5 * (heads[:, bi["thigh_l"]] + heads[:, bi["thigh_r"]])
    heads += (hipc - body_hipc)[:, None]

    # The floor: where the soles are over the clip (low percentile: a jump leaves it).
    sole = np.minimum.reduce([
        heads[:, bi["foot_l"], 2] - (body.heads[bi["foot_l"], 2]),
        heads[:, bi["foot_r"], 2] - (body.heads[bi["foot_r"], 2]),
        heads[:, bi["ball_l"], 2] - (body.heads[bi["ball_l"], 2]),
        heads[:, bi["ball_r"], 2] - (body.heads[bi["ball_r"], 2]),
    ])
    ground = float(np.percentile(sole, 5.0))
    hipc_now = 0.5 * (heads[:, bi["thigh_l"]] + heads[:, bi["thigh_r"]])
    centre = 0.5 * (hipc_now.min(axis=0) + hipc_now.max(axis=0))
    offset = np.array([-centre[0], placement.distance_m - centre[1], -placement.camera_height_m - ground])
    heads += offset
    # Nothing nearer the camera than min_depth_m: push back (a body part can be up to ~0.9 m in
    # front of the joints' own depth, a hand reaching out; the vertices decide).
    near = float(np.min(heads[..., 1]))
    margin = 0.15  # skin in front of the bone heads
    if near - margin < placement.min_depth_m:
        heads[..., 1] += placement.min_depth_m - (near - margin)
    time_s = (rows - rows[0]) * clip.frame_time
    return PosedClip(body, rows, time_s, rot, heads, -placement.camera_height_m, str(clip.source),
                     convention, scale)


def load_truth(folder) -> dict:
    """``truth.json`` of a rendered folder, positions as an (F, 15, 3) array."""
    path = Path(folder) / "truth.json"
    try:
        truth = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read the rendered truth: {exc}") from exc
    truth["positions_mm"] = np.asarray(truth["positions_mm"], float)
    return truth
