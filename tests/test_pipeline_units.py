"""`Pipeline.step` one tick at a time: what each part of the decision contributes to the command."""

import math

import numpy as np
import pytest

from pacnav_onboard.config.schema import from_mapping
from pacnav_onboard.config.settings import OnboardConfig, PlannerSettings
from pacnav_onboard.core.messages import DetectionFrame, OwnState, Scan
from pacnav_onboard.core.planning.navigator import NavigationDecision
from pacnav_onboard.core.pipeline import Pipeline

HOVER = OwnState(0.0, [0.0, 0.0, 2.0], [0.0, 0.0, 0.0], 0.0)


def trunk_at(bearing_rad, range_m, t_s=0.0):
    return Scan(t_s, [bearing_rad], [range_m], 8.0)


def test_avoidance_is_added_to_the_navigation_vector():
    """Informed, alone, goal to the east, a trunk 2.2 m to the north: n = V^m K^n · lookahead east
    (eq. (5), no neighbours; without the regroup, which would not slow a drone alone), c = K^c (1/1.2 − 1/1.5)
    south (pure repulsion: no previous command)."""
    pipeline = Pipeline(from_mapping(OnboardConfig, {"mission": {"goal_enu_m": [50.0, 0.0]},
                                                     "planner": {"informed_regroup": False}}))
    out = pipeline.step(HOVER, [], trunk_at(math.pi / 2, 2.2), 0.0)
    n_x, c_y = 0.3 * 1.2 * 1.5, -(1 / 1.2 - 1 / 1.5)
    assert out.diagnostics.navigation_enu_m_s == pytest.approx([n_x, 0.0])
    assert out.diagnostics.avoidance_enu_m_s == pytest.approx([0.0, c_y], abs=1e-12)
    assert out.command.velocity_enu_m_s[:2] == pytest.approx([n_x, c_y], abs=1e-12)   # |u| < 1 m/s: unsaturated
    assert out.diagnostics.obstacle_count == 1


def test_a_holding_follower_is_pushed_away_from_a_trunk():
    """Nobody to follow: n = 0, and the command is the avoidance alone, here beyond the speed limit."""
    pipeline = Pipeline(OnboardConfig())
    out = pipeline.step(HOVER, [], trunk_at(0.0, 1.5), 0.0)
    assert out.diagnostics.target_id is None and not out.diagnostics.navigation_enu_m_s.any()
    assert out.diagnostics.avoidance_enu_m_s == pytest.approx([-(1 / 0.5 - 1 / 1.5), 0.0], abs=1e-12)
    assert out.command.velocity_enu_m_s[:2] == pytest.approx([-1.0, 0.0], abs=1e-12)   # saturated at 1 m/s
    without_scan = pipeline.step(HOVER, [], None, 0.05)
    assert without_scan.diagnostics.obstacle_count == 0 and not without_scan.diagnostics.avoidance_enu_m_s.any()


def test_the_command_change_is_bounded_from_the_second_tick():
    pipeline = Pipeline(from_mapping(OnboardConfig, {"planner": {"max_accel_m_s2": 0.5}}))
    first = pipeline.step(OwnState(10.0, [0.0, 0.0, 2.0], np.zeros(3), 0.0), [], trunk_at(0.0, 2.2, 10.0), 10.0)
    assert first.command.velocity_enu_m_s[:2] == pytest.approx([-(1 / 1.2 - 1 / 1.5), 0.0], abs=1e-12)  # unbounded
    out = pipeline.step(OwnState(10.05, [0.0, 0.0, 2.0], np.zeros(3), 0.0), [], trunk_at(0.0, 1.5, 10.05), 10.05)
    change = out.command.velocity_enu_m_s[:2] - first.command.velocity_enu_m_s[:2]
    assert np.linalg.norm(change) == pytest.approx(0.5 * 0.05) and change[0] < 0     # a_max · dt towards the west


def test_altitude_hold_and_heading_along_the_motion_without_neighbours():
    """With the search turn off (it has its own tests): the heading follows the command."""
    no_search = OnboardConfig(planner=PlannerSettings(search_yaw_rate_rad_s=0.0))
    pipeline = Pipeline(no_search)
    low = OwnState(0.0, [0.0, 0.0, 1.8], [0.0, 0.0, 0.0], 0.0)
    out = pipeline.step(low, [], trunk_at(-math.pi / 2, 1.5), 0.0)     # trunk to the south: pushed north
    assert out.command.velocity_enu_m_s[2] == pytest.approx(0.2)      # 1/s · 0.2 m below 2 m
    assert out.command.yaw_rad == pytest.approx(math.pi / 2)
    still = Pipeline(no_search).step(OwnState(0.0, [0.0, 0.0, 0.5], [0.0, 0.0, 0.0], 0.4), [], None, 0.0)
    assert still.command.velocity_enu_m_s[2] == pytest.approx(0.5) and still.command.yaw_rad == 0.4   # saturated


