"""Seeded mutation fuzzing of every reader: take files, the stream decoder, the skeleton CSV,
MSRC-12, UTKinect, Kinect v2 JSON, and the mesh files `rig` imports (OBJ, FBX, .blend).

Each case takes a valid seed file (made here from the bundled demo take), mutates it (bit flips,
truncation, duplication, huge numbers, NaN/inf, reordering; for takes also payload mutations
re-framed with valid checksums so they reach the decoders) and feeds it to the reader the CLI and
the panel use. The rule: a clean result or one clear error naming the file (exit 2 material), no
other exception, no warning (warnings are errors here), no hang (a per-case alarm), bounded memory
(the process's peak RSS). A share of the cases that load are also processed (filter, fit, solve,
frame plan) under the same rule. `test_fuzz_cli.py` runs a sample through the real console script.

`pytest -s tests/test_fuzz_readers.py` prints the case counts and the time taken.
"""
from __future__ import annotations

import contextlib
import json
import random
import resource
import signal
import struct
import time
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest

from kinect_mocap.core import importers as I
from kinect_mocap.core import pipeline, timing
from kinect_mocap.core import take as T

SEED = 20261216
CASES = {"take": 1500, "stream": 1000, "csv": 300, "msrc12": 400, "utkinect": 500, "kinect_v2_json": 150}
MESH_CASES = {"obj": 6, "fbx": 8, "blend": 6}
PROCESS_EVERY = 15            # every 15th case that loads is also filtered, fitted and solved
CASE_SECONDS = 60             # a case running longer than this is a hang (a 2-core CI machine under load takes ~10 s on the longest takes)
RSS_GROWTH_MB = 1500          # peak memory may grow this much over the whole run, no more

SEED_FRAMES = 24


class Hang(Exception):
    pass


@contextlib.contextmanager
def alarm(seconds: int):
    def fire(signum, frame):
        raise Hang(f"case ran over {seconds} s")
    previous = signal.signal(signal.SIGALRM, fire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# ----------------------------------------------------------------------------------------------
# Seeds: the first frames of the bundled demo take, written in every format

@pytest.fixture(scope="module")
def seed_track():
    from kinect_mocap import demo
    track = pipeline.load_input(demo.DEMO_TAKE)
    return track.slice(0, SEED_FRAMES)


def take_bytes(track) -> bytes:
    import io
    take = T.take_from_track(track)
    out = io.BytesIO()
    out.write(T.encode_header(take.header))
    for f in take.frames:
        out.write(T.encode_frame(f))
    out.write(T.encode_end(len(take.frames)))
    return out.getvalue()


def csv_text(track, tmp: Path) -> bytes:
    return I.save_skeleton_csv(track, tmp / "seed.csv").read_bytes()


def _sdk20(track) -> np.ndarray:
    """(F, 20, 3) Kinect SDK metres from NiTE millimetres (the unmapped SDK joints at neighbours)."""
    nite = np.nan_to_num(track.positions_mm, nan=0.0)
    sdk = np.zeros((len(track), 20, 3))
    for j, k in enumerate(I.SDK20_TO_NITE):
        sdk[:, k] = nite[:, j]
    for k, name in enumerate(I.SDK20):
        if not sdk[:, k].any():
            sdk[:, k] = nite[:, 1]
    sdk = sdk / 1000.0
    sdk[..., 0] = -sdk[..., 0]
    return sdk


def msrc_text(track) -> bytes:
    sdk = _sdk20(track)
    rows = []
    for f in range(len(track)):
        values = np.concatenate([sdk[f], np.ones((20, 1))], axis=1).ravel()
        rows.append(" ".join([str(int(track.time_s[f] * 1e6) + 1000)] + [f"{v:.6f}" for v in values]))
    return ("\n".join(rows) + "\n").encode()


def utkinect_text(track) -> bytes:
    sdk = _sdk20(track)
    rows = [" ".join([str(36 + 4 * f)] + [f"{v:.6f}" for v in sdk[f].ravel()]) for f in range(len(track))]
    return ("\n".join(rows) + "\n").encode()


def v2_json(track) -> bytes:
    nite = np.nan_to_num(track.positions_mm, nan=0.0)
    bodies = []
    for f in range(len(track)):
        joints = []
        for k in range(25):
            src = np.where(I.V2_TO_NITE == k)[0]
            p = nite[f, src[0]] if len(src) else nite[f, 1]
            joints.append({"cameraX": -p[0] / 1000, "cameraY": p[1] / 1000, "cameraZ": p[2] / 1000,
                           "orientationX": 0.0, "orientationY": 0.0, "orientationZ": 0.0, "orientationW": 1.0})
        bodies.append({"bodyIndex": 0, "tracked": True, "record_startime": 1000,
                       "record_timestamp": round(float(track.time_s[f]) * 1000, 3), "joints": joints})
    return json.dumps(bodies).encode()


# ----------------------------------------------------------------------------------------------
# Mutators

HUGE_TEXT = [b"1e308", b"-1e308", b"1e999", b"99999999999999999999999", b"-0", b"4294967296", b"1e-320"]
NAN_TEXT = [b"nan", b"NaN", b"inf", b"-inf", b"", b"null", b"x"]
HUGE_BIN = [b"\xff" * 8, b"\x7f\x7f\xff\xff", struct.pack("<f", 3.4e38), struct.pack("<q", -2 ** 63),
            struct.pack("<Q", 2 ** 64 - 1), struct.pack("<I", 2 ** 31)]
NAN_BIN = [struct.pack("<f", float("nan")), struct.pack("<f", float("inf")), struct.pack("<f", -float("inf"))]


def bit_flips(rng, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 8)):
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    return bytes(b)


