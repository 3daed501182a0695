"""Target candidates T_i[k] and the PACNav target choice (paper §III, eq. (1)–(2); DESIGN.md §4)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .compiled import kernel


@dataclass(frozen=True, eq=False)
class CandidateInputs:
    """Per track (rows aligned with `track_ids`): what the three criteria look at."""

    track_ids: tuple[int, ...]
    distance_m: np.ndarray        # ‖p̌_ij − p_i‖
    newest_enu_m: np.ndarray      # [H_ij]_1, (n, 2)
    oldest_enu_m: np.ndarray      # oldest element of H_ij, (n, 2)
    element_count: np.ndarray     # |H_ij|


def candidate_mask(inputs: CandidateInputs, proximity_radius_m: float, min_elements: int,
                   previous_target_enu_m: np.ndarray | None, followed_id: int | None) -> np.ndarray:
    """T_i[k] as a boolean mask over the tracks.

    (i) beyond the proximity radius R^f; (ii) not moving towards the previous target d_i[k−1], i.e.
    the newest element is not closer to it than the oldest (the drone currently followed is exempt; no
    previous target, no test); (iii) at least `min_elements` history elements."""
    followed = inputs.track_ids.index(followed_id) if followed_id in inputs.track_ids else -1
    has_previous = previous_target_enu_m is not None
    d_x, d_y = (float(previous_target_enu_m[0]), float(previous_target_enu_m[1])) if has_previous else (0.0, 0.0)
    return _candidate_mask(np.asarray(inputs.distance_m, dtype=float), np.asarray(inputs.newest_enu_m, dtype=float),
                           np.asarray(inputs.oldest_enu_m, dtype=float),
                           np.asarray(inputs.element_count, dtype=np.int64), float(proximity_radius_m),
                           int(min_elements), has_previous, d_x, d_y, followed)


@kernel
def _candidate_mask(distance_m, newest_enu_m, oldest_enu_m, element_count, proximity_radius_m, min_elements,
                    has_previous, d_x, d_y, followed):
    mask = np.zeros(distance_m.shape[0], dtype=np.bool_)
    for j in range(distance_m.shape[0]):
        if not (distance_m[j] > proximity_radius_m and element_count[j] >= min_elements):   # (i), (iii)
            continue
        if has_previous and j != followed and (                                              # (ii)
                math.hypot(newest_enu_m[j, 0] - d_x, newest_enu_m[j, 1] - d_y)
                < math.hypot(oldest_enu_m[j, 0] - d_x, oldest_enu_m[j, 1] - d_y)):
            continue
        mask[j] = True
    return mask


def candidate_scores(persistence: np.ndarray, similarity: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """γ_ij + Σ_{l∈T\\j} σ_ijl for every track j (meaningful where `mask`); eq. (2)'s objective.
    `similarity` has a zero diagonal, so the sum over T already leaves j out."""
    return _candidate_scores(np.asarray(persistence, dtype=float), np.asarray(similarity, dtype=float),
                             np.asarray(mask, dtype=np.bool_))


@kernel
def _candidate_scores(persistence, similarity, mask):
    scores = np.empty(persistence.shape[0])
    for j in range(persistence.shape[0]):
        similar = 0.0
        for l in range(persistence.shape[0]):
            if mask[l]:
                similar += similarity[j, l]
        scores[j] = persistence[j] + similar
    return scores


def select_target(track_ids: tuple[int, ...], scores: np.ndarray, mask: np.ndarray,
                  current_id: int | None, switching_margin: float) -> int | None:
    """j* = argmax over T_i[k] (eq. (2)), keeping the current target unless another beats it by the
    switching margin (plain argmax with margin 0). None when T_i[k] is empty."""
    best = _first_best(np.asarray(scores, dtype=float), np.asarray(mask, dtype=np.bool_))
    if best < 0:
        return None
    if current_id is not None and current_id in track_ids:
        current = track_ids.index(current_id)
        if mask[current] and scores[best] < scores[current] + switching_margin:
            return current_id
    return track_ids[best]


@kernel
def _first_best(scores, mask):
    """Row of the highest score among the candidates (the first one on a tie), −1 without candidates."""
    best = -1
    for j in range(scores.shape[0]):
        if mask[j] and (best < 0 or scores[j] > scores[best]):
            best = j
    return best
