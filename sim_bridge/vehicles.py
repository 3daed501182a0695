"""Multirotor vehicle model for the simulator: velocity tracking with a first-order lag, an
acceleration limit, a yaw-rate limit and odometry drift. Pure functions of (state, command, dt).

`step` advances one vehicle; `step_fleet` advances a whole swarm held in arrays with the same equations
(the in-process runner's hot loop), and `step` is that function applied to one row."""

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


def initial_state(position_world_m, yaw_rad: float = 0.0, origin_world_m=None) -> VehicleState:
    """A vehicle at rest whose local frame has its origin at its start point (as real autopilots do),
    or at `origin_world_m` (e.g. the take-off point on the ground below an airborne start)."""
    p = np.asarray(position_world_m, dtype=float).copy()
    origin = p.copy() if origin_world_m is None else np.asarray(origin_world_m, dtype=float).copy()
    return VehicleState(p, np.zeros(3), float(yaw_rad), origin, np.zeros(3))


def wrap_angle(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True, eq=False)
class FleetState:
    """True states of N vehicles as arrays: row i is vehicle i (fields as in `VehicleState`)."""

    positions_world_m: np.ndarray    # (N, 3)
    velocities_world_m_s: np.ndarray  # (N, 3)
    yaws_rad: np.ndarray             # (N,)
    origins_world_m: np.ndarray      # (N, 3)
    drifts_m: np.ndarray             # (N, 3)

    @classmethod
    def of(cls, states: list[VehicleState]) -> FleetState:
        return cls(*(np.array([getattr(v, name) for v in states], dtype=float) for name in (
            "position_world_m", "velocity_world_m_s", "yaw_rad", "origin_world_m", "drift_m")))

    def local_positions_enu_m(self) -> np.ndarray:
        return self.positions_world_m - self.origins_world_m - self.drifts_m

    def vehicle(self, i: int) -> VehicleState:
        return VehicleState(self.positions_world_m[i].copy(), self.velocities_world_m_s[i].copy(),
                            float(self.yaws_rad[i]), self.origins_world_m[i].copy(), self.drifts_m[i].copy())


def step_fleet(state: FleetState, velocity_cmds_enu_m_s, yaw_cmds_rad, dt_s: float, params: VehicleParams,
               rng: np.random.Generator | None = None) -> FleetState:
    """`step` for every vehicle at once; a NaN yaw command (or a non-finite velocity command, replaced
    by zero) is handled per row as `step` handles None."""
    v_cmd = np.array(velocity_cmds_enu_m_s, dtype=float).reshape(-1, 3)
    v_cmd[~np.all(np.isfinite(v_cmd), axis=1)] = 0.0
    accel = (v_cmd - state.velocities_world_m_s) / max(params.time_constant_s, dt_s)
    norm = np.linalg.norm(accel, axis=1, keepdims=True)
    accel = accel * np.minimum(1.0, params.max_accel_m_s2 / np.maximum(norm, 1e-300))
    velocities = state.velocities_world_m_s + accel * dt_s
    positions = state.positions_world_m + 0.5 * (state.velocities_world_m_s + velocities) * dt_s
    yaw_cmd = np.asarray(yaw_cmds_rad, dtype=float).reshape(-1)
    max_turn = params.max_yaw_rate_rad_s * dt_s
    turn = np.clip(wrap_angle(np.where(np.isfinite(yaw_cmd), yaw_cmd, state.yaws_rad) - state.yaws_rad),
                   -max_turn, max_turn)
    yaws = np.where(np.isfinite(yaw_cmd), wrap_angle(state.yaws_rad + turn), state.yaws_rad)
    drifts = state.drifts_m
    if params.drift_std_m_per_sqrt_s > 0 and rng is not None:
        noise = rng.normal(0.0, params.drift_std_m_per_sqrt_s * np.sqrt(dt_s), drifts.shape)
        drifts = drifts + noise * np.array([1, 1, 0])
    return FleetState(positions, velocities, yaws, state.origins_world_m, drifts)


def step(state: VehicleState, velocity_cmd_enu_m_s, yaw_cmd_rad: float | None, dt_s: float,
         params: VehicleParams, rng: np.random.Generator | None = None) -> VehicleState:
    """Advance one step: v̇ = (v_cmd − v)/τ with ‖v̇‖ ≤ a_max; yaw turns towards the command at the
    rate limit. Local-frame velocity equals world velocity (the local ENU axes are the world's)."""
    yaw_cmd = np.nan if yaw_cmd_rad is None else yaw_cmd_rad
    return step_fleet(FleetState.of([state]), velocity_cmd_enu_m_s, [yaw_cmd], dt_s, params, rng).vehicle(0)
