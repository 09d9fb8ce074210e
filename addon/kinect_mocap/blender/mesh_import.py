"""Reading a character file (OBJ, glTF/GLB, FBX, .blend) with Blender's importers, so that any
file, however damaged, ends in a clean import or one clear line.

Blender's importers print progress, tracebacks and on garbage input bytes of the file to both
file descriptors (captured here); some of its C readers crash on damaged files (SIGSEGV) and a
damaged FBX array header makes its reader ask for gigabytes. So a file is first read in a
separate process (``preflight``) with its address space capped by what a file of its size can
need and a time limit; only a file that process read cleanly is imported in this one.

Run as ``python -m kinect_mocap.blender.mesh_import FILE...``: the preflight worker, one result
line per file on stdout (``ok`` or ``error <reason>``).
"""
from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

IMPORTERS = {".obj": "obj", ".gltf": "gltf", ".glb": "gltf", ".fbx": "fbx", ".blend": "blend"}

# What reading a character may take: enough for any real character (meshes of millions of
# vertices), bounded by the file's size, never by a count read from the file.
MEMORY_BASE = 1 << 30
MEMORY_PER_FILE_BYTE = 100
SECONDS_BASE = 60.0
SECONDS_PER_MB = 2.0

_RESULT = "kinect-mocap-preflight:"


class MeshImportError(ValueError):
    """The file cannot be imported; ``str()`` is one line naming the file and why."""


def _import_here(bpy, src: Path, kind: str) -> None:
    if kind == "blend":
        bpy.ops.wm.open_mainfile(filepath=str(src))
    elif kind == "obj":
        bpy.ops.wm.obj_import(filepath=str(src))
    elif kind == "gltf":
        import addon_utils
        addon_utils.enable("io_scene_gltf2", default_set=False)
        bpy.ops.import_scene.gltf(filepath=str(src))
    else:
        import addon_utils
        addon_utils.enable("io_scene_fbx", default_set=False)
        bpy.ops.import_scene.fbx(filepath=str(src))


def _reason(bpy, src: Path) -> str | None:
    """None when Blender imports ``src``, else the one-line cause (console captured)."""
    from .export import captured_console, one_line
    kind = IMPORTERS.get(src.suffix.lower())
    if kind is None:
        return f"unsupported file type {src.suffix!r}; expected one of {', '.join(sorted(IMPORTERS))}"
    failure = None
    with captured_console() as console:
        try:
            _import_here(bpy, src, kind)
        except KeyboardInterrupt:
            raise
        except (RuntimeError, OSError, ValueError) as exc:
            failure = str(exc)
        except MemoryError:
            failure = "it asks for more memory than a file of its size can need (damaged?)"
    if failure is None:
        return None
    if "KeyboardInterrupt" in failure:
        raise KeyboardInterrupt
    return f"Blender could not import it as {kind.upper()}: {one_line(failure + chr(10) + console())}"


def import_file(bpy, src) -> None:
    """Import ``src`` into the current Blender session, after ``preflight`` read it cleanly in a
    separate process. Raises ``MeshImportError`` (one line) otherwise."""
    src = Path(src)
    reason = preflight([src])[src]
    if reason is None:
        reason = _reason(bpy, src)
    if reason is not None:
        raise MeshImportError(f"{src}: {reason}")


def _limits(paths):
    size = max((p.stat().st_size for p in paths if p.exists()), default=0)
    memory = MEMORY_BASE + MEMORY_PER_FILE_BYTE * size

    def cap():
        import resource
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_AS, (memory + (3 << 30), resource.RLIM_INFINITY))
        with contextlib.suppress(ValueError, OSError):
            resource.setrlimit(resource.RLIMIT_CORE, (0, 0))   # a crash is expected: no core file
    return cap, SECONDS_BASE + SECONDS_PER_MB * size / 1e6


def preflight(paths) -> dict:
    """{path: None (Blender reads it) or the one-line reason} for each file, read in a worker
    process; a crash, a memory blow-up or a hang of Blender's reader on a file is that file's
    reason, and the worker is restarted for the rest."""
    paths = [Path(p) for p in paths]
    results: dict = {}
    todo = list(paths)
    while todo:
        cap, seconds = _limits(todo[:1])
        env = dict(os.environ, PYTHONFAULTHANDLER="")
        env.pop("PYTHONFAULTHANDLER")
        try:
            run = subprocess.run([sys.executable, "-m", "kinect_mocap.blender.mesh_import", *map(str, todo)],
                                 capture_output=True, text=True, errors="replace", preexec_fn=cap,
                                 timeout=seconds * len(todo), env=env)
            out, code = run.stdout, run.returncode
        except subprocess.TimeoutExpired as exc:
            out = exc.stdout.decode("utf-8", "replace") if isinstance(exc.stdout, bytes) else (exc.stdout or "")
            code = "timeout"
        done = 0
        for line in out.splitlines():
            if not line.startswith(_RESULT):
                continue
            status = line[len(_RESULT):].strip()
            results[todo[done]] = None if status == "ok" else status.removeprefix("error ").strip()
            done += 1
        if done < len(todo):
            bad = todo[done]
            if code == "timeout":
                why = f"Blender's importer did not finish within {seconds:.0f} s"
            elif isinstance(code, int) and code < 0:
                why = f"Blender's importer crashed reading it (signal {-code}): the file is damaged"
            else:
                why = f"Blender's importer stopped reading it (exit status {code}): the file is damaged or too big"
            results[bad] = why
            done += 1
        todo = todo[done:]
    return results


def _worker(argv) -> int:
    import bpy
    for name in argv:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        reason = _reason(bpy, Path(name))
        print(f"{_RESULT} {'ok' if reason is None else 'error ' + reason}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_worker(sys.argv[1:]))
