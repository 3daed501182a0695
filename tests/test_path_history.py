"""H_ij on a common time grid: resampling, window, lost tracks lose their history."""

import numpy as np

from pacnav_onboard.core.messages import Track
from pacnav_onboard.core.planning.path_history import PathHistories
from tests.builders import track_set


def history(h, track_id):
    """H_ij: the track's samples newest first, without the missing slots."""
    samples = h.positions((track_id,))[0]
    return samples[np.isfinite(samples[:, 0])]


def track(track_id, x, y=0.0):
    return Track(track_id, 0.0, np.array([x, y, 0.0]), np.zeros(3), np.eye(3))


def tracks(*each):
    return track_set(each)


def test_samples_on_the_grid_newest_first_within_the_window():
    h = PathHistories(window_s=2.0, sample_s=0.5)
    for k in range(61):                       # 3 s at 20 Hz, flying +x at 1 m/s
        t = k * 0.05
        h.update(tracks(track(1, t)), t)
    samples = history(h, 1)
    assert samples.shape == (5, 2)            # 2 s window / 0.5 s → 5 grid instants
    assert np.allclose(samples[:, 0], [3.0, 2.5, 2.0, 1.5, 1.0])


def test_histories_are_aligned_by_time_across_tracks():
    h = PathHistories(window_s=2.0, sample_s=0.5)
    for k in range(41):
        t = k * 0.05
        h.update(tracks(track(1, t), *((track(2, 10 + t),) if t >= 1.0 else ())), t)
    both = h.positions((1, 2))
    assert np.isfinite(both[1, :3, 0]).all() and np.isnan(both[1, 3:, 0]).all()
    assert np.allclose(both[0, :3, 0] + 10, both[1, :3, 0])     # same slot = same instant
    assert np.isfinite(both[:, :, 0]).sum(axis=1).tolist() == [5, 3]


def test_a_lost_track_loses_its_history_and_a_new_one_starts_empty():
    h = PathHistories(window_s=2.0, sample_s=0.5)
    for k in range(41):
        h.update(tracks(track(1, k * 0.05)), k * 0.05)
    version = h.version
    h.update(tracks(), 2.05)
    assert h.track_ids == () and h.version != version
    h.update(tracks(track(1, 0.0)), 2.5)
    assert history(h, 1).shape == (1, 2)


def test_skipped_epochs_leave_gaps_not_stale_copies():
    h = PathHistories(window_s=2.0, sample_s=0.5)
    h.update(tracks(track(1, 0.0)), 0.0)
    h.update(tracks(track(1, 1.0)), 1.0)          # the 0.5 s instant was never seen
    samples = h.positions((1,))[0]
    assert np.allclose(samples[0], [1.0, 0.0]) and np.isnan(samples[1, 0]) and np.allclose(samples[2], [0.0, 0.0])


def test_carried_rows_name_each_rows_row_before_a_change_of_tracks_and_minus_one_for_new_ones():
    h = PathHistories(window_s=2.0, sample_s=0.5)
    h.update(tracks(track(1, 0.0), track(2, 1.0), track(3, 2.0)), 0.0)
    samples, versions = h.positions().copy(), (h.sample_version, h.membership_version)
    h.update(tracks(track(1, 0.1), track(3, 2.1), track(4, 3.0)), 0.2)   # between grid instants
    assert (h.sample_version, h.membership_version) == (versions[0], versions[1] + 1)
    assert h.carried_rows.tolist() == [0, 2, -1]
    now = h.positions()
    np.testing.assert_array_equal(now[:2], samples[[0, 2]])                # the same samples, moved row
    assert np.isnan(now[2]).all()                                          # the new track has none yet
    h.update(tracks(track(1, 0.6), track(3, 2.6), track(4, 3.6)), 0.5)   # a grid instant, same tracks
    assert (h.sample_version, h.membership_version) == (versions[0] + 1, versions[1] + 1)
