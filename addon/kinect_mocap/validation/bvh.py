"""BVH motion capture as ground truth: a parser, vectorised forward kinematics, a unit guess, and the
map from every skeleton naming convention in ``../shared/data/bvh`` onto the 15 NiTE joints.

Pure numpy, no bpy: the validation runs and the tests build Kinect-like takes from real optical
mocap with it. The semantics follow the BVH convention Blender's own importer uses:

* a joint's local transform is ``T(translation) @ R``; ``translation`` is the joint's OFFSET, and a
  position channel *replaces* the matching OFFSET component (Bandai Namco writes the OFFSET values
  into the position channels of every joint; adding them would double every bone);
* ``R`` is the product of the joint's rotation channels in the order its CHANNELS line lists them
  (``Zrotation Xrotation Yrotation`` -> ``Rz @ Rx @ Ry``), degrees; each joint has its own order;
* an End Site is kept as an extra, channel-less joint named ``<parent>_End`` (``end_site`` marks
  them) so the head's top and the toe tips are available to the mapping.
"""
from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.joints import JOINT_COUNT, JOINTS, JOINT_INDEX
from ..core.track import JointTrack

AXES = "XYZ"
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
_CANONICAL_CHANNEL = {c.lower(): c for c in ROTATION_CHANNELS + POSITION_CHANNELS}

# Length units seen in BVH files, in metres. CMU's is its ASF unit: 1/0.45 inch.
KNOWN_UNITS: dict[str, float] = {
    "mm": 0.001, "cm": 0.01, "inch": 0.0254, "cmu": (1.0 / 0.45) * 2.54 / 100.0, "dm": 0.1, "m": 1.0,
}
# The tree's diameter (the longest path of bones, head top to toe tip or hand to hand, stretched)
# of an adult human: about 1.1 x stature. A guess picks the unit that lands closest to it.
HUMAN_DIAMETER_M = 1.9


class BvhError(ValueError):
    """A BVH file that cannot be read; the message names the file and line."""

    def __init__(self, path, line: int | None, message: str):
        where = f"{path}" if line is None else f"{path}:{line}"
        super().__init__(f"{where}: {message}")
        self.path = str(path)
        self.line = line