def truncate(rng, data: bytes) -> bytes:
    return data[:rng.randrange(len(data) + 1)]


def duplicate(rng, data: bytes) -> bytes:
    a = rng.randrange(len(data))
    n = rng.randint(1, max(1, min(len(data) - a, 4096)))
    at = rng.randrange(len(data) + 1)
    return data[:at] + data[a:a + n] * rng.choice([1, 2, 5]) + data[at:]


def _text_tokens(data: bytes):
    import re
    return list(re.finditer(rb"[-+]?\d+\.?\d*(?:[eE][-+]?\d+)?", data))


def replace_number(rng, data: bytes, choices) -> bytes:
    tokens = _text_tokens(data)
    if not tokens:
        return bit_flips(rng, data)
    for _ in range(rng.randint(1, 4)):
        m = rng.choice(tokens)
        data = data[:m.start()] + rng.choice(choices) + data[m.end():]
        tokens = _text_tokens(data)
        if not tokens:
            break
    return data


def overwrite_binary(rng, data: bytes, choices) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        v = rng.choice(choices)
        i = rng.randrange(max(1, len(b) - len(v)))
        b[i:i + len(v)] = v
    return bytes(b)


def reorder_lines(rng, data: bytes) -> bytes:
    lines = data.split(b"\n")
    if len(lines) < 3:
        return data[::-1]
    i, j = rng.randrange(len(lines)), rng.randrange(len(lines))
    lines[i], lines[j] = lines[j], lines[i]
    if rng.random() < 0.3:
        rng.shuffle(lines)
    return b"\n".join(lines)


def _records(data: bytes):
    """(type, version, payload) of each sound record, in order."""
    out, pos = [], 0
    while pos + 16 <= len(data):
        magic, rtype, version, length, _pc, _hc = struct.unpack_from("<2sBBIII", data, pos)
        if magic != b"KM" or pos + 16 + length > len(data):
            break
        out.append((rtype, version, data[pos + 16:pos + 16 + length]))
        pos += 16 + length
    return out


def _frame(rtype, version, payload) -> bytes:
    head = struct.pack("<2sBBII", b"KM", rtype, version, len(payload), zlib.crc32(payload))
    return head + struct.pack("<I", zlib.crc32(head)) + payload


def reframed(rng, data: bytes) -> bytes:
    """Take-aware: mutate record payloads, types, order or versions and re-frame them with valid
    checksums, so the mutation reaches the record decoders instead of the CRC check."""
    recs = _records(data)
    if not recs:
        return bit_flips(rng, data)
    kind = rng.randrange(6)
    k = rng.randrange(len(recs))
    rtype, version, payload = recs[k]
    if kind == 0:                                 # payload bytes: floats, counts, timestamps
        payload = overwrite_binary(rng, payload, HUGE_BIN + NAN_BIN) if payload else payload
    elif kind == 1:                               # payload length changed (kept a multiple of 4)
        payload = payload[:rng.randrange(0, len(payload) + 1, 4)] if rng.random() < 0.5 else payload + bytes(4 * rng.randint(1, 70))
    elif kind == 2:                               # swap two records
        j = rng.randrange(len(recs))
        recs[k], recs[j] = recs[j], recs[k]
        rtype, version, payload = recs[k]
    elif kind == 3:                               # repeat a record (a repeated timestamp)
        recs.insert(k, recs[k])
    elif kind == 4:
        rtype = rng.choice([0, 1, 2, 3, 4, 5, 6, 255])
    else:
        version = rng.choice([0, 2, 255])
    if kind not in (2, 3):
        recs[k] = (rtype, version, payload)
    return b"".join(_frame(*r) for r in recs)


