"""The simulation scenario file (docs/design.md §7): one TOML document describing the world, the swarm, the
sensors, the dynamics, the run and the controller. Every key is declared here once with its default,
unit and bounds, by the same mechanism as the onboard config, so unknown keys and bad values are errors
that name their key path. `python -m sim_bridge.scenario` prints the commented reference document that
`config/scenarios/README.md` embeds.

Frames: all positions here are in the world frame (ENU, metres, origin at the arena's south-west corner).
Each drone's local frame has its origin on the ground below its start point (docs/design.md §6).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping

from pacnav_onboard.config.settings import OnboardConfig, PlannerSettings
from pacnav_onboard.config.schema import (
    SettingsError, from_mapping, param, read_toml, render_toml, replace_from_mapping, section,
)
from pacnav_onboard.core.planning.navigators import NAVIGATORS

CONTROLLERS = tuple(NAVIGATORS)
ControllerName = Literal[CONTROLLERS]  # type: ignore[valid-type]  # the registry's names, at run time


@dataclass(frozen=True)
class WorldSpec:
    """Rectangular arena with trees as vertical circles."""

    size_m: tuple[float, float] = param((60.0, 30.0), "arena extent [x, y] from the origin, m", gt=0)
    tree_density_per_100m2: float = param(2.0, "mean number of trees per 100 m^2 (Poisson)", ge=0)
    tree_radius_m: tuple[float, float] = param((0.15, 0.35), "trunk radius range [min, max], drawn uniformly, m", gt=0)
    start_center_m: tuple[float, float] = param((7.0, 15.0), "centre of the swarm's start lattice, m")
    goal_m: tuple[float, float] = param((52.0, 15.0), "goal position, m")
    clearing_radius_m: float = param(6.0, "no trees within this distance of the start centre or the goal, m", ge=0)

    def __post_init__(self) -> None:
        low, high = self.tree_radius_m
        if low > high:
            raise ValueError(f"tree_radius_m: min {low} > max {high}")
        for name in ("start_center_m", "goal_m"):
            x, y = getattr(self, name)
            if not (0 <= x <= self.size_m[0] and 0 <= y <= self.size_m[1]):
                raise ValueError(f"{name} {[x, y]} lies outside the arena size_m {list(self.size_m)}")


@dataclass(frozen=True)
class SwarmSpec:
    """The drones and where they start."""

    count: int = param(10, "number of drones", ge=1, le=1000)
    informed: int = param(3, "how many of them know the goal (drawn at random per run)", ge=0)
    spacing_m: float = param(2.0, "start lattice spacing; each point is jittered by up to 15 % of it, m", gt=0)
    body_radius_m: float = param(0.25, "physical body radius used for collisions and LiDAR returns, m", gt=0)

    def __post_init__(self) -> None:
        if self.informed > self.count:
            raise ValueError(f"informed ({self.informed}) must be <= count ({self.count})")
        # Jitter of ±15 % per axis keeps neighbours ≥ 0.7·spacing apart; bodies must not start overlapping.
        if 0.7 * self.spacing_m <= 2 * self.body_radius_m:
            raise ValueError(f"spacing_m ({self.spacing_m}) too small for body_radius_m ({self.body_radius_m}): "
                             "need 0.7·spacing_m > 2·body_radius_m")


@dataclass(frozen=True)
class DetectionSpec:
    """Relative detections of other drones (UVDAR-like)."""

    rate_hz: float = param(10.0, "frame rate, Hz", gt=0)
    range_m: float = param(15.0, "maximum detection distance, m", gt=0)
    fov_deg: float = param(360.0, "horizontal field of view centred on the body x axis, degrees", gt=0, le=360)
    position_noise_m: float = param(0.1, "standard deviation of the relative position, per axis, m", ge=0)
    detection_prob: float = param(0.9, "probability that a visible drone is detected in a frame", ge=0, le=1)
    false_alarms_per_scan: float = param(0.05, "mean number of false detections per frame (Poisson)", ge=0)
    ids: bool = param(False, "detections carry the drone's identity; false = anonymous")
    occlusion: bool = param(True, "trunks block the line of sight")


@dataclass(frozen=True)
class LidarSpec:
    """Planar 360° range scan."""

    rate_hz: float = param(10.0, "scan rate, Hz", gt=0)
    range_m: float = param(8.0, "maximum range, m", gt=0)
    beams: int = param(180, "beams evenly spread over 360°", ge=4, le=4096)
    noise_m: float = param(0.02, "standard deviation of each range, m", ge=0)


@dataclass(frozen=True)
class SensorsSpec:
    """What each drone perceives."""

    detections: DetectionSpec = section(DetectionSpec, "relative detections of other drones")
    lidar: LidarSpec = section(LidarSpec, "2-D LiDAR scans against trunks and other drones")


@dataclass(frozen=True)
class DynamicsSpec:
    """Velocity-tracking vehicle model (sim_bridge.vehicles)."""

    max_accel_m_s2: float = param(3.0, "acceleration limit, m/s^2", gt=0)
    time_constant_s: float = param(0.3, "first-order lag of velocity tracking, s", gt=0)
    max_yaw_rate_rad_s: float = param(1.5, "yaw-rate limit, rad/s", gt=0)
    drift_std_m_per_sqrt_s: float = param(0.0, "odometry random walk (GNSS-denied drift), m/sqrt(s); 0 = off", ge=0)


@dataclass(frozen=True)
class RunSpec:
    """Episode timing and success."""

    dt_s: float = param(0.05, "lock-step tick: dynamics and every drone's pipeline, s", gt=0, le=0.5)
    timeout_s: float = param(180.0, "an episode not finished by then fails, s", gt=0)
    arrival_radius_m: float = param(0.0, "success radius around the goal, m; 0 = sqrt(3·count)·2 m (ref)", ge=0)
    start_altitude_m: float = param(2.0, "drones start airborne at this height above their local origin, m", ge=0)


@dataclass(frozen=True)
class ControllerSpec:
    """Which navigator picks the target and navigation vector."""

    name: ControllerName | None = param(
        None, "navigator; unset = the onboard config's planner.navigator (default pacnav)")


@dataclass(frozen=True)
class PlannerOverrides:
    """Placeholder: [planner] takes the onboard config's planner keys, validated against that schema."""


