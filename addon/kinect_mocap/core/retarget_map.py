"""Which bone of a user's armature each capture bone drives: names cleaned and guessed, presets,
user maps, and the check of a map against the armature's tree and rest geometry. No bpy.

A target armature is described by :class:`TargetSkeleton` (names, parents, world-space rest heads,
tails and bone frames), which the bpy layer reads from an object and the tests build from presets.

Names are cleaned of case, separators, numbering and the prefixes exporters add (``mixamorig:``,
``mixamorig1:``, ``DEF-``/``ORG-``, ``Bip01 ``/``Bip001 ``, ``CC_Base_``, ``J_Bip_C_``/``J_Bip_L_``,
``ValveBiped.``, ``Armature|``); a side token (``L``/``R``/``Left``/``Right`` as a word, ``.l``,
``_L``, ``l_``, Daz's ``lShldr``) gives the side. Names alone are not trusted: :func:`check_map`
verifies that every chain runs down the tree (hip -> knee -> foot, shoulder -> elbow -> hand), that
legs go down, and that the bones called left are on the character's left (seen from its toes),
swapping the sides when a rig names them from the viewer's side.
"""
from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import joints

CAPTURE_BONES: tuple[str, ...] = tuple(b.name for b in joints.BONES)

# The capture bone whose head is each bone's tail: a bone's direction runs from its head to there.
NEXT_BONE: dict[str, str] = {
    "PELVIS": "TORSO", "TORSO": "NECK", "NECK": "HEAD",
    "LEFT_CLAVICLE": "LEFT_SHOULDER", "LEFT_SHOULDER": "LEFT_ELBOW", "LEFT_ELBOW": "LEFT_HAND",
    "RIGHT_CLAVICLE": "RIGHT_SHOULDER", "RIGHT_SHOULDER": "RIGHT_ELBOW", "RIGHT_ELBOW": "RIGHT_HAND",
    "LEFT_HIP": "LEFT_KNEE", "LEFT_KNEE": "LEFT_FOOT", "RIGHT_HIP": "RIGHT_KNEE", "RIGHT_KNEE": "RIGHT_FOOT",
}
# The chains checked against the tree: each bone must sit below the one before it.
CHAINS: tuple[tuple[str, ...], ...] = (
    ("PELVIS", "TORSO", "NECK", "HEAD"),
    ("TORSO", "LEFT_CLAVICLE", "LEFT_SHOULDER", "LEFT_ELBOW", "LEFT_HAND"),
    ("TORSO", "RIGHT_CLAVICLE", "RIGHT_SHOULDER", "RIGHT_ELBOW", "RIGHT_HAND"),
    ("PELVIS", "LEFT_HIP", "LEFT_KNEE", "LEFT_FOOT"),
    ("PELVIS", "RIGHT_HIP", "RIGHT_KNEE", "RIGHT_FOOT"),
)
REQUIRED: tuple[str, ...] = ("PELVIS", "LEFT_SHOULDER", "LEFT_ELBOW", "RIGHT_SHOULDER", "RIGHT_ELBOW",
                             "LEFT_HIP", "LEFT_KNEE", "RIGHT_HIP", "RIGHT_KNEE")

PRESET_DIR = Path(__file__).resolve().parent / "retarget_presets"


class BoneMapError(ValueError):
    """A bone map that cannot drive the armature; the message names the bones and what is wrong."""


