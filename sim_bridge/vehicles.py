"""Multirotor vehicle model for the simulator: velocity tracking with a first-order lag, an
acceleration limit, a yaw-rate limit and odometry drift. Pure functions of (state, command, dt)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VehicleParams:
    time_constant_s: float = 0.3
    max_accel_m_s2: float = 3.0
    max_yaw_rate_rad_s: float = 1.5
    body_radius_m: float = 0.25
    drift_std_m_per_sqrt_s: float = 0.0  # random walk of the odometry origin (GNSS-denied estimators drift)


@dataclass(frozen=True, eq=False)
class VehicleState:
    """True state in the world ENU frame, and the odometry's offset (local = world - origin - drift)."""

    position_world_m: np.ndarray
    velocity_world_m_s: np.ndarray
    yaw_rad: float
    origin_world_m: np.ndarray
    drift_m: np.ndarray

    def local_position_enu_m(self) -> np.ndarray:
        return self.position_world_m - self.origin_world_m - self.drift_m


def initial_state(position_world_m, yaw_rad: float = 0.0) -> VehicleState:
    """A vehicle at rest whose local frame has its origin at its start point (as real autopilots do)."""
    p = np.asarray(position_world_m, dtype=float).copy()
    return VehicleState(p, np.zeros(3), float(yaw_rad), p.copy(), np.zeros(3))


def wrap_angle(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


def step(state: VehicleState, velocity_cmd_enu_m_s, yaw_cmd_rad: float | None, dt_s: float,
         params: VehicleParams, rng: np.random.Generator | None = None) -> VehicleState:
    """Advance one step: v̇ = (v_cmd − v)/τ with ‖v̇‖ ≤ a_max; yaw turns towards the command at the
    rate limit. Local-frame velocity equals world velocity (the local ENU axes are the world's)."""
    v_cmd = np.asarray(velocity_cmd_enu_m_s, dtype=float)
    if not np.all(np.isfinite(v_cmd)):
        v_cmd = np.zeros(3)
    accel = (v_cmd - state.velocity_world_m_s) / max(params.time_constant_s, dt_s)
    norm = float(np.linalg.norm(accel))
    if norm > params.max_accel_m_s2:
        accel *= params.max_accel_m_s2 / norm
    velocity = state.velocity_world_m_s + accel * dt_s
    position = state.position_world_m + 0.5 * (state.velocity_world_m_s + velocity) * dt_s
    yaw = state.yaw_rad
    if yaw_cmd_rad is not None and np.isfinite(yaw_cmd_rad):
        err = wrap_angle(yaw_cmd_rad - yaw)
        max_turn = params.max_yaw_rate_rad_s * dt_s
        yaw = wrap_angle(yaw + float(np.clip(err, -max_turn, max_turn)))
    drift = state.drift_m
    if params.drift_std_m_per_sqrt_s > 0 and rng is not None:
        drift = drift + rng.normal(0.0, params.drift_std_m_per_sqrt_s * np.sqrt(dt_s), 3) * np.array([1, 1, 0])
    return VehicleState(position, velocity, yaw, state.origin_world_m, drift)
