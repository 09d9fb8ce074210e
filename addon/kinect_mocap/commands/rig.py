"""`kinect-mocap rig`: a character (OBJ, glTF/GLB, FBX or .blend) -> rigged .blend.

Without ``--keep-armature`` the 15-joint capture skeleton is embedded in the largest mesh
(Pinocchio) and every mesh is skinned to it; with it, the file's own armature (bones, names, rest
pose) is kept and only the weights are replaced. ``--compare`` also runs Blender's Automatic Weights
on a copy and records the difference; ``--report`` writes every figure as JSON. The .blend is
written to a temporary file beside OUT and renamed, so OUT is either the old file or the whole new
one.

The job runs in a worker process (this command again, with ``KINECT_MOCAP_RIG_WORKER=1``): Blender's
importers can crash in-process on a damaged file that the capped preflight reader
(``blender/mesh_import.py``) read cleanly, and a crash must still end in one line and exit status 2,
not a silently dead command. The worker's progress and messages pass through; Ctrl-C reaches both
(the worker decides the outcome), SIGTERM is forwarded.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..cli import UserError
from ..core.atomic import OutputError, atomic_path, check_writable, remove_stale_temporaries

WORKER_ENV = "KINECT_MOCAP_RIG_WORKER"
_OWN_LINE = "kinect-mocap"

HELP = "auto-rig a character (OBJ, glTF/GLB, FBX, .blend) and save it as a .blend"

IMPORTERS = {".obj": "obj", ".gltf": "gltf", ".glb": "gltf", ".fbx": "fbx", ".blend": "blend"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", metavar="INPUT", help="character file: .obj, .gltf, .glb, .fbx or .blend")
    parser.add_argument("--out", metavar="OUT.blend", required=True, help=".blend file to write")
    parser.add_argument("--keep-armature", action="store_true",
                        help="keep the armature the file has (bones, names, rest pose); replace only the weights")
    parser.add_argument("--compare", action="store_true",
                        help="also compute Blender's Automatic Weights on a copy and record the difference")
    parser.add_argument("--report", metavar="REPORT.json", help="write the figures (times, counts, comparison) as JSON")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress lines")


class Progress:
    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.last = (None, -10)
        self.started = time.perf_counter()

    def __call__(self, fraction: float, message: str) -> None:
        if self.quiet:
            return
        percent = int(round(100 * max(0.0, min(1.0, fraction))))
        stage = message.split(":")[0]
        if stage == self.last[0] and percent < self.last[1] + 10 and percent < 100:
            return
        self.last = (stage, percent)
        print(f"kinect-mocap rig: {percent:3d}% {message}", file=sys.stderr, flush=True)


def _check_paths(args) -> tuple[Path, Path, Path | None]:
    src = Path(args.input).expanduser()
    if not src.is_file():
        raise UserError(f"{src}: no such file")
    kind = IMPORTERS.get(src.suffix.lower())
    if kind is None:
        raise UserError(f"{src}: unsupported file type {src.suffix!r}; expected one of "
                        f"{', '.join(sorted(IMPORTERS))}")
    out = Path(args.out).expanduser().resolve()
    if out.suffix.lower() != ".blend":
        raise UserError(f"--out {args.out}: expected a file name ending in .blend")
    if not out.parent.is_dir():
        raise UserError(f"--out {args.out}: folder {out.parent} does not exist")
    if out == src.resolve():
        raise UserError(f"--out {args.out}: would overwrite the input")
    report = None
    if args.report:
        report = Path(args.report).expanduser().resolve()
        if not report.parent.is_dir():
            raise UserError(f"--report {args.report}: folder {report.parent} does not exist")
        if report == out:
            raise UserError(f"--report {args.report}: is the --out file")
    # Every output checked writable before any work, so nothing is written partially.
    for flag, path in (("--out", out), ("--report", report)):
        if path is not None:
            try:
                check_writable(path)
            except OutputError as exc:
                raise UserError(f"{flag} {exc}") from None
    return src, out, report


def _import(bpy, src: Path) -> None:
    from ..blender.mesh_import import MeshImportError, import_file
    try:
        import_file(bpy, src)     # read first in a capped worker process: a crash there is one line here
    except MeshImportError as exc:
        raise UserError(str(exc)) from None


def _character_meshes(bpy) -> list:
    """The meshes that make up the character: visible, with vertices, and not a helper such as
    the bone display shapes glTF's importer adds."""
    shapes = {pb.custom_shape for o in bpy.context.scene.objects if o.type == 'ARMATURE'
              for pb in o.pose.bones if pb.custom_shape is not None}
    return [o for o in bpy.context.view_layer.objects
            if o.type == 'MESH' and len(o.data.vertices) and o not in shapes
            and not o.hide_get() and not o.hide_viewport]


def _save_outputs(out: Path, report_path: Path | None, figures: dict) -> None:
    """The .blend and the report as one step: both written to temporaries, renamed together."""
    from ..blender import export
    try:
        with contextlib.ExitStack() as stack:
            tmp = stack.enter_context(export.atomic_target(out))
            export._write_blend(tmp, out)
            if report_path is not None:
                figures["total_seconds"] = time.perf_counter() - figures.pop("_t0")
                report_tmp = stack.enter_context(atomic_path(report_path))
                report_tmp.write_text(json.dumps(figures, indent=1, default=float))
    except export.ExportError as exc:
        raise UserError(str(exc)) from None
    except OutputError as exc:
        raise UserError(f"--report {exc}") from None


