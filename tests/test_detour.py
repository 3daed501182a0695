"""The detour (`core/planning/detour.py`): n turned to the nearest clear direction, with its side kept
while the detour lasts, and its switch through `Pipeline.step`."""

import math

import numpy as np
import pytest

from pacnav_onboard.config.schema import from_mapping
from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.core.messages import OwnState, Scan
from pacnav_onboard.core.pipeline import Pipeline
from pacnav_onboard.core.planning.detour import STEP_RAD, detour

P0 = np.zeros(2)
EAST = np.array([0.8, 0.0])


def turn_of(n):
    return math.atan2(n[1], n[0])


def run(obstacles, n=EAST, side=0, lookahead_m=3.0, clearance_m=1.0):
    return detour(P0, np.asarray(n, float), np.array(obstacles, float).reshape(-1, 2), lookahead_m, clearance_m, side)


def test_a_clear_segment_leaves_n_unchanged():
    # beside, behind and beyond the look-ahead: nothing blocks
    n, side = run([[1.5, 1.01], [-1.0, 0.0], [3.2, 0.0], [2.0, -1.2]])
    assert n is not None and np.array_equal(n, EAST) and side == 0
    assert run([])[1] == 0 and np.array_equal(run([])[0], EAST)
    n, side = run([[1.0, 0.0]], n=[0.0, 0.0])
    assert np.array_equal(n, [0.0, 0.0]) and side == 0


def test_a_trunk_ahead_turns_n_by_the_smallest_clear_step_keeping_its_norm():
    # obstacle 2 m ahead, clearance 1 m: the segment clears it once 2·sin θ ≥ 1, θ ≥ 30°
    n, side = run([[2.0, 0.0]])
    turn = turn_of(n)
    assert np.hypot(*n) == pytest.approx(0.8)
    assert side == 1 and turn > 0   # a tie: counter-clockwise
    assert 2.0 * math.sin(turn) >= 1.0 and 2.0 * math.sin(turn - STEP_RAD) < 1.0


def test_the_nearer_side_wins_at_the_start_and_the_committed_side_while_the_detour_lasts():
    slightly_left = [[2.0, 0.3]]
    n, side = run(slightly_left)
    assert side == -1 and turn_of(n) < 0       # clockwise is the shorter way round
    n, side = run(slightly_left, side=1)
    assert side == 1 and turn_of(n) > 0        # committed counter-clockwise: it keeps that side
    assert 2.0 * math.sin(turn_of(n)) - 0.3 * math.cos(turn_of(n)) >= 1.0


def test_the_other_side_when_the_committed_one_is_closed_and_n_unchanged_when_all_are():
    # a wall of points on the left half (y > 0) within the look-ahead: counter-clockwise never clears
    left_wall = [[x, y] for x in np.linspace(-2.5, 2.5, 11) for y in (0.5, 1.5, 2.5)] + [[2.0, 0.0]]
    n, side = run(left_wall, side=1)
    assert side == -1 and turn_of(n) < 0
    ring = [[2.0 * math.cos(a), 2.0 * math.sin(a)] for a in np.linspace(0, 2 * math.pi, 24, endpoint=False)]
    n, side = run(ring, side=1)
    assert np.array_equal(n, EAST) and side == 0


def test_the_committed_side_is_kept_only_up_to_a_quarter_turn():
    # ahead blocked for ±30°, and counter-clockwise blocked from 30° to 110°: kept, that side would turn n
    # back the way it came (beyond 90°), so the smallest turn either side is taken, clockwise at 30–35°
    fan = [[2.0 * math.cos(a), 2.0 * math.sin(a)] for a in np.radians(np.arange(0.0, 111.0, 10.0))]
    n, side = run(fan, side=1)
    assert side == -1 and -math.radians(40.0) <= turn_of(n) <= -math.radians(30.0)
    n, side = run(fan)
    assert side == -1                           # what a fresh detour would take too


def config(**planner):
    return from_mapping(OnboardConfig, {"mission": {"goal_enu_m": [30.0, 0.0]}, "planner": planner})


def navigation(pipeline, seconds=1.0):
    """An informed drone hovering at the origin, the goal due east, a trunk 2.5 m ahead in every scan."""
    angles = np.linspace(-math.pi, math.pi, 180, endpoint=False)
    ranges = np.where(np.abs(angles) < 0.05, 2.5, np.inf)
    outs = [pipeline.step(OwnState(k * 0.05, [0.0, 0.0, 2.0], [0, 0, 0], 0.0), [], Scan(k * 0.05, angles, ranges, 8.0),
                          k * 0.05) for k in range(int(seconds / 0.05))]
    return outs[-1].diagnostics.navigation_enu_m_s


def test_the_pipeline_detours_pacnav_with_the_switch_on_and_not_off_faithful_or_a_baseline():
    keys = ({"detour": False}, {"faithful": True}, {"navigator": "boids"}, {"navigator": "nearest"})
    straight = [navigation(Pipeline(config(**k))) for k in keys]
    for n in straight:
        assert n[0] > 0.5 and abs(n[1]) < 1e-9
    turned = navigation(Pipeline(config()))
    assert abs(turn_of(turned)) > math.radians(15) and np.hypot(*turned) == pytest.approx(np.hypot(*straight[0]))
