"""Joint filters behind one small interface (see ``base.py``), and the registry the CLI, the Blender
panel and the validation use to list and build them by name.

``make_filter(name, **params)`` builds one; ``filter_track(track, name, **params)`` applies one to a
whole :class:`~kinect_mocap.core.track.JointTrack`. ``DEFAULT_LIVE_FILTER`` is the causal filter
the live path uses, ``DEFAULT_BAKE_FILTER`` the offline one baking uses (the validation report
has the figures that chose them).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from .adwin import Adwin
from .adwin_mean import AdwinFilter
from .base import JointFilter, OfflineJointFilter, filter_track, measured_mask
from .butterworth import ButterworthFilter
from .holt import HoltFilter
from .one_euro import OneEuroFilter
from .passthrough import NoFilter
from .robust_zero_phase import RobustZeroPhaseFilter
from .skeletal import SkeletalFilter
from .skeletal_zero_phase import SkeletalZeroPhaseFilter


@dataclass(frozen=True)
class FilterSpec:
    name: str
    factory: Callable[..., JointFilter]
    description: str
    causal: bool
    params: dict[str, str] = field(default_factory=dict)   # parameter name -> what it is (and default)


def _spec(cls, description: str, params: dict[str, str]) -> FilterSpec:
    return FilterSpec(cls.name, cls, description, cls.causal, params)


FILTERS: dict[str, FilterSpec] = {s.name: s for s in (
    _spec(NoFilter, "No filtering: the measurements as they came (missing joints hold their last value).", {}),
    _spec(SkeletalFilter,
          "Live default: per-joint constant-velocity Kalman gate that holds back jumps the next frames "
          "do not confirm (soon accepted if bone lengths agree), bone lengths fitted online, NiTE "
          "confidence weighting, joints moved onto the fitted lengths, then One Euro smoothing.",
          {"accel_mm_s2": "trunk acceleration scale of the motion model, mm/s^2 (6000; limbs more)",
           "noise_mm": "measurement noise per axis of a confident joint, mm (15)",
           "depth_factor": "depth-axis noise multiplier (1.5)",
           "gate_sigma": "gate in robust innovation scales, never below the body's noise (4.5)",
           "bone_gate_sigma": "jumps past this many scales that break a bone are held back (3)",
           "min_jump_mm": "smallest jump ever held back, mm (110)",
           "bone_tolerance": "bone-length tolerance in robust sigmas of the fitted length (3)",
           "bone_floor_mm": "smallest bone-length tolerance, mm (25)",
           "confirm_frames": "frames a bone-consistent jump is held before it is taken (1)",
           "max_reject_frames": "frames any jump is held at most (6)",
           "max_hold_s": "time any jump is held at most, s (0.25; for irregular frame steps)",
           "gap_reset_s": "a joint unseen this long restarts where it reappears, s (0.15)",
           "bone_window": "frames in the running median of each bone length (64)",
           "mincutoff": "One Euro stage minimum cutoff, Hz (3)",
           "beta": "One Euro stage speed coefficient, Hz per mm/s (0.01)",
           "length_passes": "sweeps moving the joints onto the fitted segment lengths before the One Euro stage; 0: off (3)",
           "scale_start": "a joint's first settled innovations averaged plainly into its noise scale (on; off: 0.05 a frame from the start)",
           "mirror_start": "before a joint's bones are known, its held jumps judged and its segments moved by their mirror images (on)",
           "depth_prior": "a joint's first noise scale from its depth (the noise model's growth with distance) instead of noise_mm (on)",
           "follow_held": "a held-back joint follows its held samples' motion at its offset from them (on; off: carried by its neighbours)",
           "keep_left_track": "the track a taken jump left is carried like a held joint and kept through a second jump (on)"}),
    _spec(OneEuroFilter, "One Euro filter (Casiez et al. 2012) per coordinate, mm and seconds.",
          {"mincutoff": "minimum cutoff, Hz (3)", "beta": "speed coefficient, Hz per mm/s (0.01)",
           "dcutoff": "cutoff of the speed estimate, Hz (1)"}),
    _spec(HoltFilter, "Kinect SDK v1 double-exponential (Holt) smoothing with its default parameters.",
          {"smoothing": "(0.5)", "correction": "(0.5)", "prediction": "frames ahead (0.5)",
           "jitter_radius_mm": "(50)", "max_deviation_radius_mm": "(40)"}),
    _spec(AdwinFilter, "The thesis's filter: ADWIN2 window mean per joint coordinate (lags on motion).",
          {"delta": "confidence of the cut test (0.002)", "bound": "'variance' or 'hoeffding' (variance)",
           "clock": "check for a cut every this many values (1)",
           "value_range_mm": "coordinate range the Hoeffding bound scales to, mm (1000)",
           "reset_on_drift": "drop the whole window after a change, as river does (False)"}),
    _spec(ButterworthFilter, "Offline zero-phase Butterworth low-pass (filtfilt); gaps stay missing.",
          {"cutoff_hz": "(6)", "order": "(2)"}),
    _spec(SkeletalZeroPhaseFilter,
          "Bake default (offline): the skeletal glitch test run forward and backward in time, held-back "
          "samples and gaps bridged, then a zero-phase Butterworth low-pass (the trunk at half the "
          "cutoff, the ends from a line) and the joints moved onto the take's segment lengths; missing "
          "frames stay missing.",
          {"cutoff_hz": "low-pass cutoff, Hz (3)", "order": "Butterworth order (2)",
           "accel_mm_s2": "motion model of the glitch test, as skeletal (6000)",
           "depth_cutoff_ratio": "the depth axis's cutoff as a share of cutoff_hz (1)",
           "trunk_cutoff_ratio": "the trunk's (head, neck, shoulders, torso, hips) cutoff as a share (0.5)",
           "edge_periods": "a take's ends from a line over this many cut-off periods; 0: filtfilt's own (0.7)",
           "length_passes": "sweeps moving the smoothed joints onto the take's segment lengths; 0: off (30)",
           "span_sigmas": "a 1-6 frame span of one joint this many noise scales off the motion around it "
                          "by one offset is a glitch (skeletal_zero_phase.span_glitches); 0: off (8)",
           "span_travel": "... and its offset more than this many times the path the joint travels (2)",
           "mirror_start": "the glitch test's mirror-segment rules for joints whose bones are not known yet, as skeletal (off)"}),
    _spec(RobustZeroPhaseFilter,
          "Offline: a whole-take glitch test (Hampel test on a running median, bone lengths against "
          "the take's fitted lengths, and the skeletal test forward and backward), outliers bridged, "
          "then a zero-phase Butterworth low-pass; missing frames stay missing.",
          {"cutoff_hz": "low-pass cutoff, Hz (3)", "order": "Butterworth order (2)",
           "accel_mm_s2": "motion model of the skeletal test (6000)",
           "window": "frames of the running median, odd (11)",
           "hampel_sigma": "a sample this many robust scales off its running median is an outlier (4)",
           "bone_hampel_sigma": "... or this many when it also breaks a bone (2.5)",
           "min_jump_mm": "smallest distance from the running median ever flagged, mm (60)",
           "bone_sigma": "a segment this many spreads off its take length is broken (3)",
           "bone_floor_mm": "smallest bone-length tolerance, mm (25)",
           "depth_factor": "depth-axis noise multiplier (1.5)",
           "reference": "'smooth' (the skeletal test's smoothed take) or 'median' (running median)",
           "depth_cutoff_ratio": "the depth axis's cutoff as a share of cutoff_hz (1)",
           "trunk_cutoff_ratio": "the trunk's cutoff as a share of cutoff_hz (0.5)",
           "passes": "Hampel passes, each against the take smoothed without the outliers so far (1)",
           "edge_periods": "a take's ends from a line over this many cut-off periods; 0: filtfilt's own (0.7)",
           "length_passes": "sweeps moving the smoothed joints onto the take's segment lengths; 0: off (3)"}),
)}

DEFAULT_LIVE_FILTER = "skeletal"
DEFAULT_BAKE_FILTER = "skeletal_zero_phase"


def make_filter(name: str, **params) -> JointFilter:
    """A new filter by registry name; unknown names or parameters raise ValueError saying what exists."""
    spec = FILTERS.get(name)
    if spec is None:
        raise ValueError(f"unknown filter {name!r}; known filters: {', '.join(FILTERS)}")
    unknown = sorted(set(params) - set(spec.params))
    if unknown:
        allowed = ", ".join(spec.params) or "none"
        raise ValueError(f"filter {name!r} has no parameter {', '.join(unknown)} (parameters: {allowed})")
    return spec.factory(**params)


__all__ = ["Adwin", "FILTERS", "FilterSpec", "DEFAULT_LIVE_FILTER", "DEFAULT_BAKE_FILTER", "JointFilter",
           "OfflineJointFilter", "filter_track", "make_filter", "measured_mask"]
