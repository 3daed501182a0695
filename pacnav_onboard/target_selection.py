"""Target candidates T_i[k] and the PACNav target choice (paper §III, eq. (1)–(2); DESIGN.md §4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
    mask = (inputs.distance_m > proximity_radius_m) & (inputs.element_count >= min_elements)
    if previous_target_enu_m is not None:
        newest = np.linalg.norm(inputs.newest_enu_m - previous_target_enu_m, axis=1)
        oldest = np.linalg.norm(inputs.oldest_enu_m - previous_target_enu_m, axis=1)
        converging = newest < oldest
        if followed_id is not None:
            converging &= np.array([i != followed_id for i in inputs.track_ids], dtype=bool)
        mask &= ~converging
    return mask


def candidate_scores(persistence: np.ndarray, similarity: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """γ_ij + Σ_{l∈T\\j} σ_ijl for every track j (meaningful where `mask`); eq. (2)'s objective.
    `similarity` has a zero diagonal, so the row sum over T already leaves j out."""
    return persistence + similarity[:, mask].sum(axis=1)


def select_target(track_ids: tuple[int, ...], scores: np.ndarray, mask: np.ndarray,
                  current_id: int | None, switching_margin: float) -> int | None:
    """j* = argmax over T_i[k] (eq. (2)), keeping the current target unless another beats it by the
    switching margin (plain argmax with margin 0). None when T_i[k] is empty."""
    if not mask.any():
        return None
    masked = np.where(mask, scores, -np.inf)
    best = int(np.argmax(masked))
    if current_id is not None and current_id in track_ids:
        current = track_ids.index(current_id)
        if mask[current] and masked[best] < masked[current] + switching_margin:
            return current_id
    return track_ids[best]
