"""Path persistence γ_ij and path similarity σ_ijl (paper §III, eq. (2); DESIGN.md §4).

Inputs are histories on the common grid of `path_history.PathHistories`: an array
`samples[track, slot, 2]`, slot 0 newest, NaN where a track has no sample. A displacement is the
vector from slot k+1 to slot k; it exists only where both samples exist, and one shorter than the
motion threshold is "no motion": its unit vector is zero, so it adds 0 to a mean of cosines instead of
an undefined angle.
"""

from __future__ import annotations

import numpy as np


def unit_displacements(samples_enu_m: np.ndarray, motion_threshold_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per track and interval: the unit displacement (zero for no motion) and whether it exists.

    Returns (units (n, slots-1, 2), valid (n, slots-1) bool)."""
    displacement = samples_enu_m[:, :-1] - samples_enu_m[:, 1:]
    valid = np.isfinite(displacement).all(axis=2)
    length = np.linalg.norm(np.where(valid[..., None], displacement, 0.0), axis=2)
    moving = valid & (length > max(motion_threshold_m, 1e-12))
    units = np.zeros_like(displacement)
    np.divide(displacement, length[..., None], out=units, where=moving[..., None])
    return units, valid


def path_persistence(samples_enu_m: np.ndarray, motion_threshold_m: float, min_elements: int = 3) -> np.ndarray:
    """γ_ij: mean cosine between consecutive displacements of each history.

    γ = (1/(m−2)) Σ_k ĥ_k · ĥ_{k+1} over the m−2 consecutive pairs of the m samples: straight flight
    → 1, reversal → −1, hovering → 0. Undefined below `min_elements` samples, where it is −1."""
    units, valid = unit_displacements(samples_enu_m, motion_threshold_m)
    pair_valid = valid[:, :-1] & valid[:, 1:]
    cosines = np.einsum("nkd,nkd->nk", units[:, :-1], units[:, 1:])
    pairs = pair_valid.sum(axis=1)
    gamma = np.where(pair_valid, cosines, 0.0).sum(axis=1) / np.maximum(pairs, 1)
    elements = np.isfinite(samples_enu_m[:, :, 0]).sum(axis=1)
    return np.where((elements >= min_elements) & (pairs > 0), gamma, -1.0)


def path_straightness(samples_enu_m: np.ndarray) -> np.ndarray:
    """Net displacement over path length across each history, in [0, 1] (1 = straight, ≈0 = a loop).

    Not in the paper: a drone circling a trunk keeps a high step-to-step cosine, and this is what tells
    the loop apart (DESIGN.md §4, known pitfalls). Hovering (no path) counts as 0."""
    displacement = samples_enu_m[:, :-1] - samples_enu_m[:, 1:]
    valid = np.isfinite(displacement).all(axis=2)
    path_length = np.where(valid, np.linalg.norm(np.nan_to_num(displacement), axis=2), 0.0).sum(axis=1)
    newest, oldest = newest_and_oldest(samples_enu_m)
    has = np.isfinite(newest[:, 0])
    net = np.linalg.norm(np.nan_to_num(newest - oldest), axis=1)
    return np.where(has & (path_length > 1e-9), np.minimum(net / np.maximum(path_length, 1e-9), 1.0), 0.0)


def newest_and_oldest(samples_enu_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[H_ij]_1 and the oldest element of each history, (n, 2) each; NaN rows for empty histories."""
    finite = np.isfinite(samples_enu_m[:, :, 0])
    rows = np.arange(samples_enu_m.shape[0])
    newest = samples_enu_m[rows, np.argmax(finite, axis=1)]
    oldest = samples_enu_m[rows, samples_enu_m.shape[1] - 1 - np.argmax(finite[:, ::-1], axis=1)]
    return newest, oldest


def path_similarity(samples_enu_m: np.ndarray, motion_threshold_m: float) -> np.ndarray:
    """σ_ijl for all pairs: mean cosine between j's and l's displacements over the intervals both have.

    Aligned by time (the common grid), not by index. Pairs with no common interval get 0. The diagonal
    is set to 0 so that Σ_l σ_ijl over a candidate set can be a plain row sum."""
    units, valid = unit_displacements(samples_enu_m, motion_threshold_m)
    masked = np.where(valid[..., None], units, 0.0)
    dots = np.einsum("jkd,lkd->jl", masked, masked)
    common = valid.astype(float) @ valid.T.astype(float)
    sigma = np.divide(dots, common, out=np.zeros_like(dots), where=common > 0)
    np.fill_diagonal(sigma, 0.0)
    return sigma
