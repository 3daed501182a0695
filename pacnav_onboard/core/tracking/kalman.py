"""Kalman prediction and update of every track at once (docs/design.md §5).

The state is x, y, z, vx, vy, vz in local ENU with a constant-velocity model and discrete white-noise
acceleration (filterpy's `Q_discrete_white_noise`); detections measure the position, H = [I 0].
`predict` and `update` are filterpy's `KalmanFilter.predict` and `.update` equations (Joseph form),
written as loops over the tracks and compiled: filterpy filters one target per object, and its per-call
overhead (≈ 6 µs predict, 20 µs update) times every neighbour of every drone is what made the swarm
tracker too slow for the 20 Hz loop and the Monte Carlo simulator; so did NumPy's per-call overhead on
stacks of a few 3×3 and 6×6 matrices. tests/test_tracking_kalman.py checks them against
`filterpy.kalman.KalmanFilter` track by track.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.common import Q_discrete_white_noise

from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.tracking.linalg import cholesky, sandwich, whiten


def constant_velocity_model(dt: float, accel_var: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition F = [[I, dt I], [0, I]] and discrete white-noise-acceleration Q (variance `accel_var`,
    m²/s⁴) for a step of `dt` seconds. A negative `dt` predicts backwards; Q = G Gᵀ σ² with
    G = [dt²/2, dt] stays positive semi-definite."""
    F = np.eye(6)
    F[:3, 3:] = np.eye(3) * dt
    Q = Q_discrete_white_noise(2, dt=dt, var=accel_var, block_size=3, order_by_dim=False)
    return np.ascontiguousarray(F), np.ascontiguousarray(Q)


@kernel
def innovation(x, P, z, R):
    """The innovation ν = z − H x of detection z (covariance R) against a track (x, P), and its covariance
    S = H P Hᵀ + R for H = [I 0], as tuples: ν, and S's lower triangle as `linalg.cholesky` takes it. P is
    symmetrised: the sandwich products leave it asymmetric by rounding, and the gate and the update must
    factorise one and the same S. Only the position entries of x and P are read, so a detection's
    position and covariance stand for the track it would start."""
    nu = (z[0] - x[0], z[1] - x[1], z[2] - x[2])
    S = (P[0, 0] + R[0, 0],
         0.5 * (P[1, 0] + P[0, 1]) + R[1, 0], P[1, 1] + R[1, 1],
         0.5 * (P[2, 0] + P[0, 2]) + R[2, 0], 0.5 * (P[2, 1] + P[1, 2]) + R[2, 1], P[2, 2] + R[2, 2])
    return nu, S


@kernel
def predict(x, P, dt, Q):
    """Kalman predict of n tracks sharing one step of `dt`: x (n, 6), P (n, 6, 6), Q (6, 6) of
    `constant_velocity_model`. Returns F x and F P Fᵀ + Q for its F = [[I, dt I], [0, I]], in closed form:
    F adds dt times the velocity rows to the position rows, Fᵀ the columns likewise. Those are the sums a
    6×6 product with F forms, in the same order (its other terms are exact zeros), at a fifth of its
    cost: the tracker predicts every track at every frame, and a drone in a large swarm tracks dozens."""
    n = x.shape[0]
    x_out = np.empty((n, 6))
    P_out = np.empty((n, 6, 6))
    FP = np.empty((6, 6))
    for k in range(n):
        for i in range(3):
            x_out[k, i] = x[k, i] + dt * x[k, 3 + i]
            x_out[k, 3 + i] = x[k, 3 + i]
        for i in range(6):
            for j in range(6):
                FP[i, j] = P[k, i, j] + dt * P[k, 3 + i, j] if i < 3 else P[k, i, j]
        for i in range(6):
            for j in range(6):
                P_out[k, i, j] = (FP[i, j] + FP[i, 3 + j] * dt if j < 3 else FP[i, j]) + Q[i, j]
    return x_out, P_out


