"""Target candidates T_i[k] and the PACNav target choice (paper §III, eq. (1)–(2); docs/design.md §4)."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np

from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.messages import assembled


@dataclass(frozen=True, eq=False)
class CandidateInputs:
    """Per track (rows aligned with `track_ids`): what the three criteria look at."""

    track_ids: tuple[int, ...]
    distance_m: np.ndarray        # ‖p̌_ij − p_i‖
    newest_enu_m: np.ndarray      # [H_ij]_1, (n, 2)
    oldest_enu_m: np.ndarray      # oldest element of H_ij, (n, 2)
    element_count: np.ndarray     # |H_ij|


@dataclass(frozen=True, eq=False)
class TargetChoice:
    """T_i[k] as a mask over the tracks, every track's eq. (2) objective (meaningful on T_i[k]) and
    the row of j*, −1 when T_i[k] is empty."""

    mask: np.ndarray
    scores: np.ndarray
    row: int

    def candidate_scores(self, track_ids: tuple[int, ...]) -> CandidateScores:
        """The candidates' scores by track id (`track_ids` the rows' ids), as a read-only mapping."""
        return CandidateScores(track_ids, self.scores, self.mask)


class CandidateScores(Mapping):
    """Track id → eq. (2) objective of each candidate in T_i[k], in row order. The dictionary is built
    on first read: every follower makes one at every tick for its diagnostics, over every track it
    has, and in a 100-drone swarm building it was 3 % of an episode that nobody read."""

    __slots__ = ("_track_ids", "_scores", "_mask", "_dict")

    def __init__(self, track_ids: tuple[int, ...], scores: np.ndarray, mask: np.ndarray) -> None:
        self._track_ids, self._scores, self._mask = track_ids, scores, mask
        self._dict: dict[int, float] | None = None

    def _built(self) -> dict[int, float]:
        if self._dict is None:
            self._dict = {i: score for i, score, candidate in zip(self._track_ids, self._scores.tolist(),
                                                                  self._mask.tolist()) if candidate}
        return self._dict

    def __getitem__(self, track_id: int) -> float:
        return self._built()[track_id]

    def __iter__(self) -> Iterator[int]:
        return iter(self._built())

    def __len__(self) -> int:
        return len(self._built())

    def __repr__(self) -> str:
        return f"CandidateScores({self._built()!r})"


def choose_target(inputs: CandidateInputs, persistence: np.ndarray, similarity: np.ndarray,
                  proximity_radius_m: float, min_elements: int, previous_target_enu_m: np.ndarray | None,
                  followed_id: int | None, switching_margin: float) -> TargetChoice:
    """The candidates T_i[k] (criteria (i)–(iii)), their scores γ_ij + Σ_{l∈T\\j} σ_ijl and the target
    j* = argmax over T_i[k] (eq. (2)), keeping the followed drone unless another candidate beats it by
    the switching margin (plain argmax with margin 0).

    `similarity` has a zero diagonal (`path_metrics.path_similarity`), so the sum over T leaves j out.
    `followed_id` is the drone followed now (None when none is tracked): criterion (ii) exempts it."""
    followed = inputs.track_ids.index(followed_id) if followed_id in inputs.track_ids else -1
    has_previous = previous_target_enu_m is not None
    d_x, d_y = (float(previous_target_enu_m[0]), float(previous_target_enu_m[1])) if has_previous else (0.0, 0.0)
    mask, scores, row = _choose(
        np.asarray(inputs.distance_m, dtype=float), np.asarray(inputs.newest_enu_m, dtype=float),
        np.asarray(inputs.oldest_enu_m, dtype=float), np.asarray(inputs.element_count, dtype=np.int64),
        np.asarray(persistence, dtype=float), np.asarray(similarity, dtype=float), float(proximity_radius_m),
        int(min_elements), has_previous, d_x, d_y, followed, float(switching_margin))
    return assembled(TargetChoice, mask=mask, scores=scores, row=row)


@kernel
def _choose(distance_m, newest_enu_m, oldest_enu_m, element_count, persistence, similarity, proximity_radius_m,
            min_elements, has_previous, d_x, d_y, followed, switching_margin):
    mask = _candidate_mask(distance_m, newest_enu_m, oldest_enu_m, element_count, proximity_radius_m,
                           min_elements, has_previous, d_x, d_y, followed)
    scores = _candidate_scores(persistence, similarity, mask)
    best = _first_best(scores, mask)
    if best >= 0 and followed >= 0 and mask[followed] and scores[best] < scores[followed] + switching_margin:
        best = followed
    return mask, scores, best


@kernel
def _candidate_mask(distance_m, newest_enu_m, oldest_enu_m, element_count, proximity_radius_m, min_elements,
                    has_previous, d_x, d_y, followed):
    """(i) beyond the proximity radius R^f; (ii) not moving towards the previous target d_i[k−1], i.e.
    the newest element is not closer to it than the oldest (the followed drone is exempt; no previous
    target, no test); (iii) at least `min_elements` history elements."""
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


@kernel
def _first_best(scores, mask):
    """Row of the highest score among the candidates (the first one on a tie), −1 without candidates."""
    best = -1
    for j in range(scores.shape[0]):
        if mask[j] and (best < 0 or scores[j] > scores[best]):
            best = j
    return best
