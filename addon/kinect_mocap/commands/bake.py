"""`kinect-mocap bake`: a take or skeleton file -> fitted armature + baked action -> BVH/FBX/.blend."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..cli import UserError
from ..core.atomic import OutputError, check_writable

HELP = "bake a take or skeleton file onto a fitted armature and export BVH / FBX / .blend"

OUTPUT_SUFFIX = {"bvh": ".bvh", "fbx": ".fbx", "blend": ".blend"}

# Share of the whole job each stage takes, for one overall percentage (measured on the demo take).
STAGES = (("load", 0.10), ("filter", 0.10), ("floor", 0.02), ("fit", 0.05), ("solve", 0.35),
          ("armature", 0.03), ("bake", 0.05), ("export", 0.30))


class ProgressDisplay:
    """``stage  NN%`` on stderr: rewritten in place on a terminal, one line per stage otherwise."""

    def __init__(self, stream=None, quiet: bool = False):
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._offsets, total = {}, 0.0
        for name, share in STAGES:
            self._offsets[name] = (total, share)
            total += share
        self._last_stage = None
        self._last_percent = -1
        self._started = time.perf_counter()

    def __call__(self, stage: str, fraction: float) -> None:
        if self.quiet:
            return
        start, share = self._offsets.get(stage, (1.0, 0.0))
        percent = int(round(100 * min(1.0, start + share * max(0.0, min(1.0, fraction)))))
        # On a terminal every percent; in a log a line per stage and per 10 points, so it stays short.
        if percent == self._last_percent or (
                not self.tty and stage == self._last_stage and percent < self._last_percent + 10):
            return
        self._last_stage, self._last_percent = stage, percent
        line = f"kinect-mocap bake: {stage:<8s} {percent:3d}%"
        if self.tty:
            self.stream.write("\r" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """A line of its own (a count of what was skipped, say), between the percentages."""
        if not self.quiet:
            self.stream.write(("\n" if self.tty and self._last_stage else "") + f"kinect-mocap bake: {text}\n")
            self.stream.flush()

    def done(self) -> None:
        if not self.quiet:
            self("export", 1.0)
            end = "\n" if self.tty else ""
            self.stream.write(f"{end}kinect-mocap bake: done in {time.perf_counter() - self._started:.1f} s\n")
            self.stream.flush()


def _filter_help() -> tuple[list[str], str, str]:
    from ..core import pipeline
    names = list(pipeline.filter_names())
    descriptions = pipeline.filter_descriptions()
    default = pipeline.default_bake_filter()
    lines = "; ".join(f"{n}: {descriptions.get(n, n)}" for n in names)
    return names, default, lines


def add_arguments(parser: argparse.ArgumentParser) -> None:
    names, default, lines = _filter_help()
    parser.add_argument("input", metavar="INPUT", help="a take (.kmt) or any importable skeleton file: "
                        "skeleton CSV, MSRC-12 .csv, UTKinect .txt, Kinect v2 .json")
    parser.add_argument("--bvh", metavar="OUT.bvh", help="BVH file to write (required unless --onto writes "
                        "--blend or --fbx)")
    parser.add_argument("--fbx", metavar="OUT.fbx", help="also write an FBX file")
    parser.add_argument("--blend", metavar="OUT.blend", help="also save the scene as a .blend file")
    parser.add_argument("--filter", choices=names, default=default, metavar="NAME",
                        help=f"smoothing filter (default {default}). Choices: {lines}")
    parser.add_argument("--user", type=int, default=None, metavar="ID",
                        help="which tracked user to bake (default: the one seen in most frames)")
    parser.add_argument("--limits", choices=("anatomical", "thesis", "off"), default="anatomical",
                        help="joint limits: anatomical (published ranges of motion, the default), thesis "
                             "(its Table 1) or off")
    parser.add_argument("--no-limits", dest="limits", action="store_const", const="off",
                        help="the same as --limits off")
    parser.add_argument("--fps", type=float, default=None, metavar="N",
                        help="scene frame rate for the action and exports (default: the take's own rate)")
    parser.add_argument("--name", default="KinectMocap", help="armature object name (default KinectMocap)")
    parser.add_argument("--bvh-unit", choices=("cm", "m"), default="cm",
                        help="BVH length unit (default cm; the BVH is Y up, facing +Z)")
    parser.add_argument("--fbx-preset", choices=("blender", "unity", "unreal"), default="blender",
                        help="FBX axes and units: blender (-Z forward, Y up, Blender's defaults), unity "
                             "(-Z forward, Y up, scale applied, axis change baked into the data), unreal "
                             "(-Y forward, Z up, centimetres). Default blender")
    parser.add_argument("--keep-capture-space", action="store_true",
                        help="keep the performer where the camera saw them in the exports (default: on the "
                             "floor at the origin on the first frame)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    parser.add_argument("--onto", metavar="CHARACTER", help="retarget onto this character's armature: a .blend, "
                        "FBX, glTF/GLB or VRM file; the outputs keep its mesh")
    parser.add_argument("--armature", metavar="NAME", help="with --onto: the armature to drive (when the file has several)")
    parser.add_argument("--map", metavar="MAP.json", help="with --onto: a bone map {\"map\": {capture bone: target "
                        "bone}} instead of the saved map / preset / guess")


def _output_paths(args, input_path: Path) -> dict[str, Path]:
    outputs = {}
    for kind, suffix in OUTPUT_SUFFIX.items():
        value = getattr(args, kind)
        if value is None:
            continue
        path = Path(value).expanduser().resolve()
        if path.suffix.lower() != suffix:
            raise UserError(f"--{kind} {value}: expected a file name ending in {suffix}")
        if not path.parent.is_dir():
            raise UserError(f"--{kind} {value}: folder {path.parent} does not exist")
        if path.is_dir():
            raise UserError(f"--{kind} {value}: is a folder")
        if input_path.exists() and path == input_path.resolve():
            raise UserError(f"--{kind} {value}: would overwrite the input")
        try:
            check_writable(path)   # before any work: nothing is computed for an output that cannot be written
        except OutputError as exc:
            raise UserError(f"--{kind} {exc}") from None
        outputs[kind] = path
    return outputs


def _interrupt_on_sigterm() -> None:
    """SIGTERM ends the command like Ctrl-C: temporaries removed, one line, exit 130."""
    import signal

    def raise_interrupt(signum, frame):
        raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, raise_interrupt)
    except ValueError:   # not the main thread (called as a library): leave signals alone
        pass


def warn(message: str) -> None:
    """A warning is shown even with -q: the user must hear that a take is incomplete."""
    print(f"kinect-mocap bake: warning: {message}", file=sys.stderr, flush=True)


def run(args) -> int:
    from ..core import pipeline, timing
    _interrupt_on_sigterm()

    input_path = Path(args.input).expanduser()
    outputs = _output_paths(args, input_path)
    if not outputs or (args.onto is None and "bvh" not in outputs):
        raise UserError("--bvh OUT.bvh is required" if args.onto is None else
                        "--onto needs an output: --blend, --fbx or --bvh")
    if args.onto is None and (args.armature or args.map):
        raise UserError("--armature and --map go with --onto CHARACTER")
    if args.fps is not None and not (0 < args.fps <= 1000):
        raise UserError(f"--fps {args.fps}: expected a frame rate in (0, 1000]")
    progress = ProgressDisplay(quiet=args.quiet)

    progress("load", 0.0)
    try:
        track = pipeline.load_input(input_path, user_id=args.user)
    except pipeline.PipelineInputError as exc:
        raise UserError(str(exc)) from None
    progress("load", 1.0)
    missing = track.meta.get("missing")
    if missing:
        warn(f"{input_path}: {missing}")
    try:
        processed = pipeline.process_track(track, filter_name=args.filter, limits=args.limits,
                                           progress=progress)
    except pipeline.PipelineInputError as exc:
        raise UserError(f"{input_path}: {exc}" if str(input_path) not in str(exc) else str(exc)) from None

    import bpy
    from ..blender import bake, export

    rate = args.fps or processed.fps
    try:
        plan = timing.plan_frames(processed.time_s, rate)
    except timing.TimingError as exc:
        raise UserError(f"{input_path}: {exc}") from None
    extra = ()
    if args.onto is not None:
        from ..blender import retarget
        progress("armature", 0.0)
        try:
            arm_obj, extra = retarget.bake_character(args.onto, processed, input_path.stem, args.armature,
                                                     args.map, rate, progress=lambda f: progress("bake", f))
        except ValueError as exc:
            raise UserError(str(exc)) from None
    else:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        progress("armature", 0.0)
        arm_obj, _action = bake.build_and_bake(processed, name=args.name, fps=rate,
                                               progress=lambda f: progress("bake", f))
    progress("export", 0.0)
    try:
        # Blender's exporters' chatter is captured by export; stdout is kept for the list of outputs.
        written = export.export_all(arm_obj, outputs, extra_objects=extra, progress=lambda f: progress("export", f),
                                    bvh_unit=args.bvh_unit, fbx_preset=args.fbx_preset,
                                    keep_capture_space=args.keep_capture_space)
    except export.ExportError as exc:
        raise UserError(str(exc)) from None
    progress.done()
    if not args.quiet:
        print(f"kinect-mocap bake: baked {plan.describe()}", file=sys.stderr)
    for kind, path in written.items():
        print(f"{kind}: {path}")
    return 0
