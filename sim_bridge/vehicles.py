"""Multirotor vehicle model for the simulator: velocity tracking with a first-order lag, an
acceleration limit, a yaw-rate limit and odometry drift. Pure functions of (state, command, dt).

`step` advances one vehicle; `step_fleet` advances a whole swarm held in arrays with the same equations
(the in-process runner's hot loop), and `step` is that function applied to one row."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pacnav_onboard.core.angles import wrap_angle
from pacnav_onboard.core.compiled import kernel

from .scenario import DynamicsSpec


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


def step_fleet(state: FleetState, velocity_cmds_enu_m_s, yaw_cmds_rad, dt_s: float, params: DynamicsSpec,
               rng: np.random.Generator | None = None) -> FleetState:
    """`step` for every vehicle at once; a NaN yaw command (or a non-finite velocity command, replaced
    by zero) is handled per row as `step` handles None."""
    v_cmd = np.array(velocity_cmds_enu_m_s, dtype=float).reshape(-1, 3)
    yaw_cmd = np.array(yaw_cmds_rad, dtype=float).reshape(-1)
    positions, velocities, yaws = _step_dynamics(
        state.positions_world_m, state.velocities_world_m_s, state.yaws_rad, v_cmd, yaw_cmd, float(dt_s),
        float(params.time_constant_s), float(params.max_accel_m_s2), float(params.max_yaw_rate_rad_s * dt_s))
    drifts = state.drifts_m
    if params.drift_std_m_per_sqrt_s > 0 and rng is not None:
        noise = rng.normal(0.0, params.drift_std_m_per_sqrt_s * np.sqrt(dt_s), drifts.shape)
        drifts = drifts + noise * np.array([1, 1, 0])
    return FleetState(positions, velocities, yaws, state.origins_world_m, drifts)


@kernel
def _step_dynamics(positions, velocities, yaws, v_cmd, yaw_cmd, dt_s, time_constant_s, max_accel_m_s2, max_turn_rad):
    """Per vehicle: v̇ = (v_cmd − v)/τ capped at a_max, trapezoidal position update, yaw turned towards
    its command by at most `max_turn_rad` (a NaN command keeps the heading). Compiled: the runner calls
    it every tick, and a handful of rows made it a chain of NumPy calls."""
    n = positions.shape[0]
    new_positions, new_velocities, new_yaws = np.empty((n, 3)), np.empty((n, 3)), yaws.copy()
    lag = max(time_constant_s, dt_s)
    accel = np.empty(3)
    for i in range(n):
        finite = math.isfinite(v_cmd[i, 0]) and math.isfinite(v_cmd[i, 1]) and math.isfinite(v_cmd[i, 2])
        for d in range(3):
            accel[d] = ((v_cmd[i, d] if finite else 0.0) - velocities[i, d]) / lag
        norm = math.sqrt(accel[0] * accel[0] + accel[1] * accel[1] + accel[2] * accel[2])
        scale = min(1.0, max_accel_m_s2 / max(norm, 1e-300))
        for d in range(3):
            new_velocities[i, d] = velocities[i, d] + accel[d] * scale * dt_s
            new_positions[i, d] = positions[i, d] + 0.5 * (velocities[i, d] + new_velocities[i, d]) * dt_s
        if math.isfinite(yaw_cmd[i]):
            turn = min(max(wrap_angle(yaw_cmd[i] - yaws[i]), -max_turn_rad), max_turn_rad)
            new_yaws[i] = wrap_angle(yaws[i] + turn)
    return new_positions, new_velocities, new_yaws


def step(state: VehicleState, velocity_cmd_enu_m_s, yaw_cmd_rad: float | None, dt_s: float,
         params: DynamicsSpec, rng: np.random.Generator | None = None) -> VehicleState:
    """Advance one step: v̇ = (v_cmd − v)/τ with ‖v̇‖ ≤ a_max; yaw turns towards the command at the
    rate limit. Local-frame velocity equals world velocity (the local ENU axes are the world's)."""
    yaw_cmd = np.nan if yaw_cmd_rad is None else yaw_cmd_rad
    return step_fleet(FleetState.of([state]), velocity_cmd_enu_m_s, [yaw_cmd], dt_s, params, rng).vehicle(0)
