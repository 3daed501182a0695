"""The in-process simulator: one episode in lock-step, deterministic for a seed, faster than real time.

Every drone runs the real onboard `Pipeline` on what its own sensors report: its own state in its own
local frame (origin at its take-off point, plus odometry drift when configured), its detection frames and
its scans. Informed drones get the goal in their own local frame. No ground truth reaches a pipeline.

Per tick of `run.dt_s`: sensors that are due fire (each at its own rate), every pipeline steps once, the
fleet's dynamics advance. The trajectory (with heights) is recorded in a preallocated array; collisions, separation,
clearance, arrival and the failure class are measured afterwards from it (`metrics.analyse_run`). Each
pipeline's diagnostics go to a `recorder.PipelineRecorder` (time without tracks, target switches and
losses, where each target was). The episode ends when every drone is within the arrival radius of the
goal, or at the timeout.

Random streams are independent children of the run's seed (world, detections, LiDAR, odometry), so
changing one sensor's settings does not reshuffle the others' noise.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from pacnav_onboard.core.messages import DetectionFrame, OwnState, Scan
from pacnav_onboard.core.pipeline import Diagnostics, Pipeline
from pacnav_onboard.config.settings import OnboardConfig

from .metrics import RunOutcome, RunSummary, analyse_run, first_arrival, followed_drones
from .recorder import PipelineRecorder
from .scenario import Scenario
from .vehicles import FleetState
from .world import World, make_world
from .world_step import WorldStep


# (world, t_s, true positions (N, 3), true yaws (N,), own local positions (N, 3), diagnostics per drone)
Probe = Callable[[World, float, np.ndarray, np.ndarray, np.ndarray, list[Diagnostics]], None]


@dataclass(frozen=True, eq=False)
class RunResult:
    """One episode: what was drawn, what happened, and the trajectory for plots."""

    scenario: str
    controller: str
    seed: int
    world: World
    arrival_radius_m: float
    body_radius_m: float
    times_s: np.ndarray              # (T,)
    positions_world_m: np.ndarray    # (T, N, 2)
    target_switches: np.ndarray      # (N,) per drone
    outcome: RunOutcome
    wall_time_s: float               # the whole episode: world, pipelines, loop and analysis
    # (T, N, 2) each drone's target minus its own position as it perceived them (NaN: no target), see
    # recorder.PipelineRecorder; None when not recorded (the full stack's services keep theirs)
    target_offsets_m: np.ndarray | None = None
    time_s: dict = dataclasses.field(default_factory=dict)   # condition → per-drone seconds
    target_losses: np.ndarray | None = None                  # (N,) per drone
    forced_switches: np.ndarray | None = None                # (N,) per drone
    heights_m: np.ndarray | None = None                      # (T, N) world-frame heights, None if not recorded

    @property
    def bodies_world_m(self) -> np.ndarray:
        """(T, N, 3) positions with heights, or (T, N, 2) without: what drone-to-drone distances use."""
        if self.heights_m is None:
            return self.positions_world_m
        return np.concatenate([self.positions_world_m, self.heights_m[..., None]], axis=2)

    def followed(self, ticks) -> np.ndarray:
        """(len(ticks), N) who followed whom at these ticks (`metrics.followed_drones`), −1 for none."""
        ticks = np.asarray(ticks, dtype=int)
        return followed_drones(self.positions_world_m[ticks], self.target_offsets_m[ticks])

    @property
    def sim_time_s(self) -> float:
        return float(self.times_s[-1])

    def summary(self) -> RunSummary:
        losses, forced = (() if v is None else tuple(v.tolist()) for v in (self.target_losses, self.forced_switches))
        return RunSummary(self.seed, self.outcome, len(self.world.informed), int(self.target_switches.sum()),
                          self.sim_time_s, self.wall_time_s, self.time_s, losses, forced,
                          tuple(np.flatnonzero(self.world.informed).tolist()))


def drone_config(base: OnboardConfig, scenario: Scenario, world: World, drone: int,
                 controller: str | None = None) -> OnboardConfig:
    """Drone `drone`'s onboard config: `base` with the scenario's [planner] overrides, the navigator
    `controller` when given, and the goal in its own local frame (origin = its start point) only if it is
    informed."""
    goal = None
    if world.informed[drone]:
        goal = tuple(float(v) for v in world.goal_m - world.start_positions_m[drone])
    planner = scenario.planner_settings(base.planner)
    if controller is not None:
        planner = dataclasses.replace(planner, navigator=controller)
    return dataclasses.replace(base, planner=planner, mission=dataclasses.replace(base.mission, goal_enu_m=goal))


def controller_name(scenario: Scenario, controller: str | None = None, config: OnboardConfig | None = None) -> str:
    """The navigator the drones fly: `controller` (the command line's), else the scenario's [controller]
    name, else `planner.navigator` of `config` (default: the onboard defaults) after the scenario's
    [planner] overrides."""
    return (controller or scenario.controller.name
            or scenario.planner_settings((config or OnboardConfig()).planner).navigator)


def run_rngs(seed: int) -> list[np.random.Generator]:
    """The run's independent random streams (world, detections, LiDAR, odometry) drawn from its seed; the
    SITL draws its world from the same streams, so a seed gives both the same forest and swarm."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4)]


def run_episode(scenario: Scenario, seed: int | None = None, controller: str | None = None,
                config: OnboardConfig | None = None, probe: Probe | None = None,
                record: str | Path | None = None) -> RunResult:
    """Fly one episode. `seed` defaults to the scenario's, `controller` as `controller_name` resolves it,
    `config` (the onboard config every drone starts from) to the onboard defaults. `probe`, if given, is
    called after the pipelines' step of every tick with the world, the time, the true positions (N, 3) and
    yaws (N,) in the world frame, each drone's own local position (N, 3) and the pipelines' diagnostics:
    for measurements against ground truth that the metrics do not need (`continuity.ContinuityProbe`).
    `record`, if given, is the MCAP file the episode is recorded to (`flight_recording.SimRecording`)."""
    started = time.perf_counter()
    seed = scenario.seed if seed is None else seed
    base = OnboardConfig() if config is None else config
    controller = controller_name(scenario, controller, base)
    world_rng, detect_rng, lidar_rng, odometry_rng = run_rngs(seed)
    world = make_world(scenario, world_rng)
    n = scenario.swarm.count
    pipelines = [Pipeline(drone_config(base, scenario, world, i, controller)) for i in range(n)]

    ground = np.column_stack([world.start_positions_m, np.zeros(n)])
    fleet = FleetState(ground + [0.0, 0.0, scenario.run.start_altitude_m], np.zeros((n, 3)),
                       np.full(n, world.start_yaw_rad), ground, np.zeros((n, 3)))
    params = scenario.dynamics
    dt = scenario.run.dt_s
    ticks = int(math.ceil(scenario.run.timeout_s / dt - 1e-9))
    times = np.arange(ticks + 1) * dt
    trajectory = np.empty((ticks + 1, n, 3))
    trajectory[0] = fleet.positions_world_m
    recorder = PipelineRecorder(n, ticks + 1, dt)
    world_step = WorldStep(scenario, world, params, detect_rng=detect_rng, lidar_rng=lidar_rng,
                           odometry_rng=odometry_rng)
    no_frames: list[DetectionFrame] = []
    no_detections = [no_frames] * n
    frames: list[list[DetectionFrame]] = no_detections
    scans: list[Scan | None] = [None] * n
    goal, radius = world.goal_m, scenario.arrival_radius_m
    recording = None
    if record is not None:
        from .flight_recording import SimRecording   # mcap and foxglove only when recording

        recording = SimRecording(record, scenario, world, [p.config for p in pipelines], controller, seed)

    last = ticks
    for k, t in enumerate(times[:-1].tolist()):
        positions, yaws = fleet.positions_world_m, fleet.yaws_rad
        if recording is not None:
            recording.truth(t, positions, yaws, fleet.local_positions_enu_m())
        sensed = world_step.sense(fleet, t, t)
        if sensed.frames is not None:
            frames = [[f] for f in sensed.frames]
        if sensed.scans is not None:
            # The pipeline keeps using a scan until a newer one arrives, as the service hands it over.
            scans = sensed.scans
        commands, yaw_commands = [], []   # the pipelines' commands, made one (N, 3) array by step_fleet
        diagnostics: list[Diagnostics] = []
        # rows of this tick's fresh arrays (the dynamics make new ones each tick), handed over uncopied
        states = zip(fleet.local_positions_enu_m(), fleet.velocities_world_m_s, yaws.tolist())
        for i, (pipeline, (local, velocity, yaw), own_frames, scan) in enumerate(
                zip(pipelines, states, frames, scans)):
            own = OwnState._of_fresh_arrays(t, local, velocity, yaw)
            out = pipeline.step(own, own_frames, scan, t)
            if recording is not None:
                recording.step(i, t, own, own_frames, scan, out, pipeline.histories)
            commands.append(out.command.velocity_enu_m_s)
            yaw_commands.append(out.command.yaw_rad)
            recorder.record(k, i, out.diagnostics, local)
            diagnostics.append(out.diagnostics)
        if probe is not None:
            probe(world, t, positions, yaws, fleet.local_positions_enu_m(), diagnostics)
        frames = no_detections
        fleet = world_step.advance(fleet, commands, yaw_commands, dt)
        trajectory[k + 1] = fleet.positions_world_m
        if first_arrival(trajectory[k + 1:k + 2], goal, radius) == 0:
            last = k + 1
            break

    times, trajectory = times[:last + 1], trajectory[:last + 1]
    if recording is not None:
        recording.truth(float(times[-1]), fleet.positions_world_m, fleet.yaws_rad, fleet.local_positions_enu_m())
        recording.close()
    outcome = analyse_run(times, trajectory, world.forest, goal, radius, scenario.swarm.body_radius_m,
                          scenario.run.timeout_s, scenario.sensors.detections.range_m)
    return RunResult(scenario.name, controller, seed, world, radius, scenario.swarm.body_radius_m, times,
                     trajectory[..., :2], recorder.switches, outcome, time.perf_counter() - started,
                     recorder.target_offsets_m[:last + 1], recorder.times(), recorder.losses,
                     recorder.forced_switches, trajectory[..., 2])


def run_summary(seed: int, scenario: Scenario, controller: str | None = None,
                config: OnboardConfig | None = None, probe: Probe | None = None) -> RunSummary:
    """One episode reduced to its summary (what a batch worker sends back, `executor.fly`)."""
    return run_episode(scenario, seed, controller, config, probe).summary()
