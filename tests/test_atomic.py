"""Atomic output: a file appears complete or not at all, and a failed write keeps the old one."""
import pytest

from kinect_mocap.core.atomic import atomic_open, atomic_path


def test_failed_write_keeps_the_previous_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "take.kmt"
    target.write_bytes(b"old take")
    with pytest.raises(RuntimeError):
        with atomic_open(target, "wb") as fh:
            fh.write(b"half a new ta")
            raise RuntimeError("writer crashed")
    assert target.read_bytes() == b"old take"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["take.kmt"]


def test_successful_write_replaces_and_temporary_keeps_the_extension(tmp_path):
    target = tmp_path / "out.bvh"
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".bvh" and tmp.name.startswith(".")
        assert not target.exists()           # nothing at the destination until the write completed
        tmp.write_text("HIERARCHY")
    assert target.read_text() == "HIERARCHY"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bvh"]


# -- issue 11: the clean-up never raises over the real error, messages name the destination, and a
# temporary left by a killed writer is removed by the next write.

import os
import subprocess
import sys

from fixtures_io import read_only_dir  # noqa: F401  (a fixture)
from kinect_mocap.core.atomic import OutputError, check_writable, stale_temporaries, temp_path_for


def test_a_folder_that_cannot_be_written_gives_one_error_naming_the_target(read_only_dir):
    target = read_only_dir / "out.bvh"
    with pytest.raises(OutputError) as err:
        with atomic_open(target, "w") as fh:
            fh.write("never")
    message = str(err.value)
    assert str(target) in message and ".tmp-" not in message and "\n" not in message
    with pytest.raises(OutputError, match="out.bvh"):
        check_writable(target)


def test_errors_inside_the_block_name_the_target_not_the_temporary(tmp_path):
    target = tmp_path / "take.kmt"
    with pytest.raises(OutputError) as err:
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise OSError(28, "No space left on device", str(tmp))   # as a writer's write() raises it
    assert str(target) in str(err.value) and tmp.name not in str(err.value)
    assert "no space left on device" in str(err.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_killed_writers_temporary_is_removed_by_the_next_write(tmp_path):
    target = tmp_path / "demo.fbx"
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    leftover = target.with_name(temp_path_for(target).name.replace(f"-{os.getpid()}-", f"-{dead.pid}-"))
    leftover.write_bytes(b"half an export")
    mine = temp_path_for(target)        # this process is alive: its temporaries are not stale
    mine.write_bytes(b"in progress")
    assert stale_temporaries(target) == [leftover]
    with atomic_open(target, "wb") as fh:
        fh.write(b"whole")
    assert not leftover.exists() and mine.exists() and target.read_bytes() == b"whole"
