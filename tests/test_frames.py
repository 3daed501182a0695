"""The ENU↔NED, FLU↔FRD and yaw conversions (drivers/frames.py) against hand-worked cases."""

import math

import numpy as np
import pytest

from drivers.frames import enu_to_ned, flu_to_frd, frd_to_flu, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu


def test_enu_to_ned_hand_cases():
    np.testing.assert_allclose(enu_to_ned([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])    # east is NED y
    np.testing.assert_allclose(enu_to_ned([0.0, 1.0, 0.0]), [1.0, 0.0, 0.0])    # north is NED x
    np.testing.assert_allclose(enu_to_ned([0.0, 0.0, 2.0]), [0.0, 0.0, -2.0])   # 2 m up is z = -2
    np.testing.assert_allclose(enu_to_ned([3.0, 4.0, 5.0]), [4.0, 3.0, -5.0])


def test_ned_to_enu_inverts_and_stacks():
    rng = np.random.default_rng(1)
    vectors = rng.normal(size=(20, 3))
    np.testing.assert_allclose(ned_to_enu(enu_to_ned(vectors)), vectors)
    np.testing.assert_allclose(enu_to_ned(vectors)[7], enu_to_ned(vectors[7]))


def test_flu_frd():
    np.testing.assert_allclose(flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])   # left is -right, up is -down
    np.testing.assert_allclose(frd_to_flu(flu_to_frd([0.3, -0.2, 0.1])), [0.3, -0.2, 0.1])


@pytest.mark.parametrize("yaw_enu, yaw_ned", [
    (0.0, math.pi / 2),            # facing east
    (math.pi / 2, 0.0),            # facing north
    (math.pi, -math.pi / 2),       # facing west
    (-math.pi / 2, -math.pi),      # facing south (wrapped to [-π, π))
    (math.pi / 4, math.pi / 4),    # north-east is the fixed point
])
def test_yaw_hand_cases(yaw_enu, yaw_ned):
    assert yaw_enu_to_ned(yaw_enu) == pytest.approx(yaw_ned)
    assert math.isclose(math.remainder(yaw_ned_to_enu(yaw_ned) - yaw_enu, 2 * math.pi), 0.0, abs_tol=1e-12)


def test_yaw_round_trip_and_range():
    for yaw in np.linspace(-10.0, 10.0, 101):
        ned = yaw_enu_to_ned(yaw)
        assert -math.pi <= ned < math.pi
        assert math.isclose(math.remainder(yaw_ned_to_enu(ned) - yaw, 2 * math.pi), 0.0, abs_tol=1e-9)


def test_yaw_matches_the_vector_conversion():
    """A heading and its unit vector convert consistently: the vector's NED angle is atan2(east, north)."""
    for yaw in np.linspace(-3.0, 3.0, 13):
        forward_ned = enu_to_ned([math.cos(yaw), math.sin(yaw), 0.0])
        assert math.isclose(math.remainder(math.atan2(forward_ned[1], forward_ned[0]) - yaw_enu_to_ned(yaw),
                                           2 * math.pi), 0.0, abs_tol=1e-9)