@dataclass(frozen=True)
class ScenarioKeys:
    """The scenario file's schema. [planner] is a placeholder here so that it is a known section and shows
    in the reference document; its keys are validated against the onboard config's [planner]."""

    name: str = param("scenario", "scenario name used in reports (default: the file name)")
    seed: int = param(0, "seed of the first run; run k of a batch uses seed + k", ge=0)
    world: WorldSpec = section(WorldSpec, "arena and forest")
    swarm: SwarmSpec = section(SwarmSpec, "drones")
    sensors: SensorsSpec = section(SensorsSpec, "sensors of every drone")
    dynamics: DynamicsSpec = section(DynamicsSpec, "vehicle dynamics")
    run: RunSpec = section(RunSpec, "episode")
    controller: ControllerSpec = section(ControllerSpec, "controller")
    planner: PlannerOverrides = section(
        PlannerOverrides,
        "overrides of any onboard config [planner] key (see config/default.toml), e.g. switching_margin = 0.5")


@dataclass(frozen=True)
class Scenario(ScenarioKeys):
    """A whole scenario file. `planner` holds the validated [planner] overrides (immutable and picklable
    as pairs), applied on top of the onboard config the drones fly with (by default `OnboardConfig()`)."""

    planner: tuple[tuple[str, Any], ...] = field(
        default=(), metadata={"doc": "overrides of the onboard config's [planner] keys, as (key, value) pairs"})

    @property
    def arrival_radius_m(self) -> float:
        """The configured radius, or the reference rule √(3N)·2 m when it is 0."""
        if self.run.arrival_radius_m > 0:
            return self.run.arrival_radius_m
        return math.sqrt(3 * self.swarm.count) * 2.0

    def planner_settings(self, base: PlannerSettings | None = None) -> PlannerSettings:
        """`base` (default: the onboard defaults) with this scenario's [planner] overrides applied."""
        return replace_from_mapping(base or OnboardConfig().planner, self.planner_overrides, "planner.")

    @property
    def planner_overrides(self) -> dict[str, Any]:
        return dict(self.planner)


def scenario_from_mapping(data: Mapping, source: str = "", default_name: str = "scenario") -> Scenario:
    """Validate a parsed scenario document; raises `SettingsError` listing every bad key at once."""
    data = dict(data)
    planner = data.pop("planner", {})
    errors: list[str] = []
    keys = None
    try:
        keys = from_mapping(ScenarioKeys, {"name": default_name, **data, "planner": {}}, source)
    except SettingsError as exc:
        errors += exc.errors
    if not isinstance(planner, dict):
        errors.append(f"planner: expected a table, got {type(planner).__name__}")
    else:
        try:
            replace_from_mapping(OnboardConfig().planner, planner, "planner.")
        except SettingsError as exc:
            errors += exc.errors
    if errors:
        raise SettingsError(errors, source)
    sections = {f: getattr(keys, f) for f in keys.__dataclass_fields__ if f != "planner"}
    return Scenario(**sections, planner=tuple(sorted(planner.items())))


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file; its name defaults to the file's stem."""
    path = Path(path)
    return scenario_from_mapping(read_toml(path), str(path), default_name=path.stem)


REFERENCE_HEADER = """Scenario file reference: every key with its default (any section or key may be left out).
Generated from sim_bridge/scenario.py (python -m sim_bridge.scenario).
World positions are ENU metres from the arena's south-west corner."""


def reference_toml() -> str:
    """The commented reference scenario document."""
    return render_toml(ScenarioKeys(), REFERENCE_HEADER)


if __name__ == "__main__":
    sys.stdout.write(reference_toml())
