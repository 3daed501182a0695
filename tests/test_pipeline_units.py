"""`Pipeline.step` one tick at a time: what each part of the decision contributes to the command."""

import math

import numpy as np
import pytest

from pacnav_onboard.config.schema import from_mapping
from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.core.messages import OwnState, Scan
from pacnav_onboard.core.pipeline import Pipeline

HOVER = OwnState(0.0, [0.0, 0.0, 2.0], [0.0, 0.0, 0.0], 0.0)


def trunk_at(bearing_rad, range_m, t_s=0.0):
    return Scan(t_s, [bearing_rad], [range_m], 8.0)


def test_avoidance_is_added_to_the_navigation_vector():
    """Informed, alone, goal to the east, a trunk 2.2 m to the north: n = V^m K^n · lookahead east
    (eq. (5), no neighbours), c = K^c (1/1.2 − 1/1.5) south (pure repulsion: no previous command)."""
    pipeline = Pipeline(from_mapping(OnboardConfig, {"mission": {"goal_enu_m": [50.0, 0.0]}}))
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
    pipeline = Pipeline(OnboardConfig())
    assert not pipeline.step(HOVER, [], None, 0.0).command.velocity_enu_m_s.any()
    out = pipeline.step(OwnState(0.05, [0.0, 0.0, 2.0], [0.0, 0.0, 0.0], 0.0), [], trunk_at(0.0, 1.5, 0.05), 0.05)
    assert out.command.velocity_enu_m_s[:2] == pytest.approx([-2.0 * 0.05, 0.0], abs=1e-12)   # a_max · dt


def test_altitude_hold_and_heading_along_the_motion_without_neighbours():
    pipeline = Pipeline(OnboardConfig())
    low = OwnState(0.0, [0.0, 0.0, 1.8], [0.0, 0.0, 0.0], 0.0)
    out = pipeline.step(low, [], trunk_at(-math.pi / 2, 1.5), 0.0)     # trunk to the south: pushed north
    assert out.command.velocity_enu_m_s[2] == pytest.approx(0.2)      # 1/s · 0.2 m below 2 m
    assert out.command.yaw_rad == pytest.approx(math.pi / 2)
    still = Pipeline(OnboardConfig()).step(OwnState(0.0, [0.0, 0.0, 0.5], [0.0, 0.0, 0.0], 0.4), [], None, 0.0)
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
