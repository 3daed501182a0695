"""Messages: shapes are checked with the field named, arrays are frozen, a TrackSet is its tracks."""

import numpy as np
import pytest

from pacnav_onboard.core.messages import NO_TRACKS, DetectionFrame, OwnState, Track, TrackSet
from pacnav_onboard.config.settings import TrackerSettings
from pacnav_onboard.core.tracking.tracker import Tracker
from tests.builders import track_set


def test_shape_errors_name_the_field():
    with pytest.raises(ValueError, match=r"covariances_m2: expected shape \(2, 3, 3\), got \(1, 3, 3\)"):
        DetectionFrame(0.0, np.zeros((2, 3)), np.zeros((1, 3, 3)), [-1, -1])
    with pytest.raises(ValueError, match=r"position_enu_m: expected shape \(3\), got \(2,\)"):
        OwnState(0.0, [1.0, 2.0], np.zeros(3), 0.0)
    with pytest.raises(ValueError, match=r"velocity_enu_m_s: expected shape \(1, 3\), got \(2, 3\)"):
        TrackSet((7,), [0.0], np.zeros((1, 3)), np.zeros((2, 3)), np.zeros((1, 3, 3)), [-1], [0.0])


def test_a_track_set_holds_its_tracks_row_by_row_read_only():
    a = Track(3, 1.0, np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.0, 0.0]), np.eye(3), identity=9, last_update_s=0.9)
    b = Track(5, 1.0, np.array([-1.0, 0.0, 2.0]), np.zeros(3), 2 * np.eye(3))
    tracks = track_set([a, b])
    assert len(tracks) == 2 and tracks.track_ids == (3, 5)
    assert tracks.position_enu_m.tolist() == [[1.0, 2.0, 3.0], [-1.0, 0.0, 2.0]]
    assert tracks.identities.tolist() == [9, -1]
    first, second = tracks
    assert (first.track_id, first.identity, first.last_update_s) == (3, 9, 0.9)
    assert second.position_covariance_m2.tolist() == (2 * np.eye(3)).tolist() and np.isnan(second.last_update_s)
    assert tracks[-1].track_id == 5
    with pytest.raises(ValueError):
        tracks.position_enu_m[0, 0] = 0.0
    assert len(track_set([])) == 0 and list(NO_TRACKS) == []


def test_the_trackers_set_is_frozen_and_not_shared_with_its_filters():
    tracker = Tracker(TrackerSettings(confirm_hits=1, confirm_window=1))
    tracker.process(DetectionFrame.isotropic(0.0, [[4.0, 0.0, 0.0]], 0.1), np.zeros(3), 0.0)
    tracks = tracker.confirmed(0.5)
    for column in (tracks.t_s, tracks.position_enu_m, tracks.velocity_enu_m_s, tracks.position_covariance_m2,
                   tracks.identities, tracks.last_update_s):
        assert not column.flags.writeable
    assert tracks.t_s.tolist() == [0.5] and tracks.position_enu_m[0].tolist() == pytest.approx([4.0, 0.0, 0.0])
    assert tracker.confirmed(0.5).position_enu_m is not tracks.position_enu_m


def test_an_assembled_value_has_the_fields_its_constructor_gives_and_refuses_a_missing_one():
    from pacnav_onboard.core.messages import assembled
    from pacnav_onboard.core.planning.navigator import NavigationDecision

    fields = dict(navigation_enu_m_s=np.array([1.0, 2.0]), target_id=4, target_enu_m=None, candidate_scores={4: 0.5},
                  mode="follow")
    fast, built = assembled(NavigationDecision, **fields), NavigationDecision(**fields)
    assert type(fast) is NavigationDecision and vars(fast) == vars(built)
    with pytest.raises(AttributeError):
        fast.target_id = 5                                   # as frozen as the constructor's
    with pytest.raises(TypeError, match=r"NavigationDecision: every field is needed, missing \['mode'\]"):
        assembled(NavigationDecision, **{k: v for k, v in fields.items() if k != "mode"})
