"""Maintenance (pacnav_onboard/core/tracking/maintenance.py, docs/design.md §5): M-of-N confirmation,
timeouts, identity duplicates and broken filters against direct statements of the rules. The references
also serve tests/test_compiled.py."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from pacnav_onboard.core.tracking import maintenance
from pacnav_onboard.core.tracking.columns import TrackColumns


def reference_record_hits(hits, frames_seen, is_confirmed, updated, confirm_hits):
    """New (hits, frames_seen, is_confirmed), the number newly confirmed and the hopeless mask: each
    track's window of the last N frames gets this frame; a tentative track is confirmed with M hits in
    it, and hopeless when the frames it has left in its first N cannot bring M."""
    window = hits.shape[1]
    out_hits, out_seen, out_confirmed = hits.copy(), frames_seen + 1, is_confirmed.copy()
    hopeless, newly = np.zeros(len(hits), dtype=bool), 0
    for k in range(len(hits)):
        recent = deque(hits[k].tolist(), maxlen=window)
        recent.append(bool(updated[k]))
        out_hits[k] = list(recent)
        if is_confirmed[k]:
            continue
        frames_left = max(0, window - int(out_seen[k]))
        if sum(recent) >= confirm_hits:
            out_confirmed[k], newly = True, newly + 1
        elif sum(recent) + frames_left < confirm_hits:
            hopeless[k] = True
    return out_hits, out_seen, out_confirmed, newly, hopeless


def reference_stale_duplicates(identity, is_confirmed, updated):
    """Tracks not updated whose identity a confirmed, updated track carries."""
    seen = {int(i) for i, c, u in zip(identity, is_confirmed, updated) if u and c and i >= 0}
    return np.array([not u and int(i) in seen for i, u in zip(identity, updated)], dtype=bool)


def reference_survivors(x, P, hopeless, stale):
    return ~hopeless & ~stale & np.isfinite(x).all(axis=1) & np.isfinite(P).all(axis=(1, 2))


def test_m_of_n_window_confirms_and_gives_up():
    """M = 3 of N = 4: a track seen in frames 1, 2 and 4 is confirmed at 4; one seen only in frame 1 is
    hopeless at frame 3 (1 hit + 1 frame left < 3)."""
    hits, seen, confirmed = np.zeros((2, 4), dtype=bool), np.zeros(2, dtype=np.int64), np.zeros(2, dtype=bool)
    history = []
    for updated in ([True, True], [True, False], [False, False], [True, False]):
        newly, hopeless = maintenance.record_hits(hits, seen, confirmed, np.array(updated), 3)
        history.append((newly, hopeless.tolist(), confirmed.tolist()))
    assert history == [(0, [False, False], [False, False]), (0, [False, False], [False, False]),
                       (0, [False, True], [False, False]), (1, [False, True], [True, False])]
    assert hits[0].tolist() == [True, True, False, True] and seen.tolist() == [4, 4]


def test_record_hits_follows_its_rules_on_random_windows():
    rng = np.random.default_rng(3)
    for _ in range(300):
        n, window = int(rng.integers(0, 6)), int(rng.integers(1, 6))
        hits, seen = rng.random((n, window)) < 0.5, rng.integers(1, 8, n)
        confirmed, updated, m = rng.random(n) < 0.4, rng.random(n) < 0.6, int(rng.integers(1, window + 1))
        ref = reference_record_hits(hits, seen, confirmed, updated, m)
        newly, hopeless = maintenance.record_hits(hits, seen, confirmed, updated, m)
        assert (hits.tolist(), seen.tolist(), confirmed.tolist(), newly, hopeless.tolist()) == \
               (ref[0].tolist(), ref[1].tolist(), ref[2].tolist(), ref[3], ref[4].tolist())


def test_a_stale_copy_of_an_identity_seen_elsewhere_is_deleted_and_broken_filters_too():
    identity = np.array([3, 3, 3, -1, 5, 5])
    is_confirmed = np.array([True, False, True, True, False, True])
    updated = np.array([True, False, True, False, True, False])
    stale = maintenance.stale_duplicates(identity, is_confirmed, updated)
    # identity 3 was seen on two confirmed tracks (both kept) and not on track 1; 5 only on a tentative one
    assert stale.tolist() == reference_stale_duplicates(identity, is_confirmed, updated).tolist() == \
           [False, True, False, False, False, False]
    x, P = np.zeros((6, 6)), np.tile(np.eye(6), (6, 1, 1))
    x[4, 5], P[5, 2, 3] = np.nan, np.inf
    hopeless = np.array([False, False, True, False, False, False])
    assert maintenance.survivors(x, P, hopeless, stale).tolist() == \
           reference_survivors(x, P, hopeless, stale).tolist() == [True, False, False, True, False, False]


@pytest.mark.parametrize("now", [10.0, 10.5, 11.2])
def test_tracks_coast_until_the_timeout_then_are_deleted(now):
    tracks = TrackColumns(np.arange(1, 5), np.zeros((4, 6)), np.zeros((4, 6, 6)), np.array([9.0, 9.6, 10.0, 9.5]),
                          np.array([-1, 2, -1, 3]), np.ones((4, 2), dtype=bool), np.full(4, 5), np.ones(4, dtype=bool))
    remaining, count = maintenance.without_timed_out(tracks, now, 1.0)
    gone = now - tracks.last_update_s > 1.0
    assert maintenance.timed_out(tracks.last_update_s, now, 1.0).tolist() == gone.tolist()
    assert count == gone.sum()
    if count:
        for kept, column in zip(remaining, tracks):
            assert np.array_equal(kept, column[~gone])
    else:
        assert remaining is None