@dataclass
class BvhClip:
    names: list[str]                  # joints in file order (parents first), End Sites as "<parent>_End"
    parents: list[int]                # index of the parent joint, -1 for the root
    offsets: np.ndarray               # (J, 3) OFFSET of each joint, file units, in the parent's frame
    channels: list[list[str]]         # per joint, canonical channel names in file order ([] for End Sites)
    motion: np.ndarray                # (F, C) every data row, degrees / file units
    frame_time: float                 # seconds per frame
    end_site: list[bool] = field(default_factory=list)
    source: str = ""
    header_frames: int | None = None  # what the "Frames:" line said (the rows are trusted)
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.end_site:
            self.end_site = [False] * len(self.names)
        starts, col = [], 0
        for ch in self.channels:
            starts.append(col)
            col += len(ch)
        self._channel_start = starts
        if self.motion.ndim != 2 or self.motion.shape[1] != col:
            raise ValueError(f"BvhClip: motion has shape {self.motion.shape}, channels need {col} columns")

    @property
    def frame_count(self) -> int:
        return int(self.motion.shape[0])

    @property
    def frame_rate(self) -> float:
        return 1.0 / self.frame_time if self.frame_time > 0 else 0.0

    def index(self, name: str) -> int:
        return self.names.index(name)

    def children(self, j: int) -> list[int]:
        return [i for i, p in enumerate(self.parents) if p == j]

    # -- forward kinematics -------------------------------------------------------------------
    def local_rotations(self, frames=slice(None)) -> np.ndarray:
        """(F, J, 3, 3) each joint's rotation relative to its parent."""
        m = self.motion[frames]
        f = m.shape[0]
        out = np.broadcast_to(np.eye(3), (f, len(self.names), 3, 3)).copy()
        for j, chans in enumerate(self.channels):
            r = None
            for k, ch in enumerate(chans):
                if not ch.endswith("rotation"):
                    continue
                a = _axis_rotation(ch[0], np.radians(m[:, self._channel_start[j] + k]))
                r = a if r is None else r @ a
            if r is not None:
                out[:, j] = r
        return out

    def local_translations(self, frames=slice(None)) -> np.ndarray:
        """(F, J, 3) each joint's translation from its parent: OFFSET, position channels replacing it."""
        m = self.motion[frames]
        out = np.broadcast_to(self.offsets, (m.shape[0],) + self.offsets.shape).copy()
        for j, chans in enumerate(self.channels):
            for k, ch in enumerate(chans):
                if ch.endswith("position"):
                    out[:, j, AXES.index(ch[0])] = m[:, self._channel_start[j] + k]
        return out

    def global_transforms(self, frames=slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (F, J, 3, 3) and positions (F, J, 3), file units and axes."""
        rot_local = self.local_rotations(frames)
        trans_local = self.local_translations(frames)
        rot = np.empty_like(rot_local)
        pos = np.empty_like(trans_local)
        for j, p in enumerate(self.parents):  # file order puts every parent before its children
            if p < 0:
                rot[:, j] = rot_local[:, j]
                pos[:, j] = trans_local[:, j]
            else:
                rot[:, j] = rot[:, p] @ rot_local[:, j]
                pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", rot[:, p], trans_local[:, j])
        return rot, pos

    def global_positions(self, frames=slice(None)) -> np.ndarray:
        """(F, J, 3) every joint's (and End Site's) world position in file units and axes."""
        return self.global_transforms(frames)[1]

    # -- units ----------------------------------------------------------------------------------
    def skeleton_diameter(self) -> float:
        """Longest bone path between two joints of the tree (file units), pose independent."""
        # OFFSETs, not position channels: Bandai Namco's Hips channels carry the root's travel.
        lengths = np.linalg.norm(self.offsets, axis=1)
        n = len(self.names)
        adj: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        for j, p in enumerate(self.parents):
            if p >= 0:
                adj[j].append((p, lengths[j]))
                adj[p].append((j, lengths[j]))

        def farthest(start: int) -> tuple[int, float]:
            dist = {start: 0.0}
            stack = [start]
            while stack:
                a = stack.pop()
                for b, w in adj[a]:
                    if b not in dist:
                        dist[b] = dist[a] + w
                        stack.append(b)
            far = max(dist, key=dist.get)
            return far, dist[far]

        a, _ = farthest(0)
        return farthest(a)[1]

    def rest_translations(self) -> np.ndarray:
        """(J, 3) bone vectors of the first frame's translations (offsets unless position channels)."""
        if self.frame_count == 0:
            return self.offsets
        return self.local_translations(slice(0, 1))[0]

    @property
    def unit_to_metres(self) -> float:
        """Guess of the file's length unit in metres, from the skeleton's size (a human is 1.5-2 m)."""
        return guess_unit(self.skeleton_diameter())[1]

    @property
    def unit_name(self) -> str:
        return guess_unit(self.skeleton_diameter())[0]


def guess_unit(diameter: float) -> tuple[str, float]:
    """The known unit whose metres put a skeleton of this diameter closest to a human's."""
    if not diameter > 0:
        raise ValueError("skeleton has no extent: cannot guess its unit")
    return min(KNOWN_UNITS.items(), key=lambda kv: abs(math.log(diameter * kv[1] / HUMAN_DIAMETER_M)))


