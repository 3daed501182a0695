"""The runner's per-drone tallies from pipeline diagnostics: time without a confirmed track, target
switches and losses (a followed track that vanishes without a switch), and the target offsets that turn
into who followed whom."""

import numpy as np
import pytest

from pacnav_onboard.core.messages import Track
from pacnav_onboard.core.pipeline import Diagnostics
from sim_bridge.recorder import PipelineRecorder
from tests.builders import track_set

DT = 0.05


def diagnostics(track_positions, target=None, switched=False, target_enu_m=None):
    """Diagnostics with confirmed tracks {id: (x, y)} and the given target."""
    tracks = track_set(Track(i, 0.0, np.array([x, y, 2.0]), np.zeros(3), np.eye(3))
                         for i, (x, y) in sorted(track_positions.items()))
    return Diagnostics(informed=False, target_id=target, target_enu_m=target_enu_m, target_switched=switched,
                       candidate_scores={}, track_count=len(tracks), obstacle_count=0,
                       navigation_enu_m_s=np.zeros(2), avoidance_enu_m_s=np.zeros(2), tracks=tracks)


def replay(sequence, drones=1):
    recorder = PipelineRecorder(drones, len(sequence), DT)
    for k, d in enumerate(sequence):
        recorder.record(k, 0, d, np.zeros(3))
    return recorder


def test_time_without_tracks_is_summed_per_drone():
    recorder = PipelineRecorder(2, 5, DT)
    for k in range(5):
        recorder.record(k, 0, diagnostics({} if k < 3 else {1: (1, 0)}), np.zeros(3))
        recorder.record(k, 1, diagnostics({1: (1, 0)}), np.zeros(3))
    assert recorder.times() == {"no_track": pytest.approx((3 * DT, 0.0))}


def test_a_followed_track_vanishing_without_a_switch_is_a_loss():
    both = {1: (5, 0), 2: (0, 5)}
    recorder = replay([diagnostics(both, 1), diagnostics({2: (0, 5)}, None), diagnostics({2: (0, 5)}, None),
                       diagnostics(both, 1)])      # taken up again: not a second loss
    assert recorder.losses.tolist() == [1] and recorder.forced_switches.tolist() == [0]


def test_a_vanishing_target_replaced_by_a_switch_is_no_loss():
    both = {1: (5, 0), 2: (0, 5)}
    recorder = replay([diagnostics(both, 1), diagnostics({2: (0, 5)}, 2, switched=True)])
    assert recorder.losses.tolist() == [0] and recorder.switches.tolist() == [1]
    assert recorder.forced_switches.tolist() == [1]


def test_a_switch_away_from_a_target_still_tracked_is_not_forced():
    both = {1: (5, 0), 2: (0, 5)}
    recorder = replay([diagnostics(both, 1), diagnostics(both, 2, switched=True)])
    assert recorder.switches.tolist() == [1] and recorder.forced_switches.tolist() == [0]


def test_a_target_dropped_while_still_tracked_and_no_target_are_no_losses():
    both = {1: (5, 0), 2: (0, 5)}
    recorder = replay([diagnostics(both, 1), diagnostics(both, None), diagnostics({}, None), diagnostics({}, None)])
    assert recorder.losses.tolist() == [0]


def test_a_target_named_without_a_track_is_lost_once():
    # a navigator that keeps aiming at a vanished track's last place: one loss, not one per tick
    recorder = replay([diagnostics({1: (5, 0)}, 1)] + [diagnostics({}, 1, target_enu_m=np.array([5.0, 0.0]))] * 3)
    assert recorder.losses.tolist() == [1]
    assert recorder.target_offsets_m[:, 0].tolist() == [[5.0, 0.0]] * 4


def test_target_offsets_are_the_tracks_position_minus_the_own_one():
    recorder = PipelineRecorder(2, 2, DT)
    recorder.record(0, 0, diagnostics({1: (5, 1), 2: (0, 5)}, 2, target_enu_m=np.array([9.0, 9.0])),
                    np.array([1.0, 1.0, 2.0]))
    recorder.record(0, 1, diagnostics({1: (5, 1)}), np.zeros(3))
    assert recorder.target_offsets_m[0, 0].tolist() == [-1.0, 4.0]      # the track, not the history sample
    assert np.isnan(recorder.target_offsets_m[0, 1]).all() and np.isnan(recorder.target_offsets_m[1]).all()
