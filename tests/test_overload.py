"""The overload rule (pacnav_onboard/supervisor/overload.py): a navigating command covers at most
`service.stale_share_of_clearance` of the clearance while its inputs are old."""

import math

import numpy as np
import pytest

from pacnav_onboard.core.messages import Scan, VelocityCommand
from pacnav_onboard.supervisor import overload
from tests.test_supervisor import CONFIG, GO, Drive, fly_to_navigating


def test_the_cap_is_the_share_of_the_clearance_over_the_exposure():
    exposure = overload.exposure_s(input_age_s=0.35, period_s=0.05, loop_late_s=0.1)
    assert exposure == pytest.approx(0.5)
    assert overload.speed_limit_m_s(2.0, exposure, 0.25) == pytest.approx(1.0)   # 1 m/s × 0.5 s = 25 % of 2 m
    assert overload.speed_limit_m_s(math.inf, exposure, 0.25) == math.inf
    assert overload.speed_limit_m_s(-0.1, exposure, 0.25) == 0.0


def test_clearance_is_the_nearest_scan_return_or_neighbour():
    scan = Scan(0.0, np.array([0.0, 1.0, 2.0]), np.array([np.inf, 2.5, 4.0]), 10.0)
    own = np.array([1.0, 1.0, 2.0])
    assert overload.clearance_m(scan, own, np.zeros((0, 3))) == 2.5
    assert overload.clearance_m(scan, own, np.array([[1.0, 3.0, 2.0], [4.0, 5.0, 2.0]])) == pytest.approx(2.0)
    assert overload.clearance_m(None, own, np.zeros((0, 3))) == math.inf


def test_limit_scales_the_horizontal_speed_and_keeps_the_rest():
    command = VelocityCommand(np.array([3.0, 4.0, 0.4]), 1.1)
    capped = overload.limit(command, 1.0)
    np.testing.assert_allclose(capped.velocity_enu_m_s, [0.6, 0.8, 0.4])
    assert capped.yaw_rad == 1.1
    assert overload.limit(command, 5.0) is command


def test_navigating_on_old_inputs_is_slowed_and_on_fresh_ones_is_not():
    drive = Drive()
    fly_to_navigating(drive)
    fresh = drive.tick(input_age_s=0.03, clearance_m=1.0)
    assert fresh.command is GO and fresh.health.speed_limit_m_s == pytest.approx(0.25 / 0.08)
    old = drive.tick(input_age_s=0.4, loop_late_s=0.05, clearance_m=1.0)   # exposure 0.4 + 0.05 + 0.05 s
    assert np.hypot(*old.command.velocity_enu_m_s[:2]) == pytest.approx(0.25 * 1.0 / 0.5)
    assert old.health.failsafe is None
    assert CONFIG.service.stale_share_of_clearance == 0.25
