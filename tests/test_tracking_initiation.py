"""Initiation (pacnav_onboard/core/tracking/initiation.py, docs/design.md §5) against a direct statement
of its rules with NumPy's d². The references also serve tests/test_compiled.py."""

from __future__ import annotations

import numpy as np

from pacnav_onboard.core.tracking import initiation
from tests.test_tracking_gating import chi2_quantile_3, reference_compatible, reference_d2_logdet


def reference_births(z, R, ids, assignment, allowed, gate_d2):
    """In frame order, each detection no track took starts a track, unless a track updated in this frame
    gates it or a detection that started a track earlier in the frame (as a track: x = z, P = R) has a
    compatible identity and d² ≤ gate against it; those are suppressed."""
    taken = set(assignment[assignment >= 0].tolist())
    updated = assignment >= 0
    born, suppressed = [], 0
    for d in range(len(z)):
        if d in taken:
            continue
        duplicate = bool(np.any(allowed[updated, d]))
        for b in born:
            pair = reference_d2_logdet(np.concatenate([z[b], np.zeros(3)]), np.pad(R[b], (0, 3)), z[d], R[d])
            duplicate = duplicate or (reference_compatible(ids[b], ids[d]) and pair is not None and pair[0] <= gate_d2)
        if duplicate:
            suppressed += 1
        else:
            born.append(d)
    return np.array(born, dtype=np.int64), suppressed


def reference_new_tracks(z, R, ids, t_s, next_id, window, confirm_hits, speed_var):
    """Rows at rest at the detections: P = diag(R, speed_var I), one hit in the newest slot, numbered on
    from `next_id`, unlabelled where the identity is unknown."""
    k = len(z)
    P = np.zeros((k, 6, 6))
    P[:, :3, :3] = R
    P[:, 3:, 3:] = speed_var * np.eye(3)
    hits = np.zeros((k, window), dtype=bool)
    hits[:, -1] = True
    return (next_id + np.arange(k), np.hstack([z, np.zeros((k, 3))]), P, np.full(k, t_s), np.where(ids < 0, -1, ids),
            hits, np.ones(k, dtype=np.int64), np.full(k, confirm_hits <= 1))


def test_new_tracks_start_at_rest_at_their_detections():
    rng = np.random.default_rng(2)
    z, R, ids = rng.normal(0, 3, (3, 3)), np.stack([np.eye(3) * v for v in (0.01, 0.02, 0.03)]), np.array([-4, 2, -1])
    for confirm_hits in (1, 3):
        got = initiation.new_tracks(z, R, ids, 7.5, 11, 4, confirm_hits, 4.0)
        for a, b in zip(got, reference_new_tracks(z, R, ids, 7.5, 11, 4, confirm_hits, 4.0)):
            assert a.dtype.kind == np.asarray(b).dtype.kind and np.array_equal(a, b)


def test_a_second_detection_of_an_updated_track_or_a_new_one_is_suppressed():
    gate_d2 = chi2_quantile_3(0.999)
    R = np.tile(np.eye(3) * 0.01, (5, 1, 1))
    z = np.array([[0.0, 0, 0], [0.05, 0, 0], [3.0, 0, 0], [3.05, 0, 0], [3.05, 0, 0]])
    ids = np.array([-1, -1, -1, -1, 4])
    assignment = np.array([0])                       # one track, updated with detection 0
    allowed = np.array([[True, True, False, False, False]])
    born, suppressed = initiation.births(z, R, ids, assignment, allowed, gate_d2)
    # 1 sits in the updated track's gate; 3 is 5 cm from 2, which starts a track; 4 as well, and its
    # identity is compatible with 2's unknown one.
    assert born.tolist() == [2] and suppressed == 3
    ref_born, ref_suppressed = reference_births(z, R, ids, assignment, allowed, gate_d2)
    assert ref_born.tolist() == [2] and ref_suppressed == 3
    ids = np.array([-1, -1, 5, -1, 4])                # 4 now differs from 2: another drone
    born, suppressed = initiation.births(z, R, ids, assignment, allowed, gate_d2)
    assert born.tolist() == [2, 4] and suppressed == 2


def test_births_follow_their_rules_on_random_frames():
    rng = np.random.default_rng(9)
    gate_d2 = chi2_quantile_3(0.999)
    for _ in range(200):
        n_t, n_d = int(rng.integers(0, 4)), int(rng.integers(0, 8))
        z = rng.normal(0.0, 0.3, (n_d, 3))
        a = rng.normal(0.0, 0.1, (n_d, 3, 3))
        R = a @ np.swapaxes(a, 1, 2) + 0.001 * np.eye(3)
        ids = rng.choice([-1, -1, 1, 2], n_d)
        allowed = rng.random((n_t, n_d)) < 0.3
        assignment = np.full(n_t, -1, dtype=np.int64)
        for t in range(n_t):   # some allowed pair of each track, one-to-one
            free = [d for d in np.flatnonzero(allowed[t]) if d not in assignment]
            if free and rng.random() < 0.7:
                assignment[t] = rng.choice(free)
        got = initiation.births(z, R, ids, assignment, allowed, gate_d2)
        ref = reference_births(z, R, ids, assignment, allowed, gate_d2)
        assert got[0].tolist() == ref[0].tolist() and got[1] == ref[1]
