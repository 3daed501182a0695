"""Measurement conversion: a detection frame checked and moved from the observer's body FLU frame into
the local ENU frame with the observer's pose at the frame's time (docs/design.md §3, §5).

Nothing in a frame can raise: a frame whose time, observer pose or arrays are unusable is refused
whole, and each detection with a non-finite position, an unusable covariance or a position beyond the
sensor's range is dropped; each is counted by its reason.
"""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.messages import DetectionFrame
from pacnav_onboard.core.tracking.linalg import positive_definite, sandwich

#: Reasons a detection (or a whole frame) is rejected; each is counted as ``rejected_<reason>``.
REJECT_REASONS = ("time", "pose", "shape", "stale_frame", "nonfinite", "covariance", "range")

#: The reasons that reject single detections, in the order `to_local_enu` counts them.
DETECTION_REASONS = REJECT_REASONS[4:]

#: Observer positions beyond this magnitude are treated as a broken pose, not as a place: no local
#: autopilot frame spans a million kilometres, and the bound keeps every sum below float overflow.
MAX_ABS_POSITION_M = 1e9


def as_float(value) -> float:
    """`value` as a float, NaN when it is none."""
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        return math.nan


def as_pose(position, yaw):
    """The observer pose as four floats (x, y, z in local ENU, m; yaw, rad), or None when unusable: not
    three positions within `MAX_ABS_POSITION_M` (a NaN fails the comparison too) or a non-finite yaw."""
    try:
        p_x, p_y, p_z = np.asarray(position, dtype=float).reshape(3).tolist()
        yaw = float(yaw)
    except (TypeError, ValueError, OverflowError):
        return None
    if abs(p_x) <= MAX_ABS_POSITION_M and abs(p_y) <= MAX_ABS_POSITION_M and abs(p_z) <= MAX_ABS_POSITION_M \
            and math.isfinite(yaw):
        return p_x, p_y, p_z, yaw
    return None


def as_arrays(frame):
    """The frame's arrays (positions, covariances, identities) as a DetectionFrame holds them
    (C-contiguous float64 and int64 of the shapes it promises, read-only), or None. A DetectionFrame
    checked them on construction; a frame built by other means (duck-typed) is checked by building one
    from it."""
    if type(frame) is not DetectionFrame:
        try:
            frame = DetectionFrame(frame.t_s, frame.positions_flu_m, frame.covariances_m2, frame.identities)
        except (TypeError, ValueError, OverflowError, AttributeError):
            return None
    return frame.positions_flu_m, frame.covariances_m2, frame.identities


@kernel
def to_local_enu(z_flu, cov_flu, ids, p_x, p_y, p_z, yaw, max_range_m, max_var, min_var):
    """The accepted detections moved into the local ENU frame with the observer's pose (position p,
    yaw: x' = R(yaw) x + p, C' = R(yaw) C R(yaw)ᵀ) — positions (k, 3), floored covariances (k, 3, 3)
    and identities (k,), in frame order — and how many were rejected for each of `DETECTION_REASONS`: a
    non-finite position, an unusable covariance, a position beyond `max_range_m`.

    A covariance is usable when it is finite, symmetric to rounding, positive semi-definite, and no
    wider than the sensor range (`max_var`: a wider one carries no information and would only swamp
    the sums). Its spread is floored in every direction (eigenvalues at `min_var`): an over-confident
    sensor, or a zero covariance, must not make the filter trust one detection absolutely, nor make S
    singular."""
    n = z_flu.shape[0]
    z_enu = np.empty((n, 3))
    r_enu = np.empty((n, 3, 3))
    ids_enu = np.empty(n, dtype=np.int64)
    accepted, nonfinite, unusable, out_of_range = 0, 0, 0, 0
    c, s = math.cos(yaw), math.sin(yaw)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    C = np.empty((3, 3))
    scratch = np.empty((3, 3))
    for k in range(n):
        z0, z1, z2 = z_flu[k, 0], z_flu[k, 1], z_flu[k, 2]
        if not (math.isfinite(z0) and math.isfinite(z1) and math.isfinite(z2)):
            nonfinite += 1
            continue
        cov = cov_flu[k]
        scale, asymmetry, finite = 0.0, 0.0, True
        for i in range(3):
            for j in range(3):
                finite = finite and math.isfinite(cov[i, j])
                scale = max(scale, abs(cov[i, j]))
                asymmetry = max(asymmetry, abs(cov[i, j] - cov[j, i]))
                C[i, j] = 0.5 * (cov[i, j] + cov[j, i])
        if not finite or asymmetry > 1e-6 * scale + 1e-12:
            unusable += 1
            continue
        # C − min_var·I positive definite: every eigenvalue is above the floor (so C is PSD and the
        # floor changes nothing), and λmax ≤ tr C. Only otherwise is the eigendecomposition needed.
        above_floor = positive_definite(C[0, 0] - min_var, C[1, 0], C[1, 1] - min_var, C[2, 0], C[2, 1],
                                        C[2, 2] - min_var)
        if not (above_floor and C[0, 0] + C[1, 1] + C[2, 2] <= max_var):
            w, v = np.linalg.eigh(C)
            if not (np.isfinite(w).all() and w[0] >= -1e-9 * max(w[2], 0.0) - 1e-15 and w[2] <= max_var):
                unusable += 1
                continue
            sandwich(v, np.diag(np.maximum(w, min_var)), C, scratch)      # C floored: V max(Λ, min_var) Vᵀ
        if math.sqrt(z0 * z0 + z1 * z1 + z2 * z2) > max_range_m:
            out_of_range += 1
            continue
        z_enu[accepted, 0] = c * z0 - s * z1 + p_x
        z_enu[accepted, 1] = s * z0 + c * z1 + p_y
        z_enu[accepted, 2] = z2 + p_z
        r = r_enu[accepted]
        sandwich(rotation, C, r, scratch)
        for i in range(3):
            for j in range(i):
                r[i, j] = r[j, i] = 0.5 * (r[i, j] + r[j, i])
        ids_enu[accepted] = ids[k]
        accepted += 1
    return z_enu[:accepted], r_enu[:accepted], ids_enu[:accepted], (nonfinite, unusable, out_of_range)