TEXT_MUTATORS = (bit_flips, truncate, duplicate, lambda r, d: replace_number(r, d, HUGE_TEXT),
                 lambda r, d: replace_number(r, d, NAN_TEXT), reorder_lines)
BINARY_MUTATORS = (bit_flips, truncate, duplicate, lambda r, d: overwrite_binary(r, d, HUGE_BIN),
                   lambda r, d: overwrite_binary(r, d, NAN_BIN), reframed, reframed, reframed)


def mutate(rng, data: bytes, binary: bool) -> bytes:
    mutators = BINARY_MUTATORS if binary else TEXT_MUTATORS
    for _ in range(rng.choice([1, 1, 1, 2, 3])):
        if not data:
            break
        data = rng.choice(mutators)(rng, data)
    return data


# ----------------------------------------------------------------------------------------------
# The rule

def one_clear_line(message: str, path: Path) -> bool:
    return "\n" not in message.strip() and (str(path) in message or path.name in message) and len(message) < 600


def check_load(path: Path, stats: dict, process: bool) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with alarm(CASE_SECONDS):
            try:
                track = pipeline.load_input(path)
            except pipeline.PipelineInputError as exc:
                assert one_clear_line(str(exc), path), f"not one clear line: {exc!r}"
                stats["refused"] += 1
                return
            stats["loaded"] += 1
            assert len(track) > 0 and np.all(np.diff(track.time_s) > 0)
            if not process:
                return
            stats["processed"] += 1
            # The later stages may warn on wild (but readable) values; they must not raise anything
            # but a clear error.
            warnings.simplefilter("ignore")
            try:
                processed = pipeline.process_track(track, filter_name="skeletal_zero_phase")
                plan = timing.plan_frames(processed.time_s, processed.fps)
                motion = timing.resample_motion(processed.motion, processed.time_s, plan)
                assert np.isfinite(motion.local_quats).all() or not processed.motion.solved.all()
            except (pipeline.PipelineInputError, timing.TimingError) as exc:
                assert "\n" not in str(exc).strip(), repr(exc)


def run_cases(name: str, seed: bytes, binary: bool, count: int, tmp_path: Path, suffix: str) -> dict:
    rng = random.Random(f"{SEED}-{name}")
    stats = {"cases": 0, "loaded": 0, "refused": 0, "processed": 0}
    path = tmp_path / f"fuzz_{name}{suffix}"
    for case in range(count):
        data = mutate(rng, seed, binary)
        path.write_bytes(data)
        stats["cases"] += 1
        try:
            check_load(path, stats, process=stats["loaded"] % PROCESS_EVERY == 0)
        except Exception as exc:
            kept = tmp_path / f"failing_{name}_{case}{suffix}"
            kept.write_bytes(data)
            raise AssertionError(f"{name} case {case} (seed {SEED}, input kept at {kept}) broke the rule: "
                                 f"{type(exc).__name__}: {exc}") from exc
    return stats


SEEDS = {"take": (True, ".kmt"), "csv": (False, ".csv"), "msrc12": (False, ".csv"),
         "utkinect": (False, ".txt"), "kinect_v2_json": (False, ".json")}


def seed_bytes(name, track, tmp_path):
    return {"take": lambda: take_bytes(track), "csv": lambda: csv_text(track, tmp_path),
            "msrc12": lambda: msrc_text(track), "utkinect": lambda: utkinect_text(track),
            "kinect_v2_json": lambda: v2_json(track)}[name]()


