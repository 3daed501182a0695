"""The whole per-drone decision: own state + detections + scan + time → velocity command + diagnostics.

The onboard service and the simulator both call exactly this object, so what Monte Carlo measures is
what flies. It is pure apart from its own state (tracker, histories, navigator memory, last command):
no clock, no I/O, no logging. Staleness failsafes are the service's job, since only it knows the clock.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from pacnav_onboard.core.planning.command import setpoint
from pacnav_onboard.core.planning.detour import detour
from pacnav_onboard.core.planning.heading_search import search_yaw
from pacnav_onboard.core.messages import DetectionFrame, OwnState, Scan, TrackSet, VelocityCommand, assembled
from pacnav_onboard.core.planning.navigator import NavigationContext, Navigator
from pacnav_onboard.core.planning.navigators import make_navigator
from pacnav_onboard.core.planning.path_history import PathHistories
from pacnav_onboard.core.pose_buffer import PoseBuffer
from pacnav_onboard.core.scan_obstacles import scan_obstacles_enu
from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.core.tracking.tracker import Tracker


@dataclass(frozen=True, eq=False)
class Diagnostics:
    informed: bool
    target_id: int | None
    target_enu_m: np.ndarray | None
    target_switched: bool
    candidate_scores: Mapping[int, float]
    track_count: int
    obstacle_count: int
    navigation_enu_m_s: np.ndarray
    avoidance_enu_m_s: np.ndarray
    tracks: TrackSet
    rejected_detections: Mapping[str, int] = field(default_factory=dict)
    # behaviour this tick: "informed" (heading for the goal), "wait" (informed, regrouping), "follow",
    # "lost" (flying to where the target was last seen), "search" (lost and looking), "hold"
    mode: str = "hold"


@dataclass(frozen=True, eq=False)
class PipelineOutput:
    command: VelocityCommand
    diagnostics: Diagnostics


class Pipeline:
    def __init__(self, config: OnboardConfig, navigator: Navigator | None = None) -> None:
        self.config = config
        planner = config.planner
        self.settings = planner
        self.goal_enu_m = None if config.mission.goal_enu_m is None else np.array(config.mission.goal_enu_m, float)
        self.tracker = Tracker(config.tracker)
        self.histories = PathHistories(planner.history_window_s, planner.history_sample_s)
        self.navigator = navigator if navigator is not None else make_navigator(config)
        self.poses = PoseBuffer()
        self.previous_command_enu_m_s = np.zeros(2)
        self.previous_t_s: float | None = None
        self._scan: Scan | None = None
        self._scan_obstacles = np.zeros((0, 2))
        self._target_id: int | None = None
        self._search_yaw_rate_rad_s = 0.0 if planner.faithful else planner.search_yaw_rate_rad_s
        self._search_yaw_rad: float | None = None
        self._detour = planner.detour and not planner.faithful and self.navigator.detours
        self._detour_side = 0
        # what `command.setpoint` takes as `constants`, in its order, as floats: one compiled signature
        self._setpoint_constants = tuple(float(v) for v in (
            planner.safety_radius_m, planner.influence_radius_m, planner.avoidance_gain, planner.clamp_clearance_m,
            planner.repulsion_below_speed_m_s, planner.max_speed_m_s, planner.max_accel_m_s2, planner.altitude_m,
            planner.altitude_gain_per_s, planner.max_vertical_speed_m_s, planner.heading_mode == "neighbours"))

    def _obstacles_from(self, scan: Scan | None) -> np.ndarray:
        """Scan obstacles in the local frame, converted once per scan (the service hands the same scan
        to several ticks until a new one arrives)."""
        if scan is not None and scan is not self._scan:
            position, yaw = self.poses.pose_at(scan.t_s)
            self._scan_obstacles = scan_obstacles_enu(scan, position, yaw, self.settings.scan_cluster_gap_m)
            self._scan = scan
        return self._scan_obstacles if scan is not None else np.zeros((0, 2))

    def step(self, own_state: OwnState, detection_frames: Sequence[DetectionFrame], scan: Scan | None,
             now_s: float) -> PipelineOutput:
        s = self.settings
        self.poses.add(own_state)
        rejected: dict[str, int] = {}
        for frame in (detection_frames if len(detection_frames) <= 1 else
                      sorted(detection_frames, key=lambda f: f.t_s)):
            if frame.t_s > now_s + self.config.tracker.max_frame_future_s:
                # the tracker has no clock: a frame from the future would make every real one look stale
                rejected["future_frame"] = rejected.get("future_frame", 0) + len(frame)
                continue
            position, yaw = self.poses.pose_at(frame.t_s)
            for reason, count in self.tracker.process(frame, position, yaw).rejected.items():
                rejected[reason] = rejected.get(reason, 0) + count
        tracks = self.tracker.confirmed(now_s)
        self.histories.update(tracks, now_s)

        p = own_state.position_enu_m[:2]
        context = assembled(
            NavigationContext, t_s=now_s, position_enu_m=p, velocity_enu_m_s=own_state.velocity_enu_m_s[:2],
            previous_command_enu_m_s=self.previous_command_enu_m_s, tracks=tracks, histories=self.histories,
            goal_enu_m=self.goal_enu_m, settings=s)
        decision = self.navigator.decide(context)

        neighbours = context.neighbours_enu_m
        scan_points = self._obstacles_from(scan)
        n = decision.navigation_enu_m_s
        if self._detour:
            n, self._detour_side = detour(p, n, scan_points, s.detour_lookahead_m, s.detour_clearance_m,
                                          self._detour_side)
        dt = 0.0 if self.previous_t_s is None else now_s - self.previous_t_s
        p_x, p_y, z = own_state.position_enu_m.tolist()
        previous_x, previous_y = self.previous_command_enu_m_s.tolist()
        u_x, u_y, c_x, c_y, vz, yaw = setpoint(p_x, p_y, z, own_state.yaw_rad, float(n[0]), float(n[1]), scan_points,
                                               neighbours, previous_x, previous_y, dt, self._setpoint_constants)
        u = np.array([u_x, u_y])
        c = np.array([c_x, c_y])
        if len(neighbours) or self._search_yaw_rate_rad_s == 0.0:
            self._search_yaw_rad = None
        else:
            yaw = self._search_yaw_rad = search_yaw(self._search_yaw_rad, own_state.yaw_rad,
                                                    self._search_yaw_rate_rad_s, dt)

        switched = (decision.target_id is not None and self._target_id is not None
                    and decision.target_id != self._target_id)
        if decision.target_id is not None:
            self._target_id = decision.target_id
        self.previous_command_enu_m_s = u
        self.previous_t_s = now_s
        return assembled(
            PipelineOutput, command=VelocityCommand._of_fresh_arrays(np.array([u_x, u_y, vz]), yaw),
            diagnostics=assembled(
                Diagnostics, informed=self.goal_enu_m is not None, target_id=decision.target_id,
                target_enu_m=decision.target_enu_m, target_switched=switched, candidate_scores=decision.candidate_scores,
                track_count=len(tracks), obstacle_count=len(scan_points), navigation_enu_m_s=n, avoidance_enu_m_s=c,
                tracks=tracks, rejected_detections=rejected,
                mode=decision.mode or _mode(self.goal_enu_m is not None, decision.target_id)))


def _mode(informed: bool, target_id: int | None) -> str:
    """The behaviour mode of a navigator that does not name one (the baselines)."""
    return "informed" if informed else "follow" if target_id is not None else "hold"


def warm_up(config: OnboardConfig, seconds_s: float = 6.0) -> int:
    """Fly two throw-away pipelines, one informed and one not, alongside a synthetic formation of
    neighbours for `seconds_s` of synthetic time, so that every compiled kernel is compiled (or loaded
    from its on-disk cache) for the argument types the pipeline passes it before a control loop relies
    on it: a first compilation takes seconds. Returns the number of ticks flown."""
    dt = 1.0 / config.planner.rate_hz
    formation_m = np.array([[5.0, 0.0, 0.0], [5.0, 5.0, 0.0], [0.0, 5.0, 0.0], [-5.0, 3.0, 0.0]])
    # and five more on a ring that shrinks from 2 m to 2 cm by 4 s: tracked apart, then all within each
    # other's gates, too many matchings to try (`association`), so the frames need the assignment solver
    ring = np.column_stack((np.cos(np.arange(5) * 2 * np.pi / 5), np.sin(np.arange(5) * 2 * np.pi / 5), np.zeros(5)))
    velocity = np.array([0.8, 0.0, 0.0])
    angles = np.linspace(-np.pi, np.pi, 180, endpoint=False)
    ranges = np.where(np.abs(angles) < 0.1, 3.0, np.inf)          # one trunk ahead
    goal = dataclasses.replace(config.mission, goal_enu_m=(50.0, 0.0))
    no_goal = dataclasses.replace(config.mission, goal_enu_m=None)
    pipelines = [Pipeline(dataclasses.replace(config, mission=mission)) for mission in (goal, no_goal)]
    ticks = int(seconds_s / dt)
    for k in range(ticks):
        t = k * dt
        own = OwnState(t, velocity * t + [0.0, 0.0, config.planner.altitude_m], velocity, 0.0)
        cluster_m = [-8.0, -4.0, 0.0] + max(2.0 * (1.0 - t / 4.0), 0.02) * ring
        frames = [DetectionFrame.isotropic(t, np.vstack((formation_m, cluster_m)), 0.05)] if k % 2 == 0 else []
        scan = Scan(t, angles, ranges, 8.0) if k % 2 == 0 else None
        for pipeline in pipelines:
            pipeline.step(own, frames, scan, t)
    return ticks
