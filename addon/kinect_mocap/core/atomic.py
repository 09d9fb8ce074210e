"""Atomic file output: every file the add-on writes (takes, CSVs, exports, .blend, reports) is
written beside its destination under a temporary name and renamed over it only once complete, so
a crash or an error never leaves a half file and never clobbers the previous one.

Errors name the destination, never the hidden temporary. A temporary left behind by a process
that was killed (nothing can clean up after SIGKILL) is removed by the next write to the same
destination once its process is gone.
"""
from __future__ import annotations

import contextlib
import errno
import os
import re
import uuid
from pathlib import Path

_TEMP_MARK = ".tmp-"


class OutputError(OSError):
    """An output cannot be written; ``str()`` is one line naming the destination and the cause."""

    def __init__(self, path, reason: str, err: int | None = None):
        self.path = str(path)
        self.reason = reason
        super().__init__(err or 0, f"{self.path}: {reason}")

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


def temp_path_for(path: Path) -> Path:
    # Hidden, unique, and with the real extension last: Blender's exporters append one otherwise.
    return path.with_name(f".{path.stem}{_TEMP_MARK}{os.getpid()}-{uuid.uuid4().hex[:8]}{path.suffix}")


def _temp_pattern(path: Path) -> re.Pattern:
    return re.compile(re.escape(f".{path.stem}{_TEMP_MARK}") + r"(\d+)-[0-9a-f]{8}" + re.escape(path.suffix) + "$")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True       # exists, owned by someone else
    return True


def stale_temporaries(path) -> list[Path]:
    """Temporaries for ``path`` whose writing process no longer exists (it was killed)."""
    path = Path(path)
    pattern = _temp_pattern(path)
    try:
        names = os.listdir(path.parent if str(path.parent) else ".")
    except OSError:
        return []
    out = []
    for name in names:
        m = pattern.match(name)
        if m and not _pid_alive(int(m.group(1))):
            out.append(path.with_name(name))
    return out


def remove_stale_temporaries(path) -> int:
    removed = 0
    for stale in stale_temporaries(path):
        with contextlib.suppress(OSError):
            stale.unlink()
            removed += 1
    return removed


def describe_os_error(exc: BaseException) -> str:
    """'no space left on device', 'permission denied', ...: the cause without any file name."""
    if isinstance(exc, OutputError):
        return exc.reason
    if isinstance(exc, OSError) and exc.errno:
        return (exc.strerror or os.strerror(exc.errno)).lower()
    return str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__


def check_writable(path) -> Path:
    """Raise ``OutputError`` unless a file can be created at ``path`` (its folder exists and is
    writable, it is not a folder). Checked before long work so nothing is computed, or half
    written, for an output that cannot be written. Creates and removes one probe file."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise OutputError(path, "is a folder", errno.EISDIR)
    if not folder.is_dir():
        raise OutputError(path, f"folder {folder} does not exist", errno.ENOENT)
    if path.exists() and not os.access(path, os.W_OK) and not os.access(folder, os.W_OK):
        raise OutputError(path, "permission denied", errno.EACCES)
    probe = temp_path_for(path)
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except OSError as exc:
        raise OutputError(path, f"cannot write in {folder}: {describe_os_error(exc)}", exc.errno) from None
    os.close(fd)
    with contextlib.suppress(OSError):
        probe.unlink()
    return path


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
    on success it is flushed to disk and moved into place, on any error it is deleted. An
    ``OSError`` from the writer or the rename comes out as ``OutputError`` naming ``path``."""
    path = Path(path)
    remove_stale_temporaries(path)
    tmp = temp_path_for(path)
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        # The temporary may never have been created (read-only folder, full disk): cleaning up
        # must not raise over the real error.
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(path, describe_os_error(exc), exc.errno) from None
        raise
    _fsync(path.parent if str(path.parent) else Path("."), directory=True)


@contextlib.contextmanager
def atomic_open(path, mode: str = "wb", **open_args):
    """``open()`` for writing, atomically: the file appears at ``path`` complete or not at all."""
    with atomic_path(path) as tmp:
        with open(tmp, mode, **open_args) as fh:
            yield fh