@dataclass
class TargetSkeleton:
    """A target armature's rest pose in world space (metres): what retargeting and the checks read."""
    names: list[str]
    parents: np.ndarray        # (N,) index of the parent bone, -1 for a root
    heads: np.ndarray          # (N, 3)
    tails: np.ndarray          # (N, 3)
    frames: np.ndarray         # (N, 3, 3) rest bone axes as columns (Y along the bone), orthonormal
    object_scale: float = 1.0  # world metres per armature unit (a centimetre FBX import: 0.01)

    def __post_init__(self):
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.heads = np.asarray(self.heads, dtype=np.float64)
        self.tails = np.asarray(self.tails, dtype=np.float64)
        self.frames = np.asarray(self.frames, dtype=np.float64)
        self.index = {n: i for i, n in enumerate(self.names)}
        kids: list[list[int]] = [[] for _ in self.names]
        for i, p in enumerate(self.parents):
            if p >= 0:
                kids[p].append(i)
        self.children = kids

    def ancestors(self, i: int) -> list[int]:
        out = []
        p = int(self.parents[i])
        while p >= 0:
            out.append(p)
            p = int(self.parents[p])
        return out

    def path_down(self, top: int, bottom: int) -> list[int] | None:
        """Bones from ``top`` down to ``bottom``'s parent (``top`` first), or None when ``bottom`` is
        not below ``top``."""
        chain = []
        b = int(self.parents[bottom])
        while b >= 0 and b != top:
            chain.append(b)
            b = int(self.parents[b])
        if b != top:
            return None
        return [top] + chain[::-1]

    def signature(self) -> str:
        """Same bone names, same signature: how a saved user map is found again."""
        return hashlib.sha1("\n".join(sorted(self.names)).encode()).hexdigest()[:16]


@dataclass
class BoneMap:
    """capture bone -> target bone name (None: not driven), and how it was made."""
    bones: dict[str, str | None]
    source: str = "guessed"
    notes: list[str] = field(default_factory=list)

    def mapped(self) -> dict[str, str]:
        return {c: t for c, t in self.bones.items() if t}

    def to_json(self, skeleton: TargetSkeleton | None = None) -> dict:
        out = {"format": "kinect_mocap bone map", "version": 1, "map": {c: self.bones.get(c) for c in CAPTURE_BONES}}
        if skeleton is not None:
            out["signature"] = skeleton.signature()
            out["bone_names"] = sorted(skeleton.names)
        return out


# -- names -------------------------------------------------------------------------------------

_PREFIXES = (
    re.compile(r"^.*\|"),                         # Armature|Hips (FBX/glTF object paths)
    re.compile(r"^[A-Za-z0-9_]*:"),               # mixamorig:, mixamorig1:, any namespace
    re.compile(r"^ValveBiped\.", re.I),
    re.compile(r"^(DEF|ORG)[-_.]", re.I),
    re.compile(r"^Bip0*1[ _]", re.I),
    re.compile(r"^CC_Base_", re.I),
    re.compile(r"^J_Bip_", re.I),                 # VRoid: J_Bip_C_Hips, J_Bip_L_UpperArm (side kept)
)
_WORDS = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")
_SIDE = {"l": "L", "left": "L", "r": "R", "right": "R", "c": "C", "center": "C", "centre": "C", "m": "C"}
# Words that say a bone is a helper, not the deforming chain a capture bone should drive.
_HELPER = {"ik", "mch", "twist", "pole", "target", "tweak", "parent", "nub", "end", "socket", "roll",
           "helper", "corrective", "vis", "prop", "weapon", "jiggle", "breast", "eye", "jaw", "tongue",
           "ear", "tip", "thumb", "index", "middle", "ring", "pinky", "finger", "toe", "ball", "heel"}
# Words without meaning for the role.
_NOISE = {"fk", "bend", "jnt", "joint", "bone", "base", "bip", "def", "org", "sec", "ctrl", "c"}

ROLE_KEYS: dict[str, set[str]] = {
    "PELVIS": {"hips", "pelvis", "hip", "cog"},
    "TORSO": {"spine", "lowerback", "abdomen", "abdomenlower", "abdomenupper", "waist", "spinelower"},
    "NECK": {"neck", "necklower", "neckupper"},
    "HEAD": {"head"},
    "CLAVICLE": {"clavicle", "shoulder", "collar", "clav"},
    "SHOULDER": {"upperarm", "arm", "shldr", "uparm", "humerus"},
    "ELBOW": {"forearm", "lowerarm", "elbow", "loarm", "radius"},
    "HAND": {"hand", "wrist"},
    "HIP": {"thigh", "upleg", "upperleg", "femur"},
    "KNEE": {"calf", "shin", "leg", "lowerleg", "knee", "loleg", "tibia"},
    "FOOT": {"foot", "ankle"},
}


