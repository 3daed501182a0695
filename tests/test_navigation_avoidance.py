"""Navigation vector (eq. (4)–(5)), collision avoidance (eq. (6)–(8)), scan obstacles and command shaping."""

import math

import numpy as np
import pytest

from pacnav_onboard.core.planning.avoidance import avoidance_vector
from pacnav_onboard.core.planning.command import heading, horizontal_command, saturate, vertical_speed
from pacnav_onboard.core.messages import Scan
from pacnav_onboard.core.planning.navigation import (horizontal_distances, informed_navigation, informed_slowdown,
                                                      uninformed_navigation)
from pacnav_onboard.core.scan_obstacles import scan_obstacles_enu

P0 = np.zeros(2)


def test_informed_slowdown_with_mean_neighbour_distance():
    # R^f = 4: mean distance 2 → 1 − 2/8 = 0.75; mean 6 → 0.25 → floored at V^m = 0.3
    assert informed_slowdown(np.array([1.0, 3.0]), 4.0, 0.3) == pytest.approx(0.75)
    assert informed_slowdown(np.array([6.0, 6.0]), 4.0, 0.3) == pytest.approx(0.3)
    assert informed_slowdown(np.array([]), 4.0, 0.3) == pytest.approx(0.3)


def test_informed_navigation_uses_bounded_lookahead():
    n = informed_navigation(P0, np.array([30.0, 0.0]), 0.5, 1.2, 1.5)
    assert np.allclose(n, [0.5 * 1.2 * 1.5, 0.0])
    assert np.allclose(informed_navigation(P0, np.array([1.0, 0.0]), 1.0, 1.0, 1.5), [1.0, 0.0])   # a_n = g within reach


def test_uninformed_navigation_scales_component_towards_close_neighbour():
    target = np.array([10.0, 0.0])
    free = uninformed_navigation(P0, target, np.zeros((0, 2)), 1.2, 1.5, 1.0, 4.0)
    assert np.allclose(free, [1.8, 0.0])
    # neighbour straight ahead at 3 m: clearance 2 → scale (2/4)^8 = 1/256 of the forward component
    ahead = uninformed_navigation(P0, target, np.array([[3.0, 0.0]]), 1.2, 1.5, 1.0, 4.0)
    assert np.allclose(ahead, [1.8 / 256, 0.0])
    # a neighbour behind does not change the vector
    behind = uninformed_navigation(P0, target, np.array([[-3.0, 0.0]]), 1.2, 1.5, 1.0, 4.0)
    assert np.allclose(behind, free)


def avoid(obstacles, previous):
    return avoidance_vector(P0, np.array(obstacles, float).reshape(-1, 2), np.array(previous, float),
                            1.0, 1.5, 1.0, 0.05, 0.05)


def test_avoidance_magnitude_is_inverse_clearance_minus_inverse_influence():
    # obstacle 1.5 m east: clearance 0.5 → 1/0.5 − 1/1.5 = 4/3, pure repulsion with no previous command
    c = avoid([[1.5, 0.0]], [0.0, 0.0])
    assert np.allclose(c, [-4.0 / 3.0, 0.0])
    assert np.allclose(avoid([[3.0, 0.0]], [1.0, 0.0]), 0.0)   # clearance 2 > R^o


def test_avoidance_side_follows_previous_command():
    # obstacle east at clearance 0.75 = R^o/2 → α = π/4; the rotated directions are (−1,±1)/√2
    moving_north = avoid([[1.75, 0.0]], [0.2, 1.0])
    moving_south = avoid([[1.75, 0.0]], [0.2, -1.0])
    assert moving_north[1] > 0 and moving_south[1] < 0
    magnitude = 1 / 0.75 - 1 / 1.5
    assert np.allclose(moving_north, magnitude * np.array([-1, 1]) / math.sqrt(2))


def test_avoidance_clamps_clearance_inside_the_safety_radius():
    c = avoid([[0.5, 0.0]], [0.0, 0.0])
    assert np.all(np.isfinite(c)) and c[0] == pytest.approx(-(1 / 0.05 - 1 / 1.5))


def test_saturation_and_non_finite_guard():
    assert np.allclose(saturate(np.array([3.0, 4.0]), 1.0), [0.6, 0.8])
    assert np.allclose(saturate(np.array([0.3, 0.4]), 1.0), [0.3, 0.4])
    assert np.allclose(saturate(np.array([np.nan, 1.0]), 1.0), [0.0, 0.0])


def test_command_is_saturated_and_its_step_bounded_by_the_acceleration_limit():
    n, c = np.array([1.5, 0.0]), np.array([0.0, 0.5])
    assert np.allclose(horizontal_command(n, c, np.zeros(2), 1.0, 2.0, 0.05), [0.1 * 3 / 10**0.5, 0.1 / 10**0.5])
    assert np.allclose(horizontal_command(n, c, np.zeros(2), 1.0, 0.0, 0.05), [3 / 10**0.5, 1 / 10**0.5])  # no limit
    assert np.allclose(horizontal_command(n, c, np.zeros(2), 1.0, 2.0, 0.0), [3 / 10**0.5, 1 / 10**0.5])  # first tick
    assert np.allclose(horizontal_command(n, c, np.array([0.9, 0.0]), 1.0, 100.0, 0.05), [3 / 10**0.5, 1 / 10**0.5])
    assert horizontal_command(np.array([np.nan, 0.0]), c, np.array([0.5, 0.0]), 1.0, 2.0, 0.05) == (0.4, 0.0)


