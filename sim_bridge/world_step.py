"""One tick of the simulated world, shared by the lock-step runner (`runner.run_episode`) and the
real-time SITL world (`sitl_swarm.SwarmWorld`): the sensors that are due fire on the true fleet
(detections, scans), then the fleet's dynamics advance under the commands of the tick.

Each sensor keeps its own rate on the world clock (`sensors.SensorClock`); the random streams are the
run's (detections, LiDAR, odometry), so both worlds draw the same noise from the same seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pacnav_onboard.core.messages import DetectionFrame, Scan

from . import sensors
from .scenario import DynamicsSpec, Scenario
from .vehicles import FleetState, step_fleet
from .world import World


@dataclass(frozen=True, eq=False)
class SensorOutput:
    """What the sensors produced this tick: one frame / scan per drone, or None when not due."""

    frames: list[DetectionFrame] | None = None
    scans: list[Scan] | None = None


class WorldStep:
    """The world's sensors and dynamics for one run (stateful only in the sensors' clocks and the
    random generators it is given)."""

    def __init__(self, scenario: Scenario, world: World, params: DynamicsSpec, *,
                 detect_rng: np.random.Generator, lidar_rng: np.random.Generator,
                 odometry_rng: np.random.Generator) -> None:
        self.params = params
        self._forest = world.forest
        self._detections, self._lidar = scenario.sensors.detections, scenario.sensors.lidar
        self._body_radius_m = scenario.swarm.body_radius_m
        self._detection_clock = sensors.SensorClock(self._detections.rate_hz)
        self._lidar_clock = sensors.SensorClock(self._lidar.rate_hz)
        self._detect_rng, self._lidar_rng, self._odometry_rng = detect_rng, lidar_rng, odometry_rng

    def sense(self, fleet: FleetState, t_s: float, stamp_s: float) -> SensorOutput:
        """The sensors due at world time `t_s` on the true `fleet`, their outputs stamped `stamp_s`."""
        positions, yaws = fleet.positions_world_m, fleet.yaws_rad
        frames = scans = None
        if self._detection_clock.due(t_s):
            frames = sensors.detect(self._forest, positions, yaws, self._detections, stamp_s, self._detect_rng)
        if self._lidar_clock.due(t_s):
            scans = sensors.scan(self._forest, positions, yaws, self._body_radius_m, self._lidar, stamp_s,
                                 self._lidar_rng)
        return SensorOutput(frames, scans)

    def advance(self, fleet: FleetState, commands, yaw_commands, dt_s: float, substeps: int = 1) -> FleetState:
        """The fleet `dt_s` later under constant commands (local ENU velocities, headings; NaN: keep),
        integrated in `substeps` equal steps."""
        for _ in range(substeps):
            fleet = step_fleet(fleet, commands, yaw_commands, dt_s / substeps, self.params, self._odometry_rng)
        return fleet
