"""Path persistence γ_ij and path similarity σ_ijl (paper §III, eq. (2); DESIGN.md §4).

Inputs are histories on the common grid of `path_history.PathHistories`: an array
`samples[track, slot, 2]`, slot 0 newest, NaN where a track has no sample. A displacement is the
vector from slot k+1 to slot k; it exists only where both samples exist, and one shorter than the
motion threshold is "no motion": its unit vector is zero, so it adds 0 to a mean of cosines instead of
an undefined angle.

Every metric reads the same displacements, so they are derived once per set of histories
(`path_steps`) and each metric is a few operations on them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
    samples = np.asarray(samples_enu_m, dtype=float)
    displacement = samples[:, :-1] - samples[:, 1:]
    valid = np.isfinite(displacement[:, :, 0] + displacement[:, :, 1])
    length = np.hypot(displacement[:, :, 0], displacement[:, :, 1])
    length[~valid] = 0.0
    moving = length > max(motion_threshold_m, 1e-12)
    units = np.zeros_like(displacement)
    np.divide(displacement, length[..., None], out=units, where=moving[..., None])
    finite = np.isfinite(samples[:, :, 0])
    rows = np.arange(samples.shape[0])
    newest = samples[rows, np.argmax(finite, axis=1)]
    oldest = samples[rows, samples.shape[1] - 1 - np.argmax(finite[:, ::-1], axis=1)]
    return PathSteps(units, valid, length, finite.sum(axis=1), newest, oldest)


def path_persistence(steps: PathSteps, min_elements: int = 3) -> np.ndarray:
    """γ_ij: mean cosine between consecutive displacements of each history.

    γ = (1/(m−2)) Σ_k ĥ_k · ĥ_{k+1} over the m−2 consecutive pairs of the m samples: straight flight
    → 1, reversal → −1, hovering → 0. Undefined below `min_elements` samples, where it is −1."""
    units = steps.units
    pair_valid = steps.valid[:, :-1] & steps.valid[:, 1:]
    # absent intervals have zero units, so they add nothing to the sum
    cosines = np.einsum("nkd,nkd->n", units[:, :-1], units[:, 1:])
    pairs = pair_valid.sum(axis=1)
    gamma = cosines / np.maximum(pairs, 1)
    return np.where((steps.element_count >= min_elements) & (pairs > 0), gamma, -1.0)


def path_straightness(steps: PathSteps) -> np.ndarray:
    """Net displacement over path length across each history, in [0, 1] (1 = straight, ≈0 = a loop).

    Not in the paper: a drone circling a trunk keeps a high step-to-step cosine, and this is what tells
    the loop apart (DESIGN.md §4, known pitfalls). Hovering (no path) counts as 0."""
    path_length = steps.length_m.sum(axis=1)
    net = np.nan_to_num(steps.newest_enu_m - steps.oldest_enu_m)
    net_length = np.hypot(net[:, 0], net[:, 1])
    straight = path_length > 1e-9
    return np.where(straight, np.minimum(net_length / np.where(straight, path_length, 1.0), 1.0), 0.0)


def path_similarity(steps: PathSteps) -> np.ndarray:
    """σ_ijl for all pairs: mean cosine between j's and l's displacements over the intervals both have.

    Aligned by time (the common grid), not by index. Pairs with no common interval get 0. The diagonal
    is set to 0 so that Σ_l σ_ijl over a candidate set can be a plain row sum."""
    units = steps.units                       # zero where an interval is absent
    n = units.shape[0]
    flat = units.reshape(n, units.shape[1] * 2)
    dots = flat @ flat.T
    valid = steps.valid.astype(float)
    common = valid @ valid.T
    sigma = np.divide(dots, common, out=np.zeros_like(dots), where=common > 0)
    np.fill_diagonal(sigma, 0.0)
    return sigma