def test_altitude_hold_and_heading():
    assert vertical_speed(1.0, 2.0, 1.0, 0.5) == 0.5
    assert vertical_speed(2.1, 2.0, 1.0, 0.5) == pytest.approx(-0.1)
    assert heading("neighbours", 0.3, np.zeros(2), np.array([[0.0, 5.0], [0.0, 2.0]])) == pytest.approx(math.pi / 2)
    assert heading("motion", 0.3, np.array([-1.0, 0.0]), np.array([[0.0, 5.0]])) == pytest.approx(math.pi)
    assert heading("motion", 0.3, np.zeros(2), np.zeros((0, 2))) == 0.3


def test_scan_gives_one_point_per_obstacle_at_its_nearest_beam():
    angles = np.deg2rad(np.arange(0, 360, 1.0))
    ranges = np.full(angles.size, np.inf)
    ranges[10:20] = 3.0 + 0.01 * np.abs(np.arange(10, 20) - 14)   # nearest at 14°
    ranges[100:105] = 5.0
    ranges[[358, 359, 0, 1]] = [7.0, 6.9, 6.95, 7.0]              # straddles the seam
    scan = Scan(0.0, angles, ranges, 30.0)
    points = scan_obstacles_enu(scan, np.array([1.0, 2.0, 0.0]), 0.0, 0.3)
    assert len(points) == 3
    nearest = points[np.argmin(np.linalg.norm(points - [1, 2], axis=1))]
    assert np.allclose(nearest, [1 + 3 * math.cos(math.radians(14)), 2 + 3 * math.sin(math.radians(14))])
    # rotated with the pose: yaw 90° turns the forward beam to north
    rotated = scan_obstacles_enu(Scan(0.0, [0.0], [2.0], 30.0), np.zeros(3), math.pi / 2, 0.3)
    assert np.allclose(rotated, [[0.0, 2.0]], atol=1e-12)


def test_scan_without_returns_gives_no_obstacles():
    scan = Scan(0.0, [0.0, 0.1, 0.2], [np.inf, np.nan, 40.0], 30.0)
    assert scan_obstacles_enu(scan, np.zeros(3), 0.0, 0.3).shape == (0, 2)



def test_navigation_and_avoidance_are_the_same_wherever_the_drone_is():
    """Moving the drone, its goal, target, neighbours and obstacles by the same offset changes nothing."""
    offset = np.array([3.0, -7.0])
    goal, target = np.array([30.0, 4.0]), np.array([2.0, 9.0])
    neighbours, obstacles = np.array([[1.0, 3.5], [-2.0, 0.5]]), np.array([[1.2, 1.0], [-0.4, -1.3]])
    for p in (P0, offset):
        shift = p - P0
        informed = informed_navigation(p, goal + shift, 0.5, 1.2, 1.5)
        assert np.allclose(informed, 0.5 * 1.2 * 1.5 * goal / np.linalg.norm(goal))
        uninformed = uninformed_navigation(p, target + shift, neighbours + shift, 1.2, 1.5, 1.0, 4.0)
        assert np.allclose(uninformed, uninformed_navigation(P0, target, neighbours, 1.2, 1.5, 1.0, 4.0))
        assert uninformed[1] > 0 and np.linalg.norm(uninformed) < 1.8   # the neighbour ahead slows it
        c = avoidance_vector(p, obstacles + shift, np.array([0.3, 0.4]), 1.0, 1.5, 1.0, 0.05, 0.05)
        assert np.allclose(c, avoidance_vector(P0, obstacles, np.array([0.3, 0.4]), 1.0, 1.5, 1.0, 0.05, 0.05))
        assert np.linalg.norm(c) > 0


def test_heading_edges_and_a_height_without_an_estimate():
    # neighbours due east: the mean bearing has no north component and still defines the heading
    assert heading("neighbours", 0.3, np.array([0.0, 1.0]), np.array([[4.0, 0.0], [6.0, 0.0]])) == 0.0
    assert heading("motion", 0.3, np.array([0.1, 0.0]), np.zeros((0, 2))) == 0.3     # 0.1 m/s is not motion yet
    assert vertical_speed(math.nan, 2.0, 1.0, 0.5) == 0.0


def test_avoidance_reads_both_components_of_the_previous_command():
    # moving east at 0.5 m/s, a trunk to the east: the push turns to one side; a command of only its north
    # component (0.01 m/s) would be below the repulsion threshold and push straight back
    c = avoid([[1.75, 0.0]], [0.5, 0.01])
    assert c[0] < 0 and abs(c[1]) > 0.1


def test_horizontal_distances_ignore_the_height():
    positions = np.array([[6.0, -1.0, 9.0], [3.0, 3.0, -2.0]])
    assert horizontal_distances(positions, np.array([3.0, -1.0])).tolist() == [3.0, 4.0]