def _worker_command(args, src: Path, out: Path, report: Path | None) -> list[str]:
    # not ``-m kinect_mocap.cli``: as __main__ it would be a second module beside kinect_mocap.cli,
    # and the UserError the commands raise would not be the one main() catches
    cmd = [sys.executable, "-c", "import sys; from kinect_mocap.cli import main; sys.exit(main(sys.argv[1:]))",
           "rig", str(src), "--out", str(out)]
    if args.keep_armature:
        cmd.append("--keep-armature")
    if args.compare:
        cmd.append("--compare")
    if report is not None:
        cmd += ["--report", str(report)]
    if args.quiet:
        cmd.append("-q")
    return cmd


def _die_with_parent():
    """Linux: the worker gets SIGTERM if this process dies (a kill -9 leaves no orphan rigging on)."""
    with contextlib.suppress(Exception):
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)     # PR_SET_PDEATHSIG


def _stat(path: Path | None):
    with contextlib.suppress(OSError):
        st = path.stat()
        return st.st_size, st.st_mtime_ns
    return None


def run_in_worker(args, src: Path, out: Path, report: Path | None) -> int:
    """The whole job in a worker process; its exit status, or one line for a worker that died."""
    env = dict(os.environ)
    env[WORKER_ENV] = "1"
    env.pop("PYTHONFAULTHANDLER", None)        # a crash is reported here, in one line
    package_root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH")) if p)
    before = {p: _stat(p) for p in (out, report) if p is not None}
    proc = subprocess.Popen(_worker_command(args, src, out, report), env=env, stderr=subprocess.PIPE,
                            text=True, errors="replace", bufsize=1, preexec_fn=_die_with_parent)
    # from here the worker decides the outcome: Ctrl-C reaches it (same process group) and is ignored
    # here, SIGTERM is passed on to it
    previous = {signal.SIGINT: signal.signal(signal.SIGINT, signal.SIG_IGN),
                signal.SIGTERM: signal.signal(signal.SIGTERM, lambda signum, frame: proc.send_signal(signum))}
    held = []                  # other output (Blender's own): shown after a normal end, dropped after a crash
    try:
        for line in proc.stderr:
            if line.startswith(_OWN_LINE):
                sys.stderr.write(line)
                sys.stderr.flush()
            else:
                held.append(line)
        code = proc.wait()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        proc.stderr.close()
    if code >= 0:
        sys.stderr.writelines(held)
        return code
    for path in before:
        remove_stale_temporaries(path)
    if -code in (signal.SIGINT, signal.SIGTERM):
        print("kinect-mocap rig: interrupted", file=sys.stderr)
        return 130
    try:
        name = signal.Signals(-code).name
    except ValueError:
        name = "unknown signal"
    kept = all(_stat(p) == st for p, st in before.items())
    raise UserError(f"{src}: Blender crashed while rigging it (signal {-code}, {name}); the file is "
                    f"probably damaged in a way its reader does not check"
                    + ("; nothing was written" if kept else ""))


def run(args) -> int:
    src, out, report_path = _check_paths(args)
    if os.environ.get(WORKER_ENV) != "1":
        return run_in_worker(args, src, out, report_path)
    progress = Progress(args.quiet)
    import bpy
    from ..blender import ops_rig

    t0 = time.perf_counter()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    progress(0.0, f"import: {src.name}")
    _import(bpy, src)
    t_import = time.perf_counter() - t0
    meshes = _character_meshes(bpy)
    if not meshes:
        raise UserError(f"{src}: contains no mesh with vertices")
    if bpy.context.object is not None and bpy.context.object.mode != 'OBJECT':
        bpy.ops.object.mode_set(mode='OBJECT')
    figures: dict = {"input": str(src), "output": str(out), "import_seconds": t_import, "meshes": {}}

    try:
        if args.keep_armature:
            arms = [o for o in bpy.context.scene.objects if o.type == 'ARMATURE']
            bound = {ops_rig.target_armature(m) for m in meshes} - {None}
            arm = next(iter(bound)) if len(bound) == 1 else (arms[0] if len(arms) == 1 else None)
            if arm is None:
                raise UserError(f"{src}: --keep-armature needs exactly one armature in the file "
                                f"(found {len(arms)})")
            targets = [m for m in meshes if ops_rig.target_armature(m) in (arm, None)]
            result = ops_rig.replace_weights(targets, arm, progress=progress)
            figures["armature"] = arm.name
        else:
            arm, result = ops_rig.auto_rig(bpy.context, meshes, progress=progress)
            targets = meshes
            figures["armature"] = arm.name
            figures["joints"] = result.joints.tolist()
            figures["embedding"] = {k[len("assessment_"):]: v for k, v in result.embedding_stats.items()
                                    if k.startswith("assessment_")}
            figures["embedding"]["stage_seconds"] = {k[:-2]: v for k, v in result.embedding_stats.items()
                                                     if k in ("discretization_s", "embedding_s",
                                                              "refinement_s")}
            progress(0.9, "embedding: " + ops_rig.embedding_summary(result))
        figures["timings"] = result.timings
        for m in targets:
            w = result.weights[m.name]
            figures["meshes"][m.name] = {k: v for k, v in w.stats.items()
                                         if isinstance(v, (int, float, str))}
        if args.compare:
            progress(0.95, "compare: Blender's Automatic Weights")
            figures["compare"] = {}
            for m in targets:
                figures["compare"][m.name] = ops_rig.compare_with_blender(
                    bpy.context, m, arm, ours=result.weights[m.name])
    except ops_rig.RigError as exc:
        raise UserError(f"{src}: {exc}") from None

    progress(0.99, f"save: {out.name}")
    figures["_t0"] = t0
    _save_outputs(out, report_path, figures)
    figures.pop("_t0", None)
    progress(1.0, f"done in {time.perf_counter() - t0:.1f} s")
    print(f"blend: {out}")
    if report_path is not None:
        print(f"report: {report_path}")
    return 0
