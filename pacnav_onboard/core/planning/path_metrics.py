"""Path persistence γ_ij and path similarity σ_ijl (paper §III, eq. (2); docs/design.md §4).

Inputs are histories on the common grid of `path_history.PathHistories`: an array
`samples[track, slot, 2]`, slot 0 newest, NaN where a track has no sample. A displacement is the
vector from slot k+1 to slot k; it exists only where both samples exist, and one shorter than the
motion threshold is "no motion": its unit vector is zero, so it adds 0 to a mean of cosines instead of
an undefined angle.

Every metric reads the same displacements, so they are derived once per set of histories
(`path_steps`) and each metric is one pass over them. The passes are compiled loops (`compiled.kernel`):
on a dozen histories of nine samples, NumPy's per-call overhead was the whole cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pacnav_onboard.core.compiled import kernel


@dataclass(frozen=True, eq=False)
class PathSteps:
    """The displacements of n histories and what the metrics need of them (rows = tracks)."""

    units: np.ndarray          # (n, slots-1, 2) unit displacement, zero where absent or no motion
    valid: np.ndarray          # (n, slots-1) bool: both ends of the interval exist
    length_m: np.ndarray       # (n, slots-1) displacement length, 0 where absent
    element_count: np.ndarray  # (n,) |H_ij|
    newest_enu_m: np.ndarray   # (n, 2) [H_ij]_1, NaN rows for empty histories
    oldest_enu_m: np.ndarray   # (n, 2) the oldest element, NaN rows for empty histories


def path_steps(samples_enu_m: np.ndarray, motion_threshold_m: float) -> PathSteps:
    """Displacements, their validity, lengths and units, and the history ends, of `samples` (n, slots, 2)."""
    samples = np.ascontiguousarray(samples_enu_m, dtype=float)
    return PathSteps(*_path_steps(samples, max(float(motion_threshold_m), 1e-12)))


@kernel
def _path_steps(samples, motion_threshold_m):
    n, slots = samples.shape[0], samples.shape[1]
    units = np.zeros((n, slots - 1, 2))
    valid = np.zeros((n, slots - 1), dtype=np.bool_)
    length = np.zeros((n, slots - 1))
    count = np.zeros(n, dtype=np.int64)
    newest = np.full((n, 2), np.nan)
    oldest = np.full((n, 2), np.nan)
    for j in range(n):
        for k in range(slots):
            if math.isfinite(samples[j, k, 0]):
                if count[j] == 0:
                    newest[j] = samples[j, k]
                oldest[j] = samples[j, k]
                count[j] += 1
        for k in range(slots - 1):
            d_x, d_y = samples[j, k, 0] - samples[j, k + 1, 0], samples[j, k, 1] - samples[j, k + 1, 1]
            if not math.isfinite(d_x + d_y):
                continue
            valid[j, k] = True
            length[j, k] = math.hypot(d_x, d_y)
            if length[j, k] > motion_threshold_m:
                units[j, k, 0], units[j, k, 1] = d_x / length[j, k], d_y / length[j, k]
    return units, valid, length, count, newest, oldest


def path_persistence(steps: PathSteps, min_elements: int = 3) -> np.ndarray:
    """γ_ij: mean cosine between consecutive displacements of each history.

    γ = (1/(m−2)) Σ_k ĥ_k · ĥ_{k+1} over the m−2 consecutive pairs of the m samples: straight flight
    → 1, reversal → −1, hovering → 0. Undefined below `min_elements` samples, where it is −1."""
    return _path_persistence(steps.units, steps.valid, steps.element_count, int(min_elements))


@kernel
def _path_persistence(units, valid, element_count, min_elements):
    n, intervals = valid.shape
    gamma = np.full(n, -1.0)
    for j in range(n):
        cosines, pairs = 0.0, 0
        for k in range(intervals - 1):
            # absent intervals have zero units, so they add nothing to the sum
            cosines += units[j, k, 0] * units[j, k + 1, 0] + units[j, k, 1] * units[j, k + 1, 1]
            pairs += valid[j, k] and valid[j, k + 1]
        if element_count[j] >= min_elements and pairs > 0:
            gamma[j] = cosines / pairs
    return gamma


def path_straightness(steps: PathSteps) -> np.ndarray:
    """Net displacement over path length across each history, in [0, 1] (1 = straight, ≈0 = a loop).

    Not in the paper: a drone circling a trunk keeps a high step-to-step cosine, and this is what tells
    the loop apart (docs/design.md §4, known pitfalls). Hovering (no path) counts as 0."""
    return _path_straightness(steps.length_m, steps.newest_enu_m, steps.oldest_enu_m)


@kernel
def _path_straightness(length_m, newest_enu_m, oldest_enu_m):
    n = length_m.shape[0]
    straightness = np.zeros(n)
    for j in range(n):
        path_length = length_m[j].sum()
        net_length = math.hypot(newest_enu_m[j, 0] - oldest_enu_m[j, 0], newest_enu_m[j, 1] - oldest_enu_m[j, 1])
        if path_length > 1e-9 and math.isfinite(net_length):
            straightness[j] = min(net_length / path_length, 1.0)
    return straightness


def path_similarity(steps: PathSteps) -> np.ndarray:
    """σ_ijl for all pairs: mean cosine between j's and l's displacements over the intervals both have.

    Aligned by time (the common grid), not by index. Pairs with no common interval get 0. The diagonal
    is set to 0 so that Σ_l σ_ijl over a candidate set can be a plain row sum."""
    return _path_similarity(steps.units, steps.valid)


@kernel
def _path_similarity(units, valid):
    n, intervals = valid.shape
    sigma = np.zeros((n, n))
    for j in range(n):
        for l in range(j + 1, n):
            dots, common = 0.0, 0
            for k in range(intervals):
                # zero units where an interval is absent
                dots += units[j, k, 0] * units[l, k, 0] + units[j, k, 1] * units[l, k, 1]
                common += valid[j, k] and valid[l, k]
            if common > 0:
                sigma[j, l] = sigma[l, j] = dots / common
    return sigma


def carried(steps: PathSteps, persistence: np.ndarray, similarity: np.ndarray,
            carried_rows: np.ndarray) -> tuple[PathSteps, np.ndarray, np.ndarray]:
    """The displacements, a persistence and the similarity of histories that are, row by row, a row of
    the ones these were computed for (`carried_rows`, its index) with the same samples, or new and
    empty (−1): what `path_steps` and the metrics would give them, taken from before instead of
    recomputed (an empty history has no displacement, persistence −1 and similarity 0; the loop-aware
    persistence of `pacnav` is −1 there too). Tracks come and go between the sampling instants at
    almost every tick of a large swarm, and σ is quadratic in the tracks."""
    (units, valid, length, count, newest, oldest), gamma, sigma = _carried(
        steps.units, steps.valid, steps.length_m, steps.element_count, steps.newest_enu_m, steps.oldest_enu_m,
        persistence, similarity, np.ascontiguousarray(carried_rows, dtype=np.int64))
    return PathSteps(units, valid, length, count, newest, oldest), gamma, sigma


@kernel
def _carried(units, valid, length, count, newest, oldest, persistence, similarity, rows):
    n = rows.shape[0]
    out_units = np.zeros((n,) + units.shape[1:])
    out_valid = np.zeros((n, valid.shape[1]), dtype=np.bool_)
    out_length = np.zeros((n, length.shape[1]))
    out_count = np.zeros(n, dtype=np.int64)
    out_newest = np.full((n, 2), np.nan)
    out_oldest = np.full((n, 2), np.nan)
    gamma = np.full(n, -1.0)
    sigma = np.zeros((n, n))
    for j in range(n):
        r = rows[j]
        if r < 0:
            continue
        out_units[j], out_valid[j], out_length[j] = units[r], valid[r], length[r]
        out_count[j], out_newest[j], out_oldest[j], gamma[j] = count[r], newest[r], oldest[r], persistence[r]
        for l in range(n):
            if rows[l] >= 0:
                sigma[j, l] = similarity[r, rows[l]]
    return (out_units, out_valid, out_length, out_count, out_newest, out_oldest), gamma, sigma
