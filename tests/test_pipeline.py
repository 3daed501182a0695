"""The pipeline end to end on scripted neighbours: target choice, informed slow-down, criterion (ii)
with a lost target, detections rotated with the pose at their timestamp."""

import math

import numpy as np
import pytest

from pacnav_onboard.core.messages import DetectionFrame, OwnState
from pacnav_onboard.core.pipeline import Pipeline
from pacnav_onboard.config.settings import OnboardConfig
from pacnav_onboard.config.schema import from_mapping

DT = 0.05


def fly(pipeline, own_at, neighbours_at, seconds, start_s=0.0, noise_m=0.0, seed=0):
    """Step the pipeline with the drone's own pose and the neighbours' world positions given as
    functions of time (own frame = world frame here). `neighbours_at(t)` returns (n, 3) or (0, 3)."""
    rng = np.random.default_rng(seed)
    out = None
    for k in range(int(round(seconds / DT))):
        t = start_s + k * DT
        position, yaw = own_at(t)
        own = OwnState(t, position, [0, 0, 0], yaw)
        world = np.asarray(neighbours_at(t), float).reshape(-1, 3)
        rotation = np.array([[math.cos(yaw), math.sin(yaw), 0], [-math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        body = (world - position) @ rotation.T + rng.normal(0, noise_m, world.shape)
        out = pipeline.step(own, [DetectionFrame.isotropic(t, body, max(noise_m, 0.05))], None, t)
    return out


def hover(t):
    return np.array([0.0, 0.0, 2.0]), 0.0


def test_follower_elects_the_persistent_neighbour():
    straight = lambda t: [8.0 + 0.8 * t, 4.0, 2.0]
    zigzag = lambda t: [-8.0, -4.0 + 2.0 * math.sin(2 * math.pi * t / 1.0), 2.0]
    pipeline = Pipeline(OnboardConfig())
    out = fly(pipeline, hover, lambda t: [straight(t), zigzag(t)], 5.0, noise_m=0.05)
    d = out.diagnostics
    track_at = {t.track_id: t.position_enu_m for t in d.tracks}
    chosen = track_at[d.target_id]
    assert np.linalg.norm(chosen[:2] - np.array(straight(4.95))[:2]) < 1.0
    assert d.candidate_scores[d.target_id] == max(d.candidate_scores.values())
    # d_i[k] is the newest history element: at most one sample interval (0.5 s · 0.8 m/s) behind
    assert np.linalg.norm(d.target_enu_m - np.array(straight(4.95))[:2]) < 0.6
    assert out.command.velocity_enu_m_s[0] > 0.5          # heading after it


def test_informed_drone_slows_down_with_mean_neighbour_distance():
    """Eq. (5) alone: without the cohesion pull and the regroup, which would also act here."""
    config = from_mapping(OnboardConfig, {"mission": {"goal_enu_m": [100.0, 0.0]},
                                          "planner": {"cohesion": False, "informed_regroup": False}})
    near = fly(Pipeline(config), hover, lambda t: [[-1.0, 2.0, 2.0], [-1.0, -2.0, 2.0]], 3.0)
    far = fly(Pipeline(config), hover, lambda t: [[-10.0, 0.0, 2.0]], 3.0)
    alone = fly(Pipeline(config), hover, lambda t: np.zeros((0, 3)), 3.0)
    speed = lambda out: float(np.linalg.norm(out.command.velocity_enu_m_s[:2]))
    # K^n · lookahead = 1.8 m/s: near → factor 1 − 2.24/8 = 0.72 → saturated at 1.0; far → floor V^m = 0.3
    assert speed(near) == pytest.approx(1.0, abs=1e-6)
    assert speed(far) == pytest.approx(0.3 * 1.8, rel=1e-3)
    assert speed(alone) == pytest.approx(0.3 * 1.8, rel=1e-3)
    assert near.diagnostics.informed and near.command.velocity_enu_m_s[0] > 0


def lost_target_case(faithful):
    """The followed drone A vanishes; B keeps flying the same way, towards A's last position."""
    config = from_mapping(OnboardConfig, {"planner": {"faithful": faithful}})
    pipeline = Pipeline(config)
    a = lambda t: [10.0 + 0.8 * t, 0.0, 2.0]
    b = lambda t: [-6.0 + 0.8 * t, 6.0, 2.0]
    first = fly(pipeline, hover, lambda t: [a(t)], 4.0)
    a_id = first.diagnostics.target_id
    both = fly(pipeline, hover, lambda t: [a(t), b(t)], 3.0, start_s=4.0)
    assert both.diagnostics.target_id == a_id
    return fly(pipeline, hover, lambda t: [b(t)], 3.0, start_s=7.0)


def test_criterion_ii_against_a_lost_target_holds_with_the_faithful_rules():
    out = lost_target_case(faithful=True)
    assert out.diagnostics.target_id is None
    assert np.linalg.norm(out.command.velocity_enu_m_s[:2]) < 1e-6


def test_criterion_ii_only_while_tracked_lets_the_drone_follow_on():
    out = lost_target_case(faithful=False)
    (b_track,) = out.diagnostics.tracks
    assert out.diagnostics.target_id == b_track.track_id
    towards_b = b_track.position_enu_m[:2] / np.linalg.norm(b_track.position_enu_m[:2])
    assert out.command.velocity_enu_m_s[:2] @ towards_b > 0.5


def test_detections_are_rotated_with_the_pose_at_their_timestamp():
    """The drone yaws at 1 rad/s; frames arrive 0.2 s late. Using the current yaw would misplace a
    neighbour 6 m away by 6 · 0.2 = 1.2 m."""
    pipeline = Pipeline(OnboardConfig())
    neighbour = np.array([3.0, 5.0, 2.0])
    out = None
    for k in range(60):
        t = k * DT
        captured = t - 0.2
        yaw_then = captured * 1.0
        if captured >= 0:
            rot = np.array([[math.cos(yaw_then), math.sin(yaw_then), 0], [-math.sin(yaw_then), math.cos(yaw_then), 0], [0, 0, 1]])
            frames = [DetectionFrame.isotropic(captured, rot @ (neighbour - [0, 0, 2.0]), 0.05)]
        else:
            frames = []
        out = pipeline.step(OwnState(t, [0, 0, 2.0], [0, 0, 0], t * 1.0), frames, None, t)
    (track,) = out.diagnostics.tracks
    assert np.linalg.norm(track.position_enu_m - neighbour) < 0.15


def test_target_switches_are_reported():
    pipeline = Pipeline(from_mapping(OnboardConfig, {"planner": {"switching_margin": 0.0}}))
    a = lambda t: [10.0 + 0.8 * t, 0.0, 2.0]
    b = lambda t: [-10.0, 8.0 + 0.8 * t, 2.0]
    fly(pipeline, hover, lambda t: [a(t)], 3.0)
    switched = []
    for k in range(80):   # A disappears, only B remains: exactly one switch
        t = 3.0 + k * DT
        own = OwnState(t, [0, 0, 2.0], [0, 0, 0], 0.0)
        out = pipeline.step(own, [DetectionFrame.isotropic(t, np.array([b(t)]) - [0, 0, 2.0], 0.05)], None, t)
        switched.append(out.diagnostics.target_switched)
    assert sum(switched) == 1


def test_frames_from_the_future_are_rejected_and_do_not_block_real_ones():
    pipeline = Pipeline(OnboardConfig())
    own = lambda t: OwnState(t, [0, 0, 2.0], [0, 0, 0], 0.0)
    out = pipeline.step(own(0.0), [DetectionFrame.isotropic(50.0, [[5.0, 0, 0]], 0.05)], None, 0.0)
    assert out.diagnostics.rejected_detections == {"future_frame": 1}
    for k in range(1, 10):
        t = k * DT
        out = pipeline.step(own(t), [DetectionFrame.isotropic(t, [[5.0, 0, 0]], 0.05)], None, t)
    assert out.diagnostics.track_count == 1


def test_pose_buffer_interpolates_between_poses_and_returns_a_stored_pose_exactly():
    from pacnav_onboard.core.pose_buffer import PoseBuffer

    poses = PoseBuffer()
    for k, yaw in enumerate([3.0, -3.0, -2.9]):       # the yaw crosses ±π between the first two
        poses.add(OwnState(0.1 * k, [0.1 * k, 1.0 / 3.0, 2.0], np.zeros(3), yaw))
    position, yaw = poses.pose_at(0.05)
    assert position.tolist() == pytest.approx([0.05, 1.0 / 3.0, 2.0]) and yaw == pytest.approx(3.0 + 0.5 * (2 * math.pi - 6.0))
    position, yaw = poses.pose_at(0.1)
    assert position.tolist() == [0.1, 1.0 / 3.0, 2.0] and yaw == -3.0
    assert poses.pose_at(-1.0)[1] == 3.0 and poses.pose_at(9.0)[1] == -2.9   # clamped outside the buffer
