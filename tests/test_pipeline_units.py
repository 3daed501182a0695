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