def clean_name(name: str) -> tuple[str, str, int]:
    """(side 'L'/'R'/'', key, number): ``mixamorig:LeftUpLeg`` -> ('L', 'upleg', 0),
    ``spine_03`` -> ('', 'spine', 3), ``CC_Base_L_Upperarm`` -> ('L', 'upperarm', 0)."""
    s = name.strip()
    for rx in _PREFIXES:
        s = rx.sub("", s, count=1)
    side, words, number = "", [], 0
    parts = [w for w in _WORDS.findall(s)]
    for k, w in enumerate(parts):
        low = w.lower()
        if low.isdigit():
            number = int(low)
            continue
        if low in _SIDE and (len(parts) > 1):
            if _SIDE[low] != "C":
                side = side or _SIDE[low]
            continue
        words.append(low)
    # Daz / MPFB style: "lShldrBend", "lowerleg01.L" are split above; "Lhand" (one word) is not.
    key = "".join(w for w in words if w not in _NOISE) or "".join(words)
    return side, key, number


def _is_helper(name: str) -> bool:
    s = name
    for rx in _PREFIXES:
        s = rx.sub("", s, count=1)
    words = {w.lower() for w in _WORDS.findall(s)}
    return bool(words & _HELPER) or name.upper().startswith(("MCH-", "IK-", "VIS_", "WGT-"))


def _role_of(name: str) -> tuple[str | None, str]:
    side, key, _ = clean_name(name)
    for role, keys in ROLE_KEYS.items():
        if key in keys:
            return role, side
    return None, side


def _capture_name(role: str, side: str) -> str | None:
    if role in ("PELVIS", "TORSO", "NECK", "HEAD"):
        return role
    if side not in ("L", "R"):
        return None
    prefix = "LEFT_" if side == "L" else "RIGHT_"
    return prefix + {"CLAVICLE": "CLAVICLE", "SHOULDER": "SHOULDER", "ELBOW": "ELBOW", "HAND": "HAND",
                     "HIP": "HIP", "KNEE": "KNEE", "FOOT": "FOOT"}[role]


def _common_prefix(names) -> int:
    """Length of a prefix every bone shares up to a separator (a character's ``Hero_``), else 0."""
    import os
    common = os.path.commonprefix(list(names))
    cut = max((common.rfind(ch) for ch in " _:.|-"), default=-1)
    return cut + 1 if len(names) > 3 and cut >= 0 else 0


def guess_map(skeleton: TargetSkeleton, checked: bool = True) -> BoneMap:
    """A map from names alone, choosing among candidates by the tree (the one nearest the root,
    the deforming bone over its DEF/ORG copy), then checked and side-corrected by :func:`check_map`
    (``checked=False``: the raw guess, for the editor to start from)."""
    candidates: dict[str, list[int]] = {c: [] for c in CAPTURE_BONES}
    strip = _common_prefix(skeleton.names)
    for i, full_name in enumerate(skeleton.names):
        name = full_name[strip:]
        if _is_helper(name):
            continue
        role, side = _role_of(name)
        if role is None:
            continue
        if role == "PELVIS" and side in ("L", "R"):
            continue  # a side "hip" is a hip joint bone, not the pelvis
        cap = _capture_name(role, side)
        if cap is not None:
            candidates[cap].append(i)
    depth = {i: len(skeleton.ancestors(i)) for i in range(len(skeleton.names))}

    def rank(i):
        prefixed = bool(re.match(r"^(DEF|ORG)[-_.]", skeleton.names[i], re.I))
        return (prefixed, depth[i], skeleton.names[i])

    bones: dict[str, str | None] = {}
    for cap, found in candidates.items():
        bones[cap] = skeleton.names[min(found, key=rank)] if found else None
    # A first spine bone whose head sits on the pelvis's (CMU's LowerBack) gives no direction: the
    # next spine bone down the tree does.
    if bones["PELVIS"] and bones["TORSO"]:
        h = skeleton.heads
        top = h[skeleton.index[bones["PELVIS"]]]
        height = float(np.ptp(h[:, 2])) or 1.0
        ok = [i for i in candidates["TORSO"] if np.linalg.norm(h[i] - top) > 0.03 * height]
        if ok:
            bones["TORSO"] = skeleton.names[min(ok, key=rank)]
    if bones["NECK"] is None and bones["HEAD"]:
        p = int(skeleton.parents[skeleton.index[bones["HEAD"]]])
        if p >= 0 and skeleton.names[p] not in bones.values():
            bones["NECK"] = skeleton.names[p]
    # A spine bone named "chest"/"spine2" may be the only one; the pelvis falls back to the spine's parent.
    if bones["PELVIS"] is None and bones["TORSO"] is not None:
        p = int(skeleton.parents[skeleton.index[bones["TORSO"]]])
        if p >= 0:
            bones["PELVIS"] = skeleton.names[p]
    bone_map = BoneMap(bones, source="guessed from bone names")
    if not checked:
        return bone_map
    return check_map(skeleton, bone_map, fix_sides=True)


