"""The own-pose buffer: a time-ordered window of poses, looked up at a detection's or a scan's time."""

import numpy as np
import pytest

from pacnav_onboard.core.messages import OwnState
from pacnav_onboard.core.pose_buffer import PoseBuffer


def at(t_s, x_m, yaw_rad=0.0):
    return OwnState(t_s, [x_m, 0.0, 2.0], np.zeros(3), yaw_rad)


def x_at(poses, t_s):
    return float(poses.pose_at(t_s)[0][0])


def test_an_empty_buffer_has_no_pose():
    with pytest.raises(LookupError):
        PoseBuffer().pose_at(0.0)


def test_poses_older_than_the_span_are_dropped_and_the_span_itself_is_kept():
    poses = PoseBuffer()                     # 2 s
    for t in (0.0, 1.0, 2.0, 3.0):
        poses.add(at(t, 10.0 * t))
    assert x_at(poses, 0.0) == 10.0          # t = 0 is gone: clamped to the oldest kept, t = 1 (3 − 2)
    assert x_at(poses, 1.5) == pytest.approx(15.0)


def test_a_pose_with_the_same_time_replaces_the_last_and_an_older_one_is_ignored():
    poses = PoseBuffer()
    poses.add(at(1.0, 0.0))
    poses.add(at(1.0, 5.0))
    poses.add(at(0.5, -3.0))
    assert x_at(poses, 1.0) == 5.0 and x_at(poses, 0.5) == 5.0
    poses.add(at(2.0, 7.0, yaw_rad=0.5))
    position, yaw = poses.pose_at(1.5)
    assert position.tolist() == pytest.approx([6.0, 0.0, 2.0]) and yaw == pytest.approx(0.25)
    position, yaw = poses.pose_at(5.0)                  # beyond the newest: the newest
    assert position.tolist() == [7.0, 0.0, 2.0] and yaw == 0.5
