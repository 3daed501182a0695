"""Initiation: tentative tracks from the detections no track took (docs/design.md §5)."""

from __future__ import annotations

import numpy as np

from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.tracking.columns import TrackColumns
from pacnav_onboard.core.tracking.gating import compatible, mahalanobis
from pacnav_onboard.core.tracking.kalman import innovation


@kernel
def births(z, R, ids, assignment, allowed, gate_d2):
    """The detections that start tentative tracks (indices, ascending) and how many unassigned ones were
    suppressed instead, given each track's detection (`assignment`, -1 for none) and the gate mask.

    An unassigned detection starts a track unless it sits inside the gate of a track that was just
    updated or of a detection that just started one: such a detection is far likelier a duplicate or
    a reflection of that target than a second drone within the gate (drones keep a safety radius
    apart), and starting a track from it would confirm a ghost on top of a real neighbour. Detections
    are taken in frame order; a detection's gate is that of the track it starts (S = R_a + R_b,
    `kalman.innovation`), for compatible identities (`gating.compatible`)."""
    n_t, n_d = allowed.shape
    free = np.ones(n_d, dtype=np.bool_)
    for t in range(n_t):
        if assignment[t] >= 0:
            free[assignment[t]] = False
    born = np.empty(n_d, dtype=np.int64)
    started, suppressed = 0, 0
    for d in range(n_d):
        if not free[d]:
            continue
        duplicate = False
        for t in range(n_t):
            duplicate = duplicate or (assignment[t] >= 0 and allowed[t, d])
        for b in born[:started]:
            if not duplicate and compatible(ids[b], ids[d]):
                duplicate = mahalanobis(*innovation(z[b], R[b], z[d], R[d]), gate_d2)[0] <= gate_d2
        if duplicate:
            suppressed += 1
        else:
            born[started] = d
            started += 1
    return born[:started], suppressed


@kernel
def new_tracks(z, R, ids, t_s, next_id, window, confirm_hits, speed_var):
    """Tentative tracks at the detections (z, R, ids), with the next ids from `next_id`: at the filter
    time `t_s`, at rest, with each detection's position covariance and `speed_var` on each velocity
    component (a neighbour's speed is unknown at first sight, but bounded by what drones fly), one hit
    in the newest frame of their `window`, confirmed at once when M ≤ 1."""
    k = z.shape[0]
    x = np.zeros((k, 6))
    P = np.zeros((k, 6, 6))
    hits = np.zeros((k, window), dtype=np.bool_)
    for b in range(k):
        x[b, :3] = z[b]
        P[b, :3, :3] = R[b]
        for i in range(3, 6):
            P[b, i, i] = speed_var
        hits[b, window - 1] = True
    return TrackColumns(np.arange(next_id, next_id + k), x, P, np.full(k, t_s), np.maximum(ids, -1), hits,
                        np.ones(k, dtype=np.int64), np.full(k, confirm_hits <= 1, dtype=np.bool_))