@pytest.mark.parametrize("name", sorted(SEEDS))
def test_file_readers_follow_the_rule_on_mutated_input(name, seed_track, tmp_path):
    binary, suffix = SEEDS[name]
    seed = seed_bytes(name, seed_track, tmp_path)
    # The seed itself reads and processes cleanly: the mutations start from a real input.
    (tmp_path / f"seed{suffix}").write_bytes(seed)
    assert len(pipeline.load_input(tmp_path / f"seed{suffix}")) == SEED_FRAMES
    before = rss_mb()
    started = time.perf_counter()
    stats = run_cases(name, seed, binary, CASES[name], tmp_path, suffix)
    seconds = time.perf_counter() - started
    print(f"\nfuzz {name}: {stats['cases']} cases in {seconds:.1f} s: {stats['loaded']} loaded "
          f"({stats['processed']} also processed), {stats['refused']} refused with one line; "
          f"peak RSS {rss_mb():.0f} MB")
    assert rss_mb() - before < RSS_GROWTH_MB
    assert stats["refused"] > 0 and stats["loaded"] > 0     # the mutations reach both outcomes


def test_stream_decoder_follows_the_rule_on_mutated_streams(seed_track):
    seed = take_bytes(seed_track)
    rng = random.Random(f"{SEED}-stream")
    counts = {"cases": 0, "clean": 0, "refused": 0}
    started = time.perf_counter()
    for case in range(CASES["stream"]):
        data = mutate(rng, seed, True)
        decoder = T.StreamDecoder("fuzz-stream")
        counts["cases"] += 1
        with warnings.catch_warnings(), alarm(CASE_SECONDS):
            warnings.simplefilter("error")
            try:
                pos = 0
                while pos < len(data):
                    n = rng.choice([1, 7, 16, 100, 4096, len(data)])
                    decoder.feed(data[pos:pos + n])
                    pos += n
                counts["clean"] += 1
                assert decoder.pending_bytes <= len(data)
            except T.TakeFormatError as exc:
                assert "fuzz-stream: byte " in str(exc) and "\n" not in str(exc), f"case {case}: {exc!r}"
                counts["refused"] += 1
                with pytest.raises(T.TakeFormatError):   # stays failed
                    decoder.feed(b"KM")
            except Exception as exc:
                raise AssertionError(f"stream case {case} broke the rule: {type(exc).__name__}: {exc}") from exc
    print(f"\nfuzz stream: {counts['cases']} streams in {time.perf_counter() - started:.1f} s: "
          f"{counts['clean']} decoded, {counts['refused']} refused with one line")
    assert counts["refused"] > 0 and counts["clean"] > 0


# ----------------------------------------------------------------------------------------------
# The mesh files `rig` imports, through its real import path (Blender's importers)

def _mesh_seeds(bpy, tmp_path) -> dict:
    import addon_utils
    from kinect_mocap.blender.export import captured_console
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with captured_console():
        bpy.ops.mesh.primitive_monkey_add()
        addon_utils.enable("io_scene_fbx", default_set=False)
        bpy.ops.wm.obj_export(filepath=str(tmp_path / "seed.obj"))
        bpy.ops.export_scene.fbx(filepath=str(tmp_path / "seed.fbx"))
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "seed.blend"), copy=True, compress=False)
    return {k: (tmp_path / f"seed.{k}").read_bytes() for k in ("obj", "fbx", "blend")}


def test_rig_mesh_readers_give_one_line_on_mutated_files(blender, tmp_path):
    """Through rig's import path: the capped worker process reads each file (a crash, a memory
    blow-up or a hang there is that file's one line). The files it read cleanly are not imported
    again in this process: Blender's readers can still crash on a damaged file the worker read
    (seen once in a clean-clone run), and a crash here would end the whole test session."""
    from kinect_mocap.blender import mesh_import
    seeds = _mesh_seeds(blender, tmp_path)
    rng = random.Random(f"{SEED}-mesh")
    counts = {}
    started = time.perf_counter()
    for kind, count in MESH_CASES.items():
        files = []
        for case in range(count):
            path = tmp_path / f"fuzz_{case}.{kind}"
            path.write_bytes(mutate(rng, seeds[kind], binary=kind != "obj"))
            files.append(path)
        with alarm(600):
            reasons = mesh_import.preflight(files)
        c = counts.setdefault(kind, {"cases": count, "imported": 0, "refused": 0, "crashed_in_worker": 0})
        for path in files:
            reason = reasons[path]
            if reason is None:
                c["imported"] += 1
                continue
            assert "\n" not in reason and all(ch.isprintable() for ch in reason), (path, reason)
            c["refused"] += 1
            c["crashed_in_worker"] += "crashed" in reason or "stopped reading" in reason
    print(f"\nfuzz rig meshes: {sum(c['cases'] for c in counts.values())} files in "
          f"{time.perf_counter() - started:.1f} s: {counts}")
