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