def test_a_scan_is_placed_with_the_pose_at_its_own_time():
    """The drone flies east at 10 m/s; a scan captured at t = 0 (trunk 2.2 m north, yaw 90°: straight ahead
    in the body frame) is used at t = 0.1, 1 m further east: the trunk stays at (0, 2.2)."""
    pipeline = Pipeline(OnboardConfig())
    pipeline.step(OwnState(0.0, [0.0, 0.0, 2.0], [10.0, 0.0, 0.0], math.pi / 2), [], None, 0.0)
    now = OwnState(0.1, [1.0, 0.0, 2.0], [10.0, 0.0, 0.0], 0.0)
    out = pipeline.step(now, [], trunk_at(0.0, 2.2, 0.0), 0.1)
    clearance = math.hypot(1.0, 2.2) - 1.0
    away = np.array([1.0, -2.2]) / math.hypot(1.0, 2.2)
    assert out.diagnostics.avoidance_enu_m_s == pytest.approx((1 / clearance - 1 / 1.5) * away, abs=1e-12)


class Recorder:
    """A navigator that records what it is given and always asks for 0.5 m/s east."""

    name = "recorder"
    detours = False

    def __init__(self):
        self.contexts = []

    def decide(self, context):
        self.contexts.append(context)
        return NavigationDecision(np.array([0.5, 0.0]))


def test_the_navigator_given_is_the_one_asked_and_sees_this_tick():
    recorder = Recorder()
    pipeline = Pipeline(OnboardConfig(), navigator=recorder)
    first = pipeline.step(OwnState(3.0, [1.0, 2.0, 2.0], [0.3, -0.2, 0.1], 0.0), [], None, 3.0)
    pipeline.step(OwnState(3.05, [1.0, 2.0, 2.0], [0.3, -0.2, 0.1], 0.0), [], None, 3.05)
    assert first.diagnostics.navigation_enu_m_s.tolist() == [0.5, 0.0]
    assert first.command.velocity_enu_m_s[:2].tolist() == [0.5, 0.0]
    context = recorder.contexts[-1]
    assert context.t_s == 3.05 and context.velocity_enu_m_s.tolist() == [0.3, -0.2]
    assert context.position_enu_m.tolist() == [1.0, 2.0]
    assert context.previous_command_enu_m_s.tolist() == first.command.velocity_enu_m_s[:2].tolist()


def frame(t_s, offsets_flu_m):
    return DetectionFrame.isotropic(t_s, np.asarray(offsets_flu_m, float).reshape(-1, 3), 0.05)


def test_frames_of_one_tick_are_processed_oldest_first_and_their_rejections_add_up():
    pipeline = Pipeline(OnboardConfig())
    own = OwnState(1.0, [0.0, 0.0, 2.0], np.zeros(3), 0.0)
    late, early = frame(1.0, [[5.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]), frame(0.2, [[5.0, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    out = pipeline.step(own, [late, early], None, 1.0)   # 0.8 s apart: the older would be stale after the newer
    assert out.diagnostics.rejected_detections == {"nonfinite": 2}
    limit = 1.0 + pipeline.config.tracker.max_frame_future_s
    out = pipeline.step(own, [frame(limit, [[5.0, 0.0, 0.0]]), frame(9.0, [[5.0, 0.0, 0.0]] * 2),
                              frame(9.5, [[5.0, 0.0, 0.0]] * 3)], None, 1.0)
    assert out.diagnostics.rejected_detections == {"future_frame": 5}   # the one at the limit is accepted


def fly_with(pipeline, neighbours_at, seconds, delay_s=0.0, position=(0.0, 0.0)):
    """Hover at `position` (2 m up, facing east) seeing neighbours at `neighbours_at(t)` (world ENU), each
    frame captured `delay_s` before the tick. Every tick's output."""
    outs = []
    for k in range(int(round(seconds / 0.05))):
        t = 10.0 + k * 0.05
        own = OwnState(t, [*position, 2.0], np.zeros(3), 0.0)
        offsets = np.asarray(neighbours_at(t - delay_s), float).reshape(-1, 3) - [*position, 2.0]
        outs.append(pipeline.step(own, [frame(t - delay_s, offsets)], None, t))
    return outs


def test_tracks_are_predicted_to_the_tick_and_a_close_neighbour_is_avoided():
    pipeline = Pipeline(OnboardConfig())
    out = fly_with(pipeline, lambda t: [[2.2, -2.5 + 2.0 * (t - 10.0), 2.0]], 1.5, delay_s=0.2)[-1]
    (track,) = out.diagnostics.tracks
    assert track.t_s == pytest.approx(11.45)
    assert track.position_enu_m[1] == pytest.approx(-2.5 + 2.0 * 1.45, abs=0.15)   # not 0.4 m behind
    assert out.diagnostics.target_id is None                                      # within R^f: no candidate
    assert out.diagnostics.avoidance_enu_m_s[0] < -0.05                           # pushed away from it


def test_the_heading_faces_the_neighbours_and_the_first_target_is_no_switch():
    pipeline = Pipeline(OnboardConfig())
    outs = fly_with(pipeline, lambda t: [[5.0, 12.0 + 0.8 * (t - 10.0), 2.0]], 3.0, position=(5.0, 5.0))
    out = outs[-1]
    assert out.diagnostics.target_id is not None and not any(o.diagnostics.target_switched for o in outs)
    assert out.command.yaw_rad == pytest.approx(math.pi / 2, abs=0.02)
