"""A documented, seeded model of the errors a Kinect/NiTE skeleton adds to the true joint positions.

Per joint and per axis, in sensor millimetres, every term scaled by the joint's depth:

* **white noise**, ``N(0, white_mm)`` independent per frame;
* **temporally correlated noise**, an AR(1) process ``e[t] = rho e[t-1] + sqrt(1 - rho^2) n[t]`` with
  stationary standard deviation ``ar_mm`` (a skeleton fitted to a depth image wobbles over several
  frames, it does not only shimmer); ``rho`` is per frame at the track's own rate;
* the **depth axis** (sensor Z) gets both terms multiplied by ``depth_factor`` (a depth camera is
  least sure along its rays);
* the **depth dependence**: every standard deviation is multiplied by
  ``1 + depth_scale_per_m * (z_m - reference_depth_mm / 1000)``, with the depth clamped to the
  sensor's range ``[min_depth_mm, max_depth_mm]`` (and the factor to at least 0.25), so the figures
  above hold at the reference distance and grow linearly with depth (depth error grows with
  distance; linear is the local slope of the structured-light quadratic law over the working
  range); a performer a take carries beyond the range gets the noise of its edge;
* **glitches**: with probability ``glitch_p`` per joint-frame a joint jumps by a random direction of
  length uniform in ``glitch_mm`` and stays off for a number of frames uniform in ``glitch_frames``
  (inclusive): NiTE snapping a hand onto the body or a foot onto the floor;
* **single-frame dropouts**: with probability ``dropout_p`` per joint-frame a joint is missing;
* **confidence drops**: with probability ``confidence_drop_p`` per joint-frame a span of
  ``confidence_drop_frames`` frames starts where the joint is *inferred* (confidence 0.5, noise
  multiplied by ``inferred_noise_factor``) with probability ``confidence_half_share``, else not
  tracked (confidence 0);
* **lost tracking**: with probability ``lost_tracking_p`` per frame the whole skeleton is lost for a
  span of ``lost_tracking_frames`` frames (every joint confidence 0).

Missing joints (confidence 0) get NaN positions, the JointTrack convention (``zero_confidence='nan'``),
or repeat their last reported position as NiTE does (``zero_confidence='hold'``).

Every random stream comes from its own child of ``SeedSequence(seed)``, so the same seed gives the
same noise, and changing one term's parameters does not reshuffle the others.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from ..core.track import JointTrack


@dataclass(frozen=True)
class KinectNoise:
    white_mm: float = 12.0
    ar_mm: float = 10.0
    ar_rho: float = 0.8
    depth_factor: float = 1.5
    glitch_p: float = 0.004
    glitch_mm: tuple[float, float] = (150.0, 400.0)
    glitch_frames: tuple[int, int] = (1, 5)
    dropout_p: float = 0.0
    confidence_drop_p: float = 0.0
    lost_tracking_p: float = 0.0
    lost_tracking_frames: tuple[int, int] = (5, 30)
    depth_scale_per_m: float = 0.5
    # beyond the agreed signature: the finer knobs of the terms above
    confidence_drop_frames: tuple[int, int] = (1, 10)
    confidence_half_share: float = 0.7
    inferred_noise_factor: float = 2.0
    reference_depth_mm: float = 2500.0
    min_depth_mm: float = 800.0      # Kinect v1 working range
    max_depth_mm: float = 4500.0
    zero_confidence: str = "nan"   # "nan" or "hold"

    def __post_init__(self) -> None:
        for name in ("white_mm", "ar_mm", "depth_factor", "depth_scale_per_m", "inferred_noise_factor"):
            if getattr(self, name) < 0:
                raise ValueError(f"KinectNoise.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.ar_rho < 1.0:
            raise ValueError(f"KinectNoise.ar_rho must be in [0, 1), got {self.ar_rho}")
        for name in ("glitch_p", "dropout_p", "confidence_drop_p", "lost_tracking_p", "confidence_half_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"KinectNoise.{name} must be a probability, got {getattr(self, name)}")
        for name in ("glitch_frames", "confidence_drop_frames", "lost_tracking_frames"):
            lo, hi = getattr(self, name)
            if not 1 <= lo <= hi:
                raise ValueError(f"KinectNoise.{name} must be (min, max) frames with 1 <= min <= max")
        lo, hi = self.glitch_mm
        if not 0 <= lo <= hi:
            raise ValueError("KinectNoise.glitch_mm must be (min, max) with 0 <= min <= max")
        if not 0 < self.min_depth_mm <= self.max_depth_mm:
            raise ValueError("KinectNoise: need 0 < min_depth_mm <= max_depth_mm")
        if self.zero_confidence not in ("nan", "hold"):
            raise ValueError(f"KinectNoise.zero_confidence must be 'nan' or 'hold', got {self.zero_confidence!r}")

    @classmethod
    def none(cls) -> "KinectNoise":
        """No noise at all: the truth passes through unchanged."""
        return cls(white_mm=0.0, ar_mm=0.0, glitch_p=0.0)

    def with_options(self, **changes) -> "KinectNoise":
        return replace(self, **changes)


def depth_scale(z_mm: np.ndarray, noise: KinectNoise) -> np.ndarray:
    """The multiplier of every noise standard deviation at depth ``z_mm``."""
    z = np.nan_to_num(np.asarray(z_mm, float), nan=noise.reference_depth_mm)
    z_m = np.clip(z, noise.min_depth_mm, noise.max_depth_mm) / 1000.0
    return np.maximum(0.25, 1.0 + noise.depth_scale_per_m * (z_m - noise.reference_depth_mm / 1000.0))


def _spans(rng: np.random.Generator, shape: tuple[int, ...], p: float, frames: tuple[int, int]):
    """Random spans along axis 0: (mask, event_id) where event_id is the index of the latest event
    covering each cell (-1 outside spans). Vectorised through a running maximum of span ends."""
    starts = rng.random(shape) < p
    lengths = rng.integers(frames[0], frames[1] + 1, size=shape)
    f = shape[0]
    t = np.arange(f).reshape((f,) + (1,) * (len(shape) - 1))
    end = np.where(starts, t + lengths, 0)
    covered = np.maximum.accumulate(end, axis=0) > t
    ids = np.where(starts, np.arange(starts.size).reshape(shape), -1)
    latest = np.maximum.accumulate(ids, axis=0)
    return covered, np.where(covered, latest, -1), starts


def _ar1(rng: np.random.Generator, shape: tuple[int, ...], rho: float) -> np.ndarray:
    """Unit-variance stationary AR(1) along axis 0."""
    innov = rng.standard_normal(shape)
    out = np.empty(shape)
    out[0] = innov[0]
    k = np.sqrt(1.0 - rho * rho)
    for i in range(1, shape[0]):
        out[i] = rho * out[i - 1] + k * innov[i]
    return out


def apply_noise(track: JointTrack, noise: KinectNoise = KinectNoise(), seed: int = 0) -> JointTrack:
    """The track as a Kinect would report it. Deterministic for a given seed.

    The returned track's ``meta['noise']`` holds the parameters, the seed and the masks of what was
    done (``glitch`` (F, 15) bool, ``missing`` (F, 15) bool, ``inferred`` (F, 15) bool,
    ``lost`` (F,) bool), so metrics can look at glitch frames separately.
    """
    truth = np.asarray(track.positions_mm, float)
    f, j, _ = truth.shape
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(6)]
    rng_white, rng_ar, rng_glitch, rng_drop, rng_conf, rng_lost = streams

    scale = depth_scale(truth[..., 2], noise)[..., None]          # (F, J, 1)
    axis_gain = np.array([1.0, 1.0, noise.depth_factor])
    white = rng_white.standard_normal((f, j, 3)) * noise.white_mm
    ar = _ar1(rng_ar, (f, j, 3), noise.ar_rho) * noise.ar_mm if f else np.zeros((0, j, 3))
    jitter = (white + ar) * axis_gain * scale

    # Glitches: one random offset per event, held over its span.
    glitch, gid, _ = _spans(rng_glitch, (f, j), noise.glitch_p, noise.glitch_frames)
    n_events = f * j
    directions = rng_glitch.standard_normal((max(n_events, 1), 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    magnitudes = rng_glitch.uniform(noise.glitch_mm[0], noise.glitch_mm[1], size=max(n_events, 1))
    offsets = directions * magnitudes[:, None]
    glitch_offset = np.where(glitch[..., None], offsets[np.maximum(gid, 0)], 0.0)

    # Confidence drops: inferred (0.5) or untracked (0) spans.
    dropped, did, _ = _spans(rng_conf, (f, j), noise.confidence_drop_p, noise.confidence_drop_frames)
    half = rng_conf.random(max(n_events, 1)) < noise.confidence_half_share
    inferred = dropped & half[np.maximum(did, 0)]
    untracked = dropped & ~inferred
    dropout = rng_drop.random((f, j)) < noise.dropout_p
    lost, _, _ = _spans(rng_lost, (f,), noise.lost_tracking_p, noise.lost_tracking_frames)

    gain = np.where(inferred, noise.inferred_noise_factor, 1.0)[..., None]
    noisy = truth + jitter * gain + glitch_offset

    missing = untracked | dropout | lost[:, None] | ~np.isfinite(truth).all(axis=-1)
    confidence = np.where(inferred, 0.5, 1.0) * np.asarray(track.confidence, float)
    confidence = np.where(missing, 0.0, confidence)
    if noise.zero_confidence == "nan":
        noisy[missing] = np.nan
    else:
        noisy = _hold_last(noisy, missing)

    meta = dict(track.meta)
    meta["noise"] = {
        "params": asdict(noise), "seed": seed,
        "glitch": glitch & ~missing, "missing": missing, "inferred": inferred & ~missing, "lost": lost,
    }
    return replace(track, positions_mm=noisy, confidence=confidence, meta=meta)


def _hold_last(positions: np.ndarray, missing: np.ndarray) -> np.ndarray:
    """Missing cells repeat the joint's last reported position (NaN before the first one)."""
    f = positions.shape[0]
    idx = np.where(~missing, np.arange(f)[:, None], -1)
    idx = np.maximum.accumulate(idx, axis=0)
    held = np.take_along_axis(positions, np.maximum(idx, 0)[..., None], axis=0)
    held[idx < 0] = np.nan
    return held
