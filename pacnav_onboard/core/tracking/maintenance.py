"""Maintenance: M-of-N confirmation, coasting and deletion (docs/design.md §5).

A track is confirmed after M hits in its last N processed frames; a tentative track that can no longer
reach M within N frames is deleted. A confirmed track coasts (is predicted without updates) through
dropouts until it has gone `delete_after_s` without an update. Identities are unique, so a stale copy
of an identity that was just seen elsewhere is deleted too, and so, as the last line of defence against
NaN, is every filter whose state stopped being finite.
"""

from __future__ import annotations

import math

import numpy as np

from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.tracking.columns import select


@kernel
def record_hits(hits, frames_seen, is_confirmed, updated, confirm_hits):
    """M-of-N bookkeeping, in place, for one processed frame: shift each track's hit window and record
    whether it was updated; confirm a tentative track with M hits among its last N frames. Returns the
    number confirmed and the tentative tracks that can no longer collect M hits in N frames."""
    n, window = hits.shape
    hopeless = np.zeros(n, dtype=np.bool_)
    confirmed = 0
    for k in range(n):
        count = 0
        for j in range(window - 1):
            hits[k, j] = hits[k, j + 1]
            count += hits[k, j]
        hits[k, window - 1] = updated[k]
        count += updated[k]
        frames_seen[k] += 1
        if is_confirmed[k]:
            continue
        if count >= confirm_hits:
            is_confirmed[k] = True
            confirmed += 1
        elif count + max(0, window - frames_seen[k]) < confirm_hits:
            hopeless[k] = True
    return confirmed, hopeless


@kernel
def stale_duplicates(identity, is_confirmed, updated):
    """The stale copies among the tracks (a mask). Identities are unique: when a confirmed track with
    identity k was updated in this frame, any other track labelled k that was *not* updated is a stale
    copy (the target was re-acquired after a jump the gate could not follow) and is deleted at once
    rather than coasting as a ghost. Tracks labelled k that were all updated in the same frame are
    kept: the data then really shows two. `updated` marks the tracks updated or started in this frame."""
    n = identity.shape[0]
    stale = np.zeros(n, dtype=np.bool_)
    for a in range(n):
        if updated[a] and is_confirmed[a] and identity[a] >= 0:
            for b in range(n):
                stale[b] = stale[b] or (not updated[b] and identity[b] == identity[a])
    return stale


@kernel
def survivors(x, P, hopeless, stale):
    """The tracks that stay (a mask): neither hopeless nor stale, with a finite filter."""
    n = x.shape[0]
    keep = np.empty(n, dtype=np.bool_)
    for k in range(n):
        # The sum is non-finite when any term is (or when it overflows, which is just as broken).
        keep[k] = not (hopeless[k] or stale[k]) and math.isfinite(x[k].sum() + P[k].sum())
    return keep


@kernel
def timed_out(last_update_s, t_s, delete_after_s):
    """The tracks (a mask) whose last update is more than `delete_after_s` before `t_s`: coasting ends."""
    return t_s - last_update_s > delete_after_s


@kernel
def without_timed_out(tracks, t_s, delete_after_s):
    """`tracks` without those that timed out by `t_s` (`timed_out`; None when there are none), and how
    many those are."""
    gone = timed_out(tracks.last_update_s, t_s, delete_after_s)
    count = np.count_nonzero(gone)
    if count == 0:
        return None, count
    return select(tracks, ~gone), count
