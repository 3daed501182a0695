"""Measurement conversion (pacnav_onboard/core/tracking/measurement.py, docs/design.md §3): detections
from body FLU into local ENU with the observer's pose, against rotation matrices and NumPy's
eigendecomposition. The reference also serves tests/test_compiled.py."""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.messages import DetectionFrame
from pacnav_onboard.core.tracking import measurement


def rotation(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def reference_to_local_enu(z_flu, cov_flu, ids, p_x, p_y, p_z, yaw, max_range_m, max_var, min_var):
    """Each detection in turn: dropped for a non-finite position, an unusable covariance (non-finite,
    asymmetric beyond rounding, not positive semi-definite, or an eigenvalue above `max_var`) or a range
    beyond `max_range_m`; else x' = R x + p and C' = R V max(Λ, min_var) Vᵀ Rᵀ."""
    Rz, p = rotation(yaw), np.array([p_x, p_y, p_z])
    z_out, R_out, ids_out, rejected = [], [], [], [0, 0, 0]
    for z, C, i in zip(z_flu, cov_flu, ids):
        if not np.all(np.isfinite(z)):
            rejected[0] += 1
            continue
        if not np.all(np.isfinite(C)) or np.abs(C - C.T).max() > 1e-6 * np.abs(C).max() + 1e-12:
            rejected[1] += 1
            continue
        w, V = np.linalg.eigh(0.5 * (C + C.T))
        if w[0] < -1e-9 * max(w[2], 0.0) - 1e-15 or w[2] > max_var:
            rejected[1] += 1
            continue
        if np.linalg.norm(z) > max_range_m:
            rejected[2] += 1
            continue
        z_out.append(Rz @ z + p)
        R_out.append(Rz @ (V * np.maximum(w, min_var)) @ V.T @ Rz.T)
        ids_out.append(i)
    return (np.reshape(z_out, (-1, 3)), np.reshape(R_out, (-1, 3, 3)), np.array(ids_out, dtype=np.int64),
            tuple(rejected))


def test_detections_are_rotated_by_yaw_and_moved_by_position():
    rng = np.random.default_rng(3)
    z = rng.normal(0.0, 5.0, (6, 3))
    a = rng.normal(0.0, 0.1, (6, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2) + 0.01 * np.eye(3)
    args = (z, cov, np.arange(6), 3.0, -4.0, 1.5, 2.1, 50.0, 2500.0, 0.05**2)
    got, ref = measurement.to_local_enu(*args), reference_to_local_enu(*args)
    for a_, b_ in zip(got[:3], ref[:3]):
        np.testing.assert_allclose(a_, b_, rtol=1e-12, atol=1e-12)
    assert got[3] == ref[3] == (0, 0, 0)
    assert np.all(got[1] == np.swapaxes(got[1], 1, 2))


def test_each_bad_detection_is_dropped_for_its_reason_and_spread_is_floored():
    good = np.eye(3) * 0.01
    z = [[1.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 2.0, 0.0], [60.0, 0.0, 0.0], [0.0, 1.0, 0.0],
         [2.0, 0.0, 0.0]]
    cov = [good, good, -good, np.diag([0.01, 0.01, 3000.0]), good, np.diag([1e-8, 0.01, 0.01]),
           good + [[0, 0.01, 0], [0, 0, 0], [0, 0, 0]]]
    args = (np.array(z), np.array(cov), np.arange(7), 0.0, 0.0, 0.0, 0.0, 50.0, 2500.0, 0.05**2)
    z_enu, R_enu, ids, rejected = measurement.to_local_enu(*args)
    assert rejected == reference_to_local_enu(*args)[3] == (1, 3, 1)
    assert ids.tolist() == [0, 5]
    np.testing.assert_allclose(R_enu[1], np.diag([0.05**2, 0.01, 0.01]), rtol=1e-12)   # floored along x only


def test_pose_and_frame_checks():
    assert measurement.as_pose([1, 2, 3], 0.5) == (1.0, 2.0, 3.0, 0.5)
    for position, yaw in [([np.nan, 0, 0], 0.0), ([0, 0], 0.0), ([2e9, 0, 0], 0.0), ([0, 0, 0], math.inf),
                          ("abc", 0.0)]:
        assert measurement.as_pose(position, yaw) is None
    frame = DetectionFrame.isotropic(1.0, [[1.0, 2.0, 3.0]], 0.1)
    assert measurement.as_arrays(frame)[0] is frame.positions_flu_m
    assert measurement.as_arrays(object()) is None
    assert math.isnan(measurement.as_float("x")) and measurement.as_float("2.5") == 2.5
