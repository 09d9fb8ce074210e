"""MediaPipe Pose's 33 landmarks -> NiTE's 15 joints, as one (15, 33) weight matrix.

MediaPipe names the performer's own left and right, as NiTE and ``core.joints`` do (an unmirrored
stream: the performer's left hand at larger sensor X), so LEFT maps to left.

The joints are the project's definitions on the MakeHuman game-engine rig (``rig.accuracy``):

| NiTE joint | definition (rig) | from MediaPipe |
|---|---|---|
| HEAD | skull base (``head`` bone head) | ears' midpoint, moved ``HEAD_TOWARD_SHOULDERS`` of the way to the shoulders' midpoint |
| NECK | ``neck_01`` head (base of the neck) | shoulders' midpoint, moved ``NECK_TOWARD_EARS`` of the way to the ears' midpoint |
| TORSO | halfway between the hip centre and NECK | exactly that, from the two rows above |
| SHOULDER, ELBOW | ``upperarm``, ``lowerarm`` heads | the shoulder / elbow landmark |
| HAND | the wrist (``hand`` head) | the wrist landmark |
| HIP | ``thigh`` head (the hip joint) | the hip landmark |
| KNEE | ``calf`` head | the knee landmark |
| FOOT | the ankle (``foot`` head) | the ankle landmark |

NiTE's HEAD, NECK and TORSO are not landmarks: the two fractions are what was measured on rendered
frames of the MakeHuman body (``measure_fractions`` fits them by least squares, on MediaPipe world
landmarks against the rendered truth joints: see the README's tracker section for the command and the
clip it was fitted on). HAND, HIP and FOOT are landmarks whose definitions agree with the rig's.
"""
from __future__ import annotations

import numpy as np

from ..core import joints as J

LANDMARK_NAMES = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder", "right_shoulder", "left_elbow",
    "right_elbow", "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index", "right_index",
    "left_thumb", "right_thumb", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
    "left_heel", "right_heel", "left_foot_index", "right_foot_index",
)
LM = {name: i for i, name in enumerate(LANDMARK_NAMES)}
NOSE, L_EAR, R_EAR = LM["nose"], LM["left_ear"], LM["right_ear"]
L_SHOULDER, R_SHOULDER, L_HIP, R_HIP = LM["left_shoulder"], LM["right_shoulder"], LM["left_hip"], LM["right_hip"]
L_ANKLE, R_ANKLE, L_HEEL, R_HEEL = LM["left_ankle"], LM["right_ankle"], LM["left_heel"], LM["right_heel"]
L_FOOT_INDEX, R_FOOT_INDEX = LM["left_foot_index"], LM["right_foot_index"]
FACE = tuple(range(11))
TORSO_LANDMARKS = (L_SHOULDER, R_SHOULDER, L_HIP, R_HIP)

# Measured: ``measure_fractions`` on the depth-lifted landmarks of 20 rendered frames of the DEV clip
# "dataset-1_bye_normal_001" gave 0.103 and 0.390 (guesses before: 0.25 and 0.2). Checked on another clip,
# "dataset-1_bow_normal_001" (10 frames, depth): HEAD 66 -> 50 mm, NECK 64 -> 46 mm, all joints 30.5 -> 27.9 mm.
HEAD_TOWARD_SHOULDERS = 0.10
NECK_TOWARD_EARS = 0.39

_DIRECT = {
    J.L_SHOULDER: "left_shoulder", J.R_SHOULDER: "right_shoulder", J.L_ELBOW: "left_elbow", J.R_ELBOW: "right_elbow",
    J.L_HAND: "left_wrist", J.R_HAND: "right_wrist", J.L_HIP: "left_hip", J.R_HIP: "right_hip",
    J.L_KNEE: "left_knee", J.R_KNEE: "right_knee", J.L_FOOT: "left_ankle", J.R_FOOT: "right_ankle",
}


def weight_matrix(head_toward_shoulders: float = HEAD_TOWARD_SHOULDERS,
                  neck_toward_ears: float = NECK_TOWARD_EARS) -> np.ndarray:
    """(15, 33): joints = W @ landmarks (any coordinates: pixels, metres, mm). Rows sum to 1."""
    w = np.zeros((J.JOINT_COUNT, len(LANDMARK_NAMES)))
    for j, name in _DIRECT.items():
        w[j, LM[name]] = 1.0
    ears = np.zeros(len(LANDMARK_NAMES))
    ears[[L_EAR, R_EAR]] = 0.5
    shoulders = np.zeros(len(LANDMARK_NAMES))
    shoulders[[L_SHOULDER, R_SHOULDER]] = 0.5
    hips = np.zeros(len(LANDMARK_NAMES))
    hips[[L_HIP, R_HIP]] = 0.5
    w[J.HEAD] = (1 - head_toward_shoulders) * ears + head_toward_shoulders * shoulders
    w[J.NECK] = (1 - neck_toward_ears) * shoulders + neck_toward_ears * ears
    w[J.TORSO] = 0.5 * (w[J.NECK] + hips)
    return w


WEIGHTS = weight_matrix()


def map_points(landmarks: np.ndarray, weights: np.ndarray = WEIGHTS) -> np.ndarray:
    """(..., 33, D) -> (..., 15, D). NaN landmarks with a non-zero weight make the joint NaN."""
    return np.einsum("jl,...ld->...jd", weights, np.asarray(landmarks, dtype=np.float64))


def map_confidence(visibility: np.ndarray, weights: np.ndarray = WEIGHTS) -> np.ndarray:
    """(..., 33) -> (..., 15): a joint is as visible as the least visible landmark it is made of."""
    v = np.asarray(visibility, dtype=np.float64)
    used = weights > 0
    out = np.where(used, v[..., None, :], np.inf).min(axis=-1)
    return np.clip(out, 0.0, 1.0)


def measure_fractions(landmarks: np.ndarray, truth: np.ndarray) -> dict:
    """Fit HEAD_TOWARD_SHOULDERS and NECK_TOWARD_EARS by least squares.

    landmarks: (n, 33, 3) in the same space as truth (n, 15, 3) (e.g. both after a similarity alignment).
    Returns the two fractions and the mean error of HEAD and NECK before and after (same units as input).
    """
    lm = np.asarray(landmarks, float)
    tr = np.asarray(truth, float)
    ears = 0.5 * (lm[:, L_EAR] + lm[:, R_EAR])
    sh = 0.5 * (lm[:, L_SHOULDER] + lm[:, R_SHOULDER])
    ok = np.isfinite(ears).all(1) & np.isfinite(sh).all(1) & np.isfinite(tr[:, [J.HEAD, J.NECK]]).all((1, 2))
    d = (sh - ears)[ok]
    a = float(np.sum(d * (tr[ok, J.HEAD] - ears[ok])) / max(np.sum(d * d), 1e-12))
    b = float(np.sum(-d * (tr[ok, J.NECK] - sh[ok])) / max(np.sum(d * d), 1e-12))

    def err(ha, nb):
        m = map_points(lm[ok], weight_matrix(ha, nb))
        return (float(np.linalg.norm(m[:, J.HEAD] - tr[ok, J.HEAD], axis=1).mean()),
                float(np.linalg.norm(m[:, J.NECK] - tr[ok, J.NECK], axis=1).mean()))
    return {"head_toward_shoulders": a, "neck_toward_ears": b, "frames": int(ok.sum()),
            "error_before": err(HEAD_TOWARD_SHOULDERS, NECK_TOWARD_EARS), "error_after": err(a, b)}