@kernel
def update(x, P, z, R):
    """Kalman update of n tracks with position measurements H = [I 0]: x (n, 6), P (n, 6, 6), z (n, 3),
    R (n, 3, 3). Returns the posterior x and the Joseph-form P = (I-KH) P (I-KH)ᵀ + K R Kᵀ.
    Multiplying by H = [I 0] only selects (filterpy's products with its zeros and ones are exact), so H
    appears as index ranges. S⁻¹ comes from the Cholesky factor of S as L⁻ᵀ L⁻¹; a track whose S is not
    positive definite gets a NaN posterior, which maintenance deletes."""
    n = x.shape[0]
    x_out = x.copy()
    P_out = np.empty((n, 6, 6))
    S_inv = np.empty((3, 3))
    K = np.empty((6, 3))
    I_KH = np.empty((6, 6))
    scratch = np.empty((6, 6))
    for k in range(n):
        y, S = innovation(x[k], P[k], z[k], R[k])                 # y = z - H x, S = H P Hᵀ + R
        L = cholesky(*S)
        inv_L = (whiten(L, 1.0, 0.0, 0.0), whiten(L, 0.0, 1.0, 0.0), whiten(L, 0.0, 0.0, 1.0))  # by column
        for i in range(3):                                     # S⁻¹ = L⁻ᵀ L⁻¹
            for j in range(3):
                S_inv[i, j] = inv_L[i][0] * inv_L[j][0] + inv_L[i][1] * inv_L[j][1] + inv_L[i][2] * inv_L[j][2]
        for i in range(6):                                     # K = P Hᵀ S⁻¹
            for j in range(3):
                K[i, j] = P[k, i, 0] * S_inv[0, j] + P[k, i, 1] * S_inv[1, j] + P[k, i, 2] * S_inv[2, j]
        for i in range(6):
            x_out[k, i] += K[i, 0] * y[0] + K[i, 1] * y[1] + K[i, 2] * y[2]
            for j in range(6):
                I_KH[i, j] = (1.0 if i == j else 0.0) - (K[i, j] if j < 3 else 0.0)
        sandwich(I_KH, P[k], P_out[k], scratch)
        sandwich(K, R[k], P_out[k], scratch, True)
    return x_out, P_out


@kernel
def predict_positions(x, P, rows, dt, accel_var):
    """The position block of `predict` by `dt` for the tracks at `rows`, in closed form: positions and
    velocities (m, 3) and position covariances (m, 3, 3) — the position rows of F x and F P Fᵀ + Q for
    F = [[I, dt I], [0, I]] and the white-acceleration Q (its position block is dt⁴/4 σ² I), the
    covariance symmetrised — and whether each is finite. For the confirmed tracks the planner reads
    between frames: it touches no filter and, at 3 of the 6 rows, costs less than the full product."""
    m = rows.shape[0]
    position = np.empty((m, 3))
    velocity = np.empty((m, 3))
    covariance = np.empty((m, 3, 3))
    finite = np.ones(m, dtype=np.bool_)
    q = 0.25 * accel_var * dt**4
    for r in range(m):
        k = rows[r]
        for i in range(3):
            position[r, i] = x[k, i] + x[k, 3 + i] * dt
            velocity[r, i] = x[k, 3 + i]
            finite[r] = finite[r] and math.isfinite(position[r, i])
            for j in range(3):
                covariance[r, i, j] = (P[k, i, j] + dt * (P[k, i, 3 + j] + P[k, 3 + i, j])
                                       + dt * dt * P[k, 3 + i, 3 + j] + (q if i == j else 0.0))
        for i in range(3):
            for j in range(3):
                finite[r] = finite[r] and math.isfinite(covariance[r, i, j])
                if j > i:
                    symmetric = 0.5 * (covariance[r, i, j] + covariance[r, j, i])
                    covariance[r, i, j] = covariance[r, j, i] = symmetric
    return position, velocity, covariance, finite