def _axis_rotation(axis: str, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    if axis == "X":
        rows = ((o, z, z), (z, c, -s), (z, s, c))
    elif axis == "Y":
        rows = ((c, z, s), (z, o, z), (-s, z, c))
    else:
        rows = ((c, -s, z), (s, c, z), (z, z, o))
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


# -- parsing -------------------------------------------------------------------------------------

_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def load_bvh(path) -> BvhClip:
    """Parse a BVH file. Raises :class:`BvhError` naming the file and line on malformed input.

    Tabs, CRLF / mixed line endings, per-joint channel orders, position channels on any joint and
    End Sites are handled. When the ``Frames:`` line disagrees with the data rows, the rows are
    trusted and the disagreement is recorded in ``clip.notes`` (and warned).
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise BvhError(path, None, f"cannot read: {exc.strerror or exc}") from exc
    text = raw.decode("utf-8", errors="replace")
    return parse_bvh(text, source=str(path))


def parse_bvh(text: str, source: str = "<string>") -> BvhClip:
    lines = text.splitlines()
    tokens = _Tokens(lines, source)
    names: list[str] = []
    parents: list[int] = []
    offsets: list[tuple[float, float, float]] = []
    channels: list[list[str]] = []
    end_site: list[bool] = []

    tokens.expect("HIERARCHY")
    kind = tokens.next_word("ROOT")
    if kind.upper() != "ROOT":
        tokens.fail(f"expected ROOT, got {kind!r}")
    stack: list[int] = []  # open joints
    pending_parent = -1
    is_end = False
    while True:
        # at the start of a joint's body: name (or "Site"), {, OFFSET, CHANNELS
        if is_end:
            word = tokens.next_word("Site")
            if word.lower() != "site":
                tokens.fail(f"expected 'Site' after 'End', got {word!r}")
            name = f"{names[pending_parent]}_End"
        else:
            name = tokens.rest_of_line("a joint name")
        tokens.expect("{")
        tokens.expect("OFFSET")
        off = tuple(tokens.number("an OFFSET value") for _ in range(3))
        chans: list[str] = []
        if not is_end:
            word = tokens.peek()
            if word is not None and word.upper() == "CHANNELS":
                tokens.next_word("CHANNELS")
                n = tokens.integer("the channel count")
                for _ in range(n):
                    w = tokens.next_word("a channel name")
                    canon = _CANONICAL_CHANNEL.get(w.lower())
                    if canon is None:
                        tokens.fail(f"unknown channel {w!r} (expected one of "
                                    f"{', '.join(POSITION_CHANNELS + ROTATION_CHANNELS)})")
                    if canon in chans:
                        tokens.fail(f"channel {canon} listed twice for joint {name!r}")
                    chans.append(canon)
        names.append(name)
        parents.append(pending_parent)
        offsets.append(off)
        channels.append(chans)
        end_site.append(is_end)
        stack.append(len(names) - 1)
        # children or closing braces
        while True:
            word = tokens.next_word("JOINT, End Site or }")
            up = word.upper()
            if up == "JOINT":
                if end_site[stack[-1]]:
                    tokens.fail("an End Site cannot have children")
                pending_parent, is_end = stack[-1], False
                break
            if up == "END":
                pending_parent, is_end = stack[-1], True
                break
            if word == "}":
                stack.pop()
                if not stack:
                    break
                continue
            tokens.fail(f"expected JOINT, End Site or '}}', got {word!r}")
        if not stack:
            break
    if not any(not e for e in end_site):
        tokens.fail("hierarchy has no joints")

    tokens.expect("MOTION")
    tokens.expect("Frames:", allow_glued=True)
    header_frames = tokens.integer("the frame count")
    frame_line = tokens.line_no
    tokens.expect("Frame")
    tokens.expect("Time:", allow_glued=True)
    frame_time = tokens.number("the frame time")
    if not frame_time > 0:
        tokens.fail(f"frame time must be positive, got {frame_time}")

    ncols = sum(len(c) for c in channels)
    first_data = tokens.line_index_after_current()
    motion = _parse_motion(lines, first_data, ncols, source)
    notes: list[str] = []
    if motion.shape[0] != header_frames:
        note = (f"{source}:{frame_line}: header says Frames: {header_frames} but there are "
                f"{motion.shape[0]} data rows; using the {motion.shape[0]} rows")
        notes.append(note)
        warnings.warn(note, stacklevel=2)
    if motion.shape[0] == 0:
        raise BvhError(source, len(lines), "no motion data rows")
    return BvhClip(names=names, parents=parents, offsets=np.asarray(offsets, float), channels=channels,
                   motion=motion, frame_time=float(frame_time), end_site=end_site, source=source,
                   header_frames=header_frames, notes=notes)


def _parse_motion(lines: list[str], start: int, ncols: int, source: str) -> np.ndarray:
    rows = []
    line_numbers = []
    for i in range(start, len(lines)):
        s = lines[i].strip()
        if s:
            rows.append(s)
            line_numbers.append(i + 1)
    counts = [len(r.split()) for r in rows]
    for n, c in zip(line_numbers, counts):
        if c != ncols:
            raise BvhError(source, n, f"motion row has {c} values, the hierarchy's channels need {ncols}")
    if not rows:
        return np.zeros((0, ncols))
    try:
        return np.array(" ".join(rows).split(), dtype=np.float64).reshape(len(rows), ncols)
    except ValueError:
        for n, r in zip(line_numbers, rows):
            for tok in r.split():
                try:
                    float(tok)
                except ValueError:
                    raise BvhError(source, n, f"motion value {tok!r} is not a number") from None
        raise


class _Tokens:
    """Whitespace tokens of the hierarchy with their line numbers, for errors that point at a line."""

    def __init__(self, lines: list[str], source: str):
        self.lines = lines
        self.source = source
        self.li = 0          # current line index
        self.words: list[str] = []
        self.wi = 0
        self.line_no = 0
        self._load()

    def _load(self) -> None:
        while self.wi >= len(self.words):
            if self.li >= len(self.lines):
                self.words, self.wi = [], 0
                self.line_no = len(self.lines)
                return
            self.words = self.lines[self.li].split()
            self.wi = 0
            self.li += 1
            self.line_no = self.li

    def fail(self, message: str):
        raise BvhError(self.source, self.line_no, message)

    def peek(self) -> str | None:
        self._load()
        return self.words[self.wi] if self.wi < len(self.words) else None

    def next_word(self, what: str) -> str:
        w = self.peek()
        if w is None:
            self.fail(f"unexpected end of file, expected {what}")
        self.wi += 1
        return w

    def rest_of_line(self, what: str) -> str:
        """Joint names may contain spaces: the rest of the line is the name."""
        self._load()
        if self.wi >= len(self.words):
            self.fail(f"unexpected end of file, expected {what}")
        rest = self.words[self.wi:]
        if len(rest) > 1 and rest[-1] == "{":   # "JOINT Name {" on one line: leave the brace
            rest = rest[:-1]
        name = " ".join(rest)
        self.wi += len(rest)
        if name == "{":
            self.fail(f"expected {what} before '{{'")
        return name

    def expect(self, word: str, allow_glued: bool = False) -> None:
        got = self.next_word(repr(word))
        if got.lower() == word.lower():
            return
        if allow_glued and got.lower().startswith(word.lower()):
            # "Frames:195" - put the glued value back
            self.wi -= 1
            self.words[self.wi] = got[len(word):]
            return
        if word.endswith(":") and got.lower() == word[:-1].lower() and self.peek() == ":":
            self.wi += 1
            return
        self.fail(f"expected {word!r}, got {got!r}")

    def number(self, what: str) -> float:
        w = self.next_word(what)
        if not _NUMBER.match(w):
            try:
                return float(w)  # nan/inf spelled out: let float decide, then reject below
            except ValueError:
                self.fail(f"expected {what} (a number), got {w!r}")
        v = float(w)
        if not math.isfinite(v):
            self.fail(f"expected {what} (a finite number), got {w!r}")
        return v

    def integer(self, what: str) -> int:
        w = self.next_word(what)
        try:
            v = int(w)
        except ValueError:
            self.fail(f"expected {what} (an integer), got {w!r}")
        if v < 0:
            self.fail(f"expected {what} (a non-negative integer), got {v}")
        return v

    def line_index_after_current(self) -> int:
        """Index of the first line after the one holding the last token read."""
        return self.li


# -- naming conventions -> NiTE 15 -----------------------------------------------------------------

# Each NiTE joint is the mean of the listed joints (one name = that joint). HEAD is the centre of
# the head (between the skull base joint and its End Site, where NiTE's head joint sits); NECK the
# neck joint at shoulder height; shoulders the upper-arm joints; hands the wrists; TORSO mid-spine;
# hips the thigh joints; feet the ankles.
def _lr(template: dict[str, tuple[str, ...]]) -> dict[str, tuple[str, ...]]:
    out = {}
    for joint, names in template.items():
        if "{S}" in joint:
            for side, short, long, low in (("LEFT", "L", "Left", "l"), ("RIGHT", "R", "Right", "r")):
                out[joint.replace("{S}", side)] = tuple(
                    n.replace("{s}", short).replace("{Side}", long).replace("{side}", low) for n in names)
        else:
            out[joint] = names
    return out


CONVENTIONS: dict[str, dict[str, tuple[str, ...]]] = {
    # Bandai Namco Research Motiondataset (22 joints, 6 channels each)
    "bandai_namco": _lr({
        "HEAD": ("Head", "Head_End"), "NECK": ("Neck",),
        "{S}_SHOULDER": ("UpperArm_{s}",), "{S}_ELBOW": ("LowerArm_{s}",), "{S}_HAND": ("Hand_{s}",),
        "TORSO": ("Spine", "Chest"),
        "{S}_HIP": ("UpperLeg_{s}",), "{S}_KNEE": ("LowerLeg_{s}",), "{S}_FOOT": ("Foot_{s}",),
    }),
    # CMU, B. Hahne's MotionBuilder-friendly conversion (assimp 01_01, 01_03)
    "cmu_motionbuilder": _lr({
        "HEAD": ("Head", "Head_End"), "NECK": ("Neck1",),
        "{S}_SHOULDER": ("{Side}Arm",), "{S}_ELBOW": ("{Side}ForeArm",), "{S}_HAND": ("{Side}Hand",),
        "TORSO": ("Spine",),
        "{S}_HIP": ("{Side}UpLeg",), "{S}_KNEE": ("{Side}Leg",), "{S}_FOOT": ("{Side}Foot",),
    }),
    # CMU, 3ds-Max-friendly conversion (bvh11's subject 131)
    "cmu_3dsmax": _lr({
        "HEAD": ("Head", "Head_End"), "NECK": ("Neck",),
        "{S}_SHOULDER": ("{Side}Shoulder",), "{S}_ELBOW": ("{Side}Elbow",), "{S}_HAND": ("{Side}Wrist",),
        "TORSO": ("Chest",),
        "{S}_HIP": ("{Side}Hip",), "{S}_KNEE": ("{Side}Knee",), "{S}_FOOT": ("{Side}Ankle",),
    }),
    # assimp's Boxing_Toes (BioVision-style: Hips, Ab, Chest, Neck, Head, LeftCollar, ...)
    "assimp_boxing": _lr({
        "HEAD": ("Head", "Head_End"), "NECK": ("Neck",),
        "{S}_SHOULDER": ("{Side}Shoulder",), "{S}_ELBOW": ("{Side}Elbow",), "{S}_HAND": ("{Side}Wrist",),
        "TORSO": ("Ab", "Chest"),
        "{S}_HIP": ("{Side}Hip",), "{S}_KNEE": ("{Side}Knee",), "{S}_FOOT": ("{Side}Ankle",),
    }),
    # Mixamo / Unreal-style names (after the "mixamorig:" prefix is stripped)
    "mixamo": _lr({
        "HEAD": ("Head", "Head_End"), "NECK": ("Neck",),
        "{S}_SHOULDER": ("{Side}Arm",), "{S}_ELBOW": ("{Side}ForeArm",), "{S}_HAND": ("{Side}Hand",),
        "TORSO": ("Spine1",),
        "{S}_HIP": ("{Side}UpLeg",), "{S}_KNEE": ("{Side}Leg",), "{S}_FOOT": ("{Side}Foot",),
    }),
    # The add-on's own exports: joints named after the 15 NiTE joints
    "nite": {name: (name,) for name in JOINTS},
}
# Joints whose presence tells conventions with shared names apart.
_SIGNATURE: dict[str, tuple[str, ...]] = {
    "bandai_namco": ("joint_Root", "UpperArm_L"),
    "cmu_motionbuilder": ("LeftUpLeg", "Neck1", "LHipJoint"),
    "cmu_3dsmax": ("LeftAnkle", "lowerneck", "Chest2"),
    "assimp_boxing": ("Ab", "LeftAnkle"),
    "mixamo": ("LeftUpLeg", "Spine2"),
    "nite": ("LEFT_SHOULDER", "TORSO"),
}


def _normalise(name: str) -> str:
    return name.split(":")[-1].strip()


def detect_convention(names) -> str:
    """The naming convention whose 15-joint mapping the skeleton satisfies (signature joints break ties)."""
    present = {_normalise(n) for n in names}
    fits = [c for c, table in CONVENTIONS.items()
            if all(n in present for group in table.values() for n in group)]
    if not fits:
        best = max(CONVENTIONS, key=lambda c: sum(n in present for g in CONVENTIONS[c].values() for n in g))
        missing = sorted({n for g in CONVENTIONS[best].values() for n in g} - present)
        raise ValueError(f"skeleton matches no known naming convention (closest {best!r}, missing "
                         f"{', '.join(missing)}); joints: {', '.join(sorted(present))}")
    fits.sort(key=lambda c: -sum(n in present for n in _SIGNATURE[c]))
    return fits[0]


def nite15_indices(clip: BvhClip, convention: str | None = None) -> list[tuple[int, ...]]:
    """For each of the 15 NiTE joints, the clip joint indices whose mean is that joint."""
    convention = convention or detect_convention(clip.names)
    table = CONVENTIONS[convention]
    lookup = {_normalise(n): i for i, n in enumerate(clip.names)}
    return [tuple(lookup[n] for n in table[joint]) for joint in JOINTS]


def map_to_nite15(clip: BvhClip, convention: str | None = None, frames=slice(None),
                  unit_to_metres: float | None = None) -> np.ndarray:
    """(F, 15, 3) the 15 NiTE joints in metres, in the BVH file's own axes."""
    pos = clip.global_positions(frames) * (unit_to_metres or clip.unit_to_metres)
    groups = nite15_indices(clip, convention)
    return np.stack([pos[:, list(g)].mean(axis=1) for g in groups], axis=1)


# -- truth in NiTE sensor space -------------------------------------------------------------------

def is_reference_frame(clip: BvhClip) -> bool:
    """Frame 1 is a converter's T-pose reference (CMU MotionBuilder files): its rotations are almost
    all exactly zero while the next frame's are not."""
    if clip.frame_count < 2:
        return False
    rot_cols = np.array([ch.endswith("rotation") for chans in clip.channels for ch in chans])
    if not rot_cols.any():
        return False
    zero0 = np.mean(clip.motion[0, rot_cols] == 0.0)
    zero1 = np.mean(clip.motion[1, rot_cols] == 0.0)
    return bool(zero0 >= 0.8 and zero1 < 0.6)


def detect_up_axis(nite_m: np.ndarray) -> int:
    """The file axis the spine points along (0, 1, 2), from hip centre to neck over the take."""
    hips = 0.5 * (nite_m[:, JOINT_INDEX["LEFT_HIP"]] + nite_m[:, JOINT_INDEX["RIGHT_HIP"]])
    spine = np.nanmean(nite_m[:, JOINT_INDEX["NECK"]] - hips, axis=0)
    axis = int(np.argmax(np.abs(spine)))
    if spine[axis] < 0:
        raise ValueError("the skeleton's spine points down the file's axes: upside-down clip?")
    return axis


def _foot_points(clip: BvhClip, convention: str) -> list[int]:
    """Joints at and below the ankles (ankles, toes, toe tips): the lowest of them stand on the floor."""
    table = CONVENTIONS[convention]
    lookup = {_normalise(n): i for i, n in enumerate(clip.names)}
    out = []
    for side in ("LEFT_FOOT", "RIGHT_FOOT"):
        todo = [lookup[table[side][0]]]
        while todo:
            j = todo.pop()
            out.append(j)
            todo.extend(clip.children(j))
    return out


def mocap_to_nite_track(path, distance_mm: float = 2500.0, camera_height_mm: float = 800.0,
                        facing="camera", skip_reference_frame="auto", camera_tilt_deg: float = 0.0,
                        convention: str | None = None, clip: BvhClip | None = None,
                        unit_to_metres: float | None = None, frame_rate: float | None = None,
                        anchor: str = "start") -> JointTrack:
    """Ground truth as a Kinect would see it: a JointTrack in NiTE sensor space (mm).

    The performer stands ``distance_mm`` in front of the camera (their hip centre on the optical
    axis at the first frame), facing it (``facing='camera'``; ``'away'``, or a yaw in degrees
    turning them to their left from facing the camera), so their left shoulder is at larger X. The
    camera is ``camera_height_mm`` above the BVH's ground and pitched down by ``camera_tilt_deg``.
    The floor plane is filled in on every frame. A converter's T-pose reference frame is dropped
    when ``skip_reference_frame`` is True or 'auto' and it is detected. ``unit_to_metres`` overrides
    the unit guess; ``frame_rate`` resamples the truth (linear interpolation) to a sensor's rate,
    e.g. 30 Hz for a Kinect; ``anchor='centre'`` puts the middle of the hip centre's travel, not
    its start, at ``distance_mm`` (long walks then stay nearer the working range).
    """
    clip = clip or load_bvh(path)
    convention = convention or detect_convention(clip.names)
    drop = is_reference_frame(clip) if skip_reference_frame == "auto" else bool(skip_reference_frame)
    start = 1 if drop and clip.frame_count > 1 else 0
    frames = slice(start, None)
    unit = float(unit_to_metres) if unit_to_metres else clip.unit_to_metres
    nite_m = map_to_nite15(clip, convention, frames, unit)  # file axes, metres
    feet_m = clip.global_positions(frames)[:, _foot_points(clip, convention)] * unit

    up = detect_up_axis(nite_m)
    # Build a right-handed performer basis in the file: up, and the horizontal heading at frame 0.
    up_v = np.zeros(3)
    up_v[up] = 1.0
    j = JOINT_INDEX
    left0 = (nite_m[0, j["LEFT_HIP"]] - nite_m[0, j["RIGHT_HIP"]]) + \
            (nite_m[0, j["LEFT_SHOULDER"]] - nite_m[0, j["RIGHT_SHOULDER"]])
    left0 = left0 - up_v * (left0 @ up_v)
    if np.linalg.norm(left0) < 1e-6:
        raise ValueError(f"{path}: cannot tell the performer's left from right in the first frame")
    left0 /= np.linalg.norm(left0)
    forward0 = np.cross(left0, up_v)  # BVH is right-handed: forward = left x up

    if facing == "camera":
        yaw = 0.0
    elif facing == "away":
        yaw = 180.0
    else:
        yaw = float(facing)
    # Sensor axes: the performer's left -> +X, up -> +Y, forward -> -Z (toward the camera).
    a = math.radians(yaw)
    # Turning the performer to their left by `a`: forward' = cos a fwd + sin a left, in sensor axes.
    left_s = np.array([math.cos(a), 0.0, math.sin(a)])
    fwd_s = np.array([math.sin(a), 0.0, -math.cos(a)])
    basis_file = np.stack([left0, up_v, forward0])      # rows: performer axes in file coordinates
    basis_sensor = np.stack([left_s, [0.0, 1.0, 0.0], fwd_s])
    m = basis_sensor.T @ basis_file                     # file metres -> sensor metres (no offset)

    # The file's own ground is its zero plane when the feet stand just above it (ankles and toe
    # joints sit a few cm over the floor); otherwise the floor the feet touch, estimated.
    lowest = float(np.percentile(feet_m[..., up].min(axis=1), 2.0))
    ground = 0.0 if 0.0 <= lowest <= 0.10 else lowest
    hips = 0.5 * (nite_m[:, j["LEFT_HIP"]] + nite_m[:, j["RIGHT_HIP"]])
    if anchor == "start":
        hip0 = hips[0]
    elif anchor == "centre":
        hip0 = 0.5 * (hips.min(axis=0) + hips.max(axis=0))
    else:
        raise ValueError(f"anchor must be 'start' or 'centre', got {anchor!r}")
    origin = hip0 - up_v * ((hip0 @ up_v) - ground)     # the floor point under the first hip centre
    pts = (nite_m - origin) @ m.T * 1000.0               # sensor-axes mm, origin on the floor
    pts += np.array([0.0, -camera_height_mm, distance_mm])

    tilt = math.radians(camera_tilt_deg)
    c, s = math.cos(tilt), math.sin(tilt)
    cam = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])  # world -> a camera pitched down
    pts = pts @ cam.T
    floor_point = cam @ np.array([0.0, -camera_height_mm, distance_mm])
    floor_normal = cam @ np.array([0.0, 1.0, 0.0])

    rows = np.arange(start, clip.frame_count, dtype=np.int64)
    time_s = np.arange(pts.shape[0], dtype=np.float64) * clip.frame_time
    if frame_rate:
        pts, rows, time_s = _resample(pts, rows, time_s, float(frame_rate))
    f = pts.shape[0]
    meta = {
        "bvh": str(path), "convention": convention, "unit": clip.unit_name, "unit_to_metres": unit,
        "reference_frame_dropped": bool(start), "header_frames": clip.header_frames,
        "data_rows": clip.frame_count, "notes": list(clip.notes), "up_axis": AXES[up],
        "distance_mm": distance_mm, "camera_height_mm": camera_height_mm, "camera_tilt_deg": camera_tilt_deg,
        "facing": facing, "ground_file_units": ground / unit, "frame_rate": 1.0 / clip.frame_time if not frame_rate else frame_rate, "lowest_foot_point_m": lowest, "frame_time": clip.frame_time,
    }
    return JointTrack(
        time_s=time_s,
        frame_index=rows,
        positions_mm=pts,
        confidence=np.ones((f, JOINT_COUNT)),
        floor_point_mm=np.tile(floor_point, (f, 1)),
        floor_normal=np.tile(floor_normal, (f, 1)),
        source=str(path),
        meta=meta,
    )


def _resample(points: np.ndarray, rows: np.ndarray, time_s: np.ndarray, rate: float):
    """Linear interpolation of (F, 15, 3) onto a regular grid at ``rate`` Hz; frame_index becomes
    the nearest source row."""
    new_t = np.arange(0.0, time_s[-1] + 1e-9, 1.0 / rate)
    flat = points.reshape(len(time_s), -1)
    out = np.empty((len(new_t), flat.shape[1]))
    for c in range(flat.shape[1]):
        out[:, c] = np.interp(new_t, time_s, flat[:, c])
    nearest = np.clip(np.searchsorted(time_s, new_t - 0.5 * (time_s[1] - time_s[0]) if len(time_s) > 1 else new_t), 0,
                      len(rows) - 1)
    return out.reshape((len(new_t),) + points.shape[1:]), rows[nearest], new_t
