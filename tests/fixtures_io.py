"""Real file-system conditions for the bad-output tests: a folder nobody can write (root ignores
permission bits, so for root a read-only tmpfs is mounted) and a nearly full disk (a 1 MiB tmpfs).
Import the fixtures into a test module: ``from fixtures_io import read_only_dir, small_disk``."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest


def _mount_tmpfs(path: Path, options: str) -> bool:
    if os.geteuid() != 0:
        return False
    run = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
                         capture_output=True, text=True)
    return run.returncode == 0


def _umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


@pytest.fixture
def read_only_dir(tmp_path):
    folder = tmp_path / "read_only"
    folder.mkdir()
    if os.geteuid() == 0:
        if not _mount_tmpfs(folder, "ro,size=64k"):
            pytest.skip("running as root and cannot mount a read-only tmpfs: no folder root cannot write")
        try:
            yield folder
        finally:
            _umount(folder)
        return
    folder.chmod(0o555)
    try:
        yield folder
    finally:
        folder.chmod(0o755)


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB file system: a .blend (about 2 MB) does not fit, a small BVH does."""
    folder = tmp_path / "small_disk"
    folder.mkdir()
    if not _mount_tmpfs(folder, "size=1m"):
        pytest.skip("cannot mount a small tmpfs here (needs root): no full disk to test on")
    try:
        yield folder
    finally:
        _umount(folder)
