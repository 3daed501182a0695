"""The tracker's Kalman component (pacnav_onboard/core/tracking/kalman.py, docs/design.md §5) against
filterpy's `KalmanFilter`, one filter per track, and the constant-velocity model written from its
definition. The references here also serve tests/test_compiled.py."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from pacnav_onboard.core.tracking import kalman

H_POSITION = np.hstack([np.eye(3), np.zeros((3, 3))])


def random_spd(rng, n, dim, scale):
    a = rng.normal(0.0, 1.0, (n, dim, dim))
    return scale * (a @ np.swapaxes(a, 1, 2) / dim + 0.1 * np.eye(dim))


def filterpy_kf(x, P, R=None):
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.x, kf.P, kf.H = x.reshape(6, 1).copy(), P.copy(), H_POSITION.copy()
    if R is not None:
        kf.R = R.copy()
    return kf


def reference_model(dt, accel_var):
    """F and Q of a constant-velocity state [p, v] per axis driven by white acceleration held over the
    step: p += v dt + a dt²/2, v += a dt, so Q = G Gᵀ σ² with G = [dt²/2, dt] on each axis."""
    F = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    G = np.vstack([0.5 * dt**2 * np.eye(3), dt * np.eye(3)])
    return F, G @ G.T * accel_var


def reference_predict(x, P, F, Q):
    """filterpy's predict, track by track."""
    x_out, P_out = np.empty_like(x), np.empty_like(P)
    for k in range(len(x)):
        kf = filterpy_kf(x[k], P[k])
        kf.predict(F=F, Q=Q)
        x_out[k], P_out[k] = kf.x[:, 0], kf.P
    return x_out, P_out


def reference_update(x, P, z, R):
    """filterpy's update, track by track; NaN where S is not positive definite (filterpy would invert it)."""
    x_out, P_out = np.empty_like(x), np.empty_like(P)
    for k in range(len(x)):
        S = P[k, :3, :3] + R[k]
        if not np.all(np.isfinite(S)) or np.linalg.eigvalsh(0.5 * (S + S.T))[0] <= 0.0:
            x_out[k], P_out[k] = np.nan, np.nan
            continue
        kf = filterpy_kf(x[k], P[k])
        kf.update(z[k], R=R[k])
        x_out[k], P_out[k] = kf.x[:, 0], kf.P
    return x_out, P_out


def reference_predict_positions(x, P, rows, dt, accel_var):
    """The position block of filterpy's predict with the reference model, for the tracks at `rows`."""
    F, Q = reference_model(dt, accel_var)
    x_pred, P_pred = reference_predict(x[rows], P[rows], F, Q)
    finite = np.isfinite(x_pred[:, :3]).all(axis=1) & np.isfinite(P_pred[:, :3, :3]).all(axis=(1, 2))
    return x_pred[:, :3], x[rows, 3:], P_pred[:, :3, :3], finite


@pytest.mark.parametrize("dt", [0.05, -0.3, 1.7, 0.0])
def test_model_is_the_constant_velocity_white_acceleration_model(dt):
    F, Q = kalman.constant_velocity_model(dt, 2.25)
    F_ref, Q_ref = reference_model(dt, 2.25)
    np.testing.assert_allclose(F, F_ref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(Q, Q_ref, rtol=1e-14, atol=1e-300)
    assert F.flags.c_contiguous and Q.flags.c_contiguous


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batched_predict_equals_filterpy_for_every_track(seed):
    rng = np.random.default_rng(seed)
    n = 7
    accel_var = rng.uniform(0.5, 3.0) ** 2
    x = rng.normal(0.0, 10.0, (n, 6))
    P = random_spd(rng, n, 6, 0.5)
    for dt in rng.uniform(-0.6, 1.2, 3):   # backwards included
        F, Q = kalman.constant_velocity_model(dt, accel_var)
        x_pred, P_pred = kalman.predict(x, P, dt, Q)
        x_ref, P_ref = reference_predict(x, P, F, Q)
        np.testing.assert_allclose(x_pred, x_ref, rtol=1e-12, atol=1e-10)
        np.testing.assert_allclose(P_pred, P_ref, rtol=1e-12, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batched_update_equals_filterpy_for_every_track(seed):
    rng = np.random.default_rng(seed)
    n = 9
    x = rng.normal(0.0, 10.0, (n, 6))
    P = random_spd(rng, n, 6, rng.uniform(0.01, 2.0))
    z = x[:, :3] + rng.normal(0.0, 1.0, (n, 3))
    R = random_spd(rng, n, 3, rng.uniform(0.001, 1.0))
    x_post, P_post = kalman.update(x, P, z, R)
    x_ref, P_ref = reference_update(x, P, z, R)
    np.testing.assert_allclose(x_post, x_ref, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(P_post, P_ref, rtol=1e-10, atol=1e-12)


def test_update_of_a_track_whose_innovation_covariance_is_singular_is_nan():
    x, P = np.zeros((2, 6)), np.stack([np.eye(6), np.zeros((6, 6))])
    x_post, P_post = kalman.update(x, P, np.ones((2, 3)), np.zeros((2, 3, 3)))
    assert np.all(np.isfinite(x_post[0])) and np.all(np.isnan(x_post[1])) and np.all(np.isnan(P_post[1]))


def test_innovation_is_z_minus_hx_and_hpht_plus_r():
    rng = np.random.default_rng(5)
    x, P = rng.normal(0, 3, 6), random_spd(rng, 1, 6, 1.0)[0]
    P[0, 1] += 1e-3   # as the products leave it: slightly asymmetric
    z, R = rng.normal(0, 3, 3), random_spd(rng, 1, 3, 0.1)[0]
    nu, S = kalman.innovation(x, P, z, R)
    S_ref = H_POSITION @ (0.5 * (P + P.T)) @ H_POSITION.T + R
    np.testing.assert_allclose(nu, z - H_POSITION @ x, rtol=0, atol=1e-15)
    np.testing.assert_allclose(S, S_ref[np.tril_indices(3)], rtol=1e-15)


@pytest.mark.parametrize("dt", [0.37, -0.8, 0.0])
def test_predict_positions_is_the_position_block_of_filterpys_predict(dt):
    rng = np.random.default_rng(8)
    x, P = rng.normal(0.0, 5.0, (6, 6)), random_spd(rng, 6, 6, 0.3)
    x[4, 2] = np.nan
    rows = np.array([0, 2, 4, 5])
    got = kalman.predict_positions(x, P, rows, dt, 1.3)
    ref = reference_predict_positions(x, P, rows, dt, 1.3)
    assert got[3].tolist() == ref[3].tolist() == [True, True, False, True]
    for a, b in zip(got[:3], ref[:3]):
        np.testing.assert_allclose(a[ref[3]], b[ref[3]], rtol=1e-12, atol=1e-12)
    assert np.all(got[2] == np.swapaxes(got[2], 1, 2))
