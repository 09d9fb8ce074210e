"""Atomic file output: every file the add-on writes (takes, CSVs, exports, .blend, reports) is
written beside its destination under a temporary name and renamed over it only once complete, so
a crash or an error never leaves a half file and never clobbers the previous one."""
from __future__ import annotations

import contextlib
import os
import uuid
from pathlib import Path


def temp_path_for(path: Path) -> Path:
    # Hidden, unique, and with the real extension last: Blender's exporters append one otherwise.
    return path.with_name(f".{path.stem}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}{path.suffix}")


def _fsync(path: Path, directory: bool = False) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass   # not every platform fsyncs directories; the rename itself is still atomic
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path):
    """Yields a temporary path beside ``path`` for a writer that wants a file name (an exporter);
    on success it is flushed to disk and moved into place, on any error it is deleted."""
    path = Path(path)
    tmp = temp_path_for(path)
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    _fsync(path.parent if str(path.parent) else Path("."), directory=True)


@contextlib.contextmanager
def atomic_open(path, mode: str = "wb", **open_args):
    """``open()`` for writing, atomically: the file appears at ``path`` complete or not at all."""
    with atomic_path(path) as tmp:
        with open(tmp, mode, **open_args) as fh:
            yield fh
