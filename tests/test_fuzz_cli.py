"""A sample of the fuzzer's mutated inputs through the real console script: `kinect-mocap bake`
(takes, CSV, MSRC-12, UTKinect, Kinect v2 JSON) and `kinect-mocap rig` (a damaged .blend) each
end in exit 0 with their outputs, or exit 2 with exactly one error line; never a traceback,
never a temporary left behind, never anything but the list of outputs on stdout."""
from __future__ import annotations

import random
import subprocess
import sys
from pathlib import Path

import pytest

import test_fuzz_readers as F
from kinect_mocap.core import pipeline

CLI = Path(sys.executable).parent / "kinect-mocap"
PER_FORMAT = {"take": 2, "csv": 2, "msrc12": 1, "utkinect": 1, "kinect_v2_json": 1}

pytestmark = pytest.mark.slow


def _samples(track, tmp_path):
    """Per format: mutated files, half that the reader loads and half that it refuses (seeded)."""
    out = []
    for name, count in PER_FORMAT.items():
        binary, suffix = F.SEEDS[name]
        seed = F.seed_bytes(name, track, tmp_path)
        rng = random.Random(f"{F.SEED}-cli-{name}")
        want = {"loads": (count + 1) // 2, "refused": count // 2}
        for case in range(400):
            if not any(want.values()):
                break
            path = tmp_path / f"cli_{name}_{case}{suffix}"
            path.write_bytes(F.mutate(rng, seed, binary))
            try:
                pipeline.load_input(path)
                outcome = "loads"
            except pipeline.PipelineInputError:
                outcome = "refused"
            if want[outcome]:
                want[outcome] -= 1
                out.append((name, outcome, path))
            else:
                path.unlink()
    return out


def test_mutated_inputs_through_the_console_script(tmp_path):
    if not CLI.exists():
        pytest.skip(f"console script not installed at {CLI} (run make setup)")
    from kinect_mocap import demo
    track = pipeline.load_input(demo.DEMO_TAKE).slice(0, F.SEED_FRAMES)
    inputs = tmp_path / "in"
    inputs.mkdir()
    samples = _samples(track, inputs)
    assert len(samples) == sum(PER_FORMAT.values())
    outcomes = []
    for name, expected, path in samples:
        out = tmp_path / f"out_{path.stem}"
        out.mkdir()
        run = subprocess.run([str(CLI), "bake", str(path), "--bvh", str(out / "x.bvh"), "-q"],
                             capture_output=True, text=True, timeout=300)
        lines = [ln for ln in run.stderr.splitlines() if ln.strip() and "warning:" not in ln]
        assert "Traceback" not in run.stderr, (path, run.stderr)
        assert run.returncode in (0, 2), (path, run.returncode, run.stderr)
        if run.returncode == 2:
            assert len(lines) == 1 and lines[0].startswith("kinect-mocap bake: error: ") and path.name in lines[0], \
                (path, run.stderr)
            assert list(out.iterdir()) == []
        else:
            assert lines == [], (path, run.stderr)
            assert run.stdout.strip() == f"bvh: {out / 'x.bvh'}" and (out / "x.bvh").stat().st_size > 0
        if expected == "refused":
            assert run.returncode == 2, (path, run.stderr)   # what the reader refuses, the CLI refuses
        outcomes.append((name, run.returncode))
    damaged = tmp_path / "damaged.blend"
    seeds = F._mesh_seeds(__import__("bpy"), tmp_path)
    rng = random.Random(f"{F.SEED}-cli-blend")
    damaged.write_bytes(F.bit_flips(rng, F.truncate(rng, seeds["blend"][: len(seeds["blend"]) // 2])))
    run = subprocess.run([str(CLI), "rig", str(damaged), "--out", str(tmp_path / "r.blend"), "-q"],
                         capture_output=True, text=True, timeout=600)
    assert "Traceback" not in run.stderr and run.returncode == 2, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and run.stdout == "", run.stderr
    assert "damaged.blend" in run.stderr and not (tmp_path / "r.blend").exists()
    print(f"\nfuzz through the CLI: {len(outcomes) + 1} runs, exit codes {outcomes + [('blend', run.returncode)]}")