# -- the checks --------------------------------------------------------------------------------

def _up_forward(skeleton: TargetSkeleton, bones: dict) -> tuple[np.ndarray, np.ndarray | None]:
    h = skeleton.heads
    ix = skeleton.index
    up = np.array([0.0, 0.0, 1.0])
    top = bones.get("HEAD") or bones.get("NECK")
    if bones.get("PELVIS") and top:
        v = h[ix[top]] - h[ix[bones["PELVIS"]]]
        if np.linalg.norm(v) > 1e-6:
            up = v / np.linalg.norm(v)
    forward = []
    for side in ("LEFT_FOOT", "RIGHT_FOOT"):
        name = bones.get(side)
        if not name:
            continue
        f = ix[name]
        ahead = [h[c] - h[f] for c in skeleton.children[f]]
        ahead.append(skeleton.tails[f] - h[f])
        for v in ahead:
            v = v - up * (v @ up)
            n = np.linalg.norm(v)
            # A toe is ahead of the ankle by a good part of the foot's drop to it; a sideways or
            # vertical stub (a glTF leaf) is not evidence of where the character faces.
            if n > 1e-4:
                forward.append(v / n)
                break
    if not forward:
        return up, None
    fw = np.mean(forward, axis=0)
    n = np.linalg.norm(fw)
    return up, (fw / n if n > 0.5 else None)


def character_axes(skeleton: TargetSkeleton, bone_map: BoneMap) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(up, forward, left) of the character in world space: up from pelvis to head, forward from
    the feet toward the toes (Blender's -Y when the feet say nothing), left = up x forward."""
    up, fw = _up_forward(skeleton, bone_map.bones)
    if fw is None:
        fw = np.array([0.0, -1.0, 0.0])
        fw = fw - up * (fw @ up)
        fw /= np.linalg.norm(fw)
    left = np.cross(up, fw)
    return up, fw, left / np.linalg.norm(left)


def _swap_sides(bones: dict) -> dict:
    out = {}
    for c, t in bones.items():
        other = c.replace("LEFT_", "#").replace("RIGHT_", "LEFT_").replace("#", "RIGHT_")
        out[other] = t
    return out


def map_problems(skeleton: TargetSkeleton, bone_map: BoneMap) -> list[str]:
    """What is wrong with a map (empty when it can drive the armature)."""
    problems = []
    bones = bone_map.bones
    ix = skeleton.index
    for c, t in bones.items():
        if c not in CAPTURE_BONES:
            problems.append(f"{c!r} is not a capture bone (expected one of {', '.join(CAPTURE_BONES)})")
        elif t and t not in ix:
            problems.append(f"{c} -> {t!r}: the armature has no bone {t!r}")
    if problems:
        return problems
    for c in REQUIRED:
        if not bones.get(c):
            problems.append(f"{c}: no bone of the armature is mapped to it")
    used: dict[str, str] = {}
    for c, t in bones.items():
        if t:
            if t in used:
                problems.append(f"{t} is mapped to both {used[t]} and {c}")
            used[t] = c
    for chain in CHAINS:
        present = [c for c in chain if bones.get(c)]
        for upper, lower in zip(present, present[1:]):
            a, b = ix[bones[upper]], ix[bones[lower]]
            if a not in skeleton.ancestors(b):
                problems.append(f"{lower} -> {bones[lower]} is not below {upper} -> {bones[upper]} in the bone tree")
    if problems:
        return problems
    up, _fw, left = character_axes(skeleton, bone_map)
    h = skeleton.heads
    for side in ("LEFT", "RIGHT"):
        hip, knee, foot = (bones.get(f"{side}_{j}") for j in ("HIP", "KNEE", "FOOT"))
        chain = [(n, bones[n]) for n in (f"{side}_HIP", f"{side}_KNEE", f"{side}_FOOT") if bones.get(n)]
        for (ua, a), (ub, b) in zip(chain, chain[1:]):
            if (h[ix[b]] - h[ix[a]]) @ up >= 0:
                problems.append(f"{ub} -> {b} is not below {ua} -> {a}: a leg runs hip -> knee -> foot, downward")
        del hip, knee, foot
    lat = {}
    for name in ("LEFT_HIP", "RIGHT_HIP", "LEFT_SHOULDER", "RIGHT_SHOULDER"):
        lat[name] = float((h[ix[bones[name]]] - h[ix[bones["PELVIS"]]]) @ left)
    for part in ("HIP", "SHOULDER"):
        if not lat[f"LEFT_{part}"] > lat[f"RIGHT_{part}"]:
            problems.append(f"LEFT_{part} -> {bones[f'LEFT_{part}']} is not on the character's left of "
                            f"RIGHT_{part} -> {bones[f'RIGHT_{part}']} (left seen from the toes)")
    return problems


def check_map(skeleton: TargetSkeleton, bone_map: BoneMap, fix_sides: bool = False) -> BoneMap:
    """Raise :class:`BoneMapError` naming every problem; with ``fix_sides`` a map whose only fault is
    left and right named from the viewer's side is swapped (and says so in its notes)."""
    problems = map_problems(skeleton, bone_map)
    if problems and fix_sides and any("character's left" in p for p in problems):
        swapped = BoneMap(_swap_sides(bone_map.bones), bone_map.source,
                          bone_map.notes + ["left and right swapped: the bones named left are on the "
                                            "character's right (seen from its toes)"])
        if not map_problems(skeleton, swapped):
            return swapped
    if problems:
        raise BoneMapError("bone map does not fit the armature: " + "; ".join(problems))
    return bone_map


# -- presets and saved maps --------------------------------------------------------------------

_SIDE_WORDS = {"{Side}": ("Left", "Right"), "{side}": ("left", "right"), "{SIDE}": ("LEFT", "RIGHT"),
               "{L}": ("L", "R"), "{l}": ("l", "r"), "{s}": ("l_", "r_")}


def _expand(text: str, k: int) -> str:
    for token, pair in _SIDE_WORDS.items():
        text = text.replace(token, pair[k])
    return text


def _expand_rows(rows):
    out = []
    for row in rows:
        if any("{" in str(x) for x in row):
            out += [[_expand(str(x), k) for x in row] for k in (0, 1)]
        else:
            out.append(list(row))
    return out


def _expand_dict(d: dict) -> dict:
    out = {}
    for key, value in d.items():
        if "{" in key or "{" in str(value):
            for k in (0, 1):
                out[_expand(key, k)] = _expand(value, k) if value else value
        else:
            out[key] = value
    return out


def load_presets(folder: Path | None = None) -> dict[str, dict]:
    """Every preset file (``retarget_presets/*.json``) by its ``rig`` name, the left/right
    placeholders (``{Side}``, ``{L}``, ``{l}``, ``{SIDE}``) expanded."""
    out = {}
    for path in sorted((folder or PRESET_DIR).glob("*.json")):
        data = json.loads(path.read_text())
        data["file"] = str(path)
        data["key"] = path.stem
        data["map"] = _expand_dict(data["map"])
        if "bones" in data:
            data["bones"] = _expand_rows(data["bones"])
        if "follows" in data:
            data["follows"] = _expand_dict(data["follows"])
        out[data["rig"]] = data
    return out


# The rest pose the preset files' landmarks name: an adult of 1.78 m in a T-pose, metres, Z up,
# facing -Y, the character's left at +X. Arm points are turned down about the shoulder for an
# A-pose (45 degrees) or relaxed arms (75).
_CENTRE = {"ground": (0, 0, 0), "fwd_ground": (0, -0.3, 0), "pelvis": (0, 0.0, 0.98), "behind_pelvis": (0, 0.3, 0.98),
           "fwd_pelvis": (0, -0.2, 0.98), "spine0": (0, 0.01, 1.05), "spine1": (0, 0.015, 1.15),
           "spine2": (0, 0.01, 1.27), "spine3": (0, 0.0, 1.37), "neck": (0, 0.0, 1.47), "neck1": (0, -0.005, 1.53),
           "head": (0, -0.01, 1.60), "head_top": (0, -0.01, 1.78)}
_SIDED = {"clav": (0.02, -0.01, 1.43), "shoulder": (0.17, 0.0, 1.43), "elbow": (0.45, 0.01, 1.43),
          "wrist": (0.71, 0.0, 1.43), "finger": (0.80, -0.005, 1.43), "finger_end": (0.88, -0.005, 1.43),
          "thumb": (0.74, -0.04, 1.42), "thumb_end": (0.79, -0.07, 1.42), "eye": (0.03, -0.08, 1.68),
          "hip": (0.09, 0.0, 0.93), "knee": (0.10, -0.01, 0.51), "ankle": (0.10, 0.03, 0.08),
          "toe": (0.10, -0.10, 0.02), "toe_end": (0.10, -0.17, 0.02)}
_ARM = ("elbow", "wrist", "finger", "finger_end", "thumb", "thumb_end")
POSES = {"T": 0.0, "A": 45.0, "relaxed": 75.0}


def landmarks(arm_down_deg: float = 0.0) -> dict[str, np.ndarray]:
    out = {k: np.array(v, float) for k, v in _CENTRE.items()}
    a = np.radians(arm_down_deg)
    for side, sign in (("l_", 1.0), ("r_", -1.0)):
        for k, v in _SIDED.items():
            out[side + k] = np.array([sign * v[0], v[1], v[2]], float)
        pivot = out[side + "shoulder"]
        c, s = np.cos(a), np.sin(a)
        for k in _ARM:
            d = out[side + k] - pivot
            # Down about the forward axis: +X turns toward -Z on the left, -X toward -Z on the right.
            out[side + k] = pivot + np.array([c * d[0] + sign * s * d[2], d[1], -sign * s * d[0] + c * d[2]])
    return out


def _point(expr: str, marks: dict) -> np.ndarray:
    if ">" in expr:
        a, rest = expr.split(">", 1)
        b, t = rest.split("@")
        return marks[a] + float(t) * (marks[b] - marks[a])
    return marks[expr]


def preset_rest(preset: dict, pose: str = "T") -> tuple[list[str], list[str], np.ndarray, np.ndarray]:
    """(names, parent names, heads, tails) of a preset's armature in a T-pose, A-pose or with
    relaxed arms, built from the preset's landmarks (turned to face +Y for a rig that does)."""
    marks = landmarks(POSES[pose])
    names, parents, heads, tails = [], [], [], []
    for name, parent, head, tail in preset["bones"]:
        names.append(name)
        parents.append(parent)
        heads.append(_point(head, marks))
        tails.append(_point(tail, marks))
    heads, tails = np.array(heads), np.array(tails)
    if preset.get("facing") == "+Y":
        flip = np.array([-1.0, -1.0, 1.0])
        heads, tails = heads * flip, tails * flip
    return names, parents, heads, tails


def mpfb_rest(path) -> tuple[list[str], list[str], np.ndarray, np.ndarray, np.ndarray]:
    """(names, parent names, heads, tails, rolls) of an MPFB2 ``rig.<name>.json`` (its default
    character, Blender Z-up metres, feet at z = -0.82: lifted onto the floor here)."""
    data = json.loads(Path(path).read_text())
    names = list(data)
    heads = np.array([data[n]["head"]["default_position"] for n in names], float)
    tails = np.array([data[n]["tail"]["default_position"] for n in names], float)
    floor = min(heads[:, 2].min(), tails[:, 2].min())
    lift = np.array([0.0, 0.0, -floor])
    return (names, [data[n]["parent"] for n in names], heads + lift, tails + lift,
            np.array([data[n].get("roll", 0.0) for n in names], float))


def _resolve(skeleton: TargetSkeleton, wanted: str) -> str | None:
    """The armature's bone for a preset name: exact, else equal after the exporter prefixes."""
    if wanted in skeleton.index:
        return wanted
    if wanted.startswith("Bip01 "):
        for alt in ("Bip001 " + wanted[6:], "Bip01_" + wanted[6:].replace(" ", "_")):
            if alt in skeleton.index:
                return alt
    strip = wanted
    for rx in _PREFIXES[:2]:
        strip = rx.sub("", strip, count=1)
    for name in skeleton.names:
        other = name
        for rx in _PREFIXES[:2]:
            other = rx.sub("", other, count=1)
        if other == strip:
            return name
    return None


def preset_map(skeleton: TargetSkeleton, presets: dict | None = None) -> BoneMap | None:
    """The best preset whose mapped bones the armature all has (names as published, or with a
    ``mixamorig1:``/``Armature|`` prefix), checked against the tree and geometry; None if none fits."""
    best = None
    for rig, data in (presets or load_presets()).items():
        bones = {}
        for c in CAPTURE_BONES:
            wanted = data["map"].get(c)
            bones[c] = _resolve(skeleton, wanted) if wanted else None
            if wanted and bones[c] is None:
                bones = None
                break
        if bones is None:
            continue
        listed = [row[0] for row in data.get("bones", ())]
        score = (sum(1 for t in bones.values() if t),
                 sum(1 for c, t in bones.items() if t and t == data["map"].get(c)),
                 sum(1 for n in listed if n in skeleton.index))
        if best is None or score > best[0]:
            best = (score, rig, bones, data)
    if best is None:
        return None
    _, rig, bones, data = best
    notes = [data["note"]] if data.get("note") else []
    try:
        return check_map(skeleton, BoneMap(bones, source=f"preset: {rig}", notes=notes), fix_sides=True)
    except BoneMapError:
        return None


def load_map_file(path, skeleton: TargetSkeleton | None = None) -> BoneMap:
    """A bone map JSON (``{"map": {capture bone: target bone}}``, or the bare dict)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise BoneMapError(f"{path}: cannot read the bone map: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise BoneMapError(f"{path}: line {exc.lineno}: not JSON ({exc.msg})") from None
    raw = data.get("map", data) if isinstance(data, dict) else None
    if not isinstance(raw, dict) or not all(isinstance(k, str) and (v is None or isinstance(v, str))
                                            for k, v in raw.items()):
        raise BoneMapError(f"{path}: expected {{\"map\": {{capture bone: target bone name or null}}}}")
    bad = [k for k in raw if k not in CAPTURE_BONES]
    if bad:
        raise BoneMapError(f"{path}: {', '.join(bad)}: not capture bones (expected {', '.join(CAPTURE_BONES)})")
    bones = {c: raw.get(c) or None for c in CAPTURE_BONES}
    bone_map = BoneMap(bones, source=f"map file {path.name}")
    if skeleton is not None:
        try:
            check_map(skeleton, bone_map)
        except BoneMapError as exc:
            raise BoneMapError(f"{path}: {exc}") from None
    return bone_map


def save_map_file(path, bone_map: BoneMap, skeleton: TargetSkeleton | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(bone_map.to_json(skeleton), indent=1))
    tmp.replace(path)
    return path


def saved_map_for(skeleton: TargetSkeleton, folder) -> BoneMap | None:
    """The user map saved for an armature with the same bone names, if there is one that still fits."""
    path = Path(folder) / f"{skeleton.signature()}.json"
    if not path.is_file():
        return None
    try:
        return load_map_file(path, skeleton)
    except BoneMapError:
        return None


def auto_map(skeleton: TargetSkeleton, user_folder=None, presets: dict | None = None) -> BoneMap:
    """A saved user map for these bone names, else a preset, else a guess from the names."""
    if user_folder is not None:
        saved = saved_map_for(skeleton, user_folder)
        if saved is not None:
            saved.source = "your saved map"
            return saved
    found = preset_map(skeleton, presets)
    if found is not None:
        return found
    return guess_map(skeleton)
