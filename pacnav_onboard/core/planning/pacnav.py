"""The PACNav navigator: target selection by path persistence and similarity, then the navigation
vector (paper §III; docs/design.md §4). Collision avoidance and command shaping are the pipeline's."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.planning.cohesion import _pull as _cohesion_pull, cohesion_pull
from pacnav_onboard.core.planning.lost_follower import LostFollower
from pacnav_onboard.core.planning.navigation import _uninformed_navigation, informed_navigation, informed_slowdown
from pacnav_onboard.core.messages import assembled
from pacnav_onboard.core.planning.navigator import NO_CANDIDATES, NavigationContext, NavigationDecision
from pacnav_onboard.core.planning.path_history import PathHistories
from pacnav_onboard.core.planning.path_metrics import (PathSteps, carried, path_persistence, path_similarity, path_steps,
                                                       path_straightness)
from pacnav_onboard.core.planning.regroup import Regroup
from pacnav_onboard.core.planning.stall import Stall
from pacnav_onboard.config.settings import PlannerSettings
from pacnav_onboard.core.planning.target_selection import CandidateInputs, choose_target


@dataclass(frozen=True, eq=False)
class _HistoryMetrics:
    """γ_ij, σ_ijl and the displacements they came from (history ends, element counts), rows aligned
    with the track ids they were computed for."""

    persistence: np.ndarray
    similarity: np.ndarray
    steps: PathSteps


class PacnavNavigator:
    """Per-drone PACNav state: the followed neighbour j* and the previous target d_i[k−1].

    With `faithful` set, the paper's rules apply exactly (plain argmax, criterion (ii) always, plain
    persistence, no cohesion, a follower without target holds, the informed drone never waits);
    otherwise the improvements named in the settings apply (docs/design.md §4, pitfalls)."""

    name = "pacnav"
    detours = True

    def __init__(self, settings: PlannerSettings) -> None:
        self.switching_margin = 0.0 if settings.faithful else settings.switching_margin
        self.gate_criterion_ii_on_tracked = settings.gate_criterion_ii_on_tracked and not settings.faithful
        self.loop_aware = settings.loop_aware_persistence and not settings.faithful
        self.cohesion = settings.cohesion and not settings.faithful
        self.lost = LostFollower() if settings.lost_follower and not settings.faithful else None
        self.regroup = Regroup() if settings.informed_regroup and not settings.faithful else None
        self.stall = Stall() if settings.stall_escape and not settings.faithful else None
        self.target_id: int | None = None
        self.previous_target_enu_m: np.ndarray | None = None
        self._metrics_key: tuple | None = None
        self._metrics: _HistoryMetrics | None = None

    def _history_metrics(self, histories: PathHistories, ids: tuple[int, ...],
                         settings: PlannerSettings) -> _HistoryMetrics:
        """Everything PACNav reads from the histories of the tracks `ids`, recomputed only when the
        samples moved (every sample interval), carried over row by row when only the set of tracks
        changed once since (`path_metrics.carried`), and kept as they are otherwise."""
        # the rows carried over are the histories' own: only metrics of all of them, in their order, carry
        own_rows = ids == histories.track_ids
        key = (histories.sample_version, histories.membership_version, own_rows, ids)
        if key == self._metrics_key:
            return self._metrics
        if self._metrics_key is None:
            carry = False
        else:
            samples_then, membership_then, own_rows_then, _ = self._metrics_key
            carry = (own_rows and own_rows_then and samples_then == histories.sample_version
                     and membership_then + 1 == histories.membership_version)
        if carry:
            m = self._metrics
            steps, gamma, sigma = carried(m.steps, m.persistence, m.similarity, histories.carried_rows)
        else:
            steps = path_steps(histories.positions(ids), settings.motion_threshold_m)
            gamma = path_persistence(steps, settings.min_history_elements)
            if self.loop_aware:
                gamma = np.minimum(gamma, gamma * path_straightness(steps))
            sigma = path_similarity(steps)
        self._metrics = _HistoryMetrics(gamma, sigma, steps)
        self._metrics_key = key
        return self._metrics

    def decide(self, context: NavigationContext) -> NavigationDecision:
        s = context.settings
        p = context.position_enu_m
        neighbours = context.neighbours_enu_m
        distances = context.neighbour_distances_m

        if context.goal_enu_m is not None:   # informed: f_ig = 1, eq. (5)
            back = None if self.regroup is None else self.regroup.navigate(context.t_s, p, neighbours, distances, s)
            if back is not None:
                return NavigationDecision(back, None, None, mode="wait")
            # With the regroup on, a drone that sees no one is alone by now (it turned back for them and
            # gave up, or never saw any): eq. (5)'s V^m would hold it back for no one, and at V^m the trunks'
            # repulsion held one in place until the timeout (`dense`, 4 informed, seed 8026)
            alone = self.regroup is not None and not len(distances)
            stalled = self.stall is not None and self.stall.stalled(context.t_s, p, s)
            slowdown = (1.0 if alone or stalled
                        else informed_slowdown(distances, s.proximity_radius_m, s.min_normalised_speed))
            n = informed_navigation(p, context.goal_enu_m, slowdown, s.navigation_gain, s.lookahead_m)
            if self.cohesion:
                n = n + self._pull(p, neighbours, s.cohesion_informed_weight, s)
            return assembled(NavigationDecision, navigation_enu_m_s=n, target_id=None, target_enu_m=context.goal_enu_m,
                             candidate_scores=NO_CANDIDATES, mode="informed")

        ids = context.tracks.track_ids
        h = self._history_metrics(context.histories, ids, s)
        followed = self.target_id if self.target_id in ids else None
        apply_criterion_ii = followed is not None or not self.gate_criterion_ii_on_tracked
        choice = choose_target(
            assembled(CandidateInputs, track_ids=ids, distance_m=distances, newest_enu_m=h.steps.newest_enu_m,
                      oldest_enu_m=h.steps.oldest_enu_m, element_count=h.steps.element_count),
            h.persistence, h.similarity, s.proximity_radius_m, s.min_history_elements,
            self.previous_target_enu_m if apply_criterion_ii else None, followed, self.switching_margin)
        candidate_report = choice.candidate_scores(ids)
        row = choice.row
        if row < 0 and followed is not None:   # no candidates: keep following while still tracked
            row = ids.index(followed)
        if row < 0:                            # nobody to follow: hold position, or look for the swarm
            self.target_id = None
            if self.lost is None:
                return NavigationDecision(np.zeros(2), None, None, candidate_report, mode="hold")
            self.lost.observe(p, neighbours, None, None)
            n, mode = self.lost.navigate(context.t_s, p, neighbours, s)
            return NavigationDecision(n, None, self.lost.aim_enu_m, candidate_report, mode=mode)

        chosen = ids[row]
        # d_i[k] = [H_ij*]_1, eq. (1); a track kept before its first sample is aimed at directly
        target = h.steps.newest_enu_m[row] if h.steps.element_count[row] else neighbours[row]
        n = np.array(_follower_navigation(   # floats throughout: one compiled signature, whatever the config's types
            float(p[0]), float(p[1]), float(target[0]), float(target[1]), context.tracks.position_enu_m,
            float(s.navigation_gain), float(s.lookahead_m), float(s.safety_radius_m), float(s.proximity_radius_m),
            float(s.cohesion_follower_weight) if self.cohesion else 0.0, float(s.cohesion_ramp_m)))
        if self.lost is not None:
            self.lost.observe(p, neighbours, neighbours[row], context.tracks.velocity_enu_m_s[row, :2])
        self.target_id = chosen
        self.previous_target_enu_m = target
        return assembled(NavigationDecision, navigation_enu_m_s=n, target_id=chosen, target_enu_m=target,
                         candidate_scores=candidate_report, mode="follow")

    @staticmethod
    def _pull(p: np.ndarray, neighbours: np.ndarray, weight: float, s: PlannerSettings) -> np.ndarray:
        return cohesion_pull(p, neighbours, weight, s.navigation_gain, s.proximity_radius_m, s.cohesion_ramp_m,
                             s.lookahead_m)


@kernel
def _follower_navigation(p_x, p_y, t_x, t_y, neighbours_enu_m, navigation_gain, lookahead_m, safety_radius_m,
                         proximity_radius_m, cohesion_weight, ramp_m):
    """A follower's n in one compiled call: n_U towards the target (t_x, t_y)
    (`navigation.uninformed_navigation`) plus, with a `cohesion_weight`, the cohesion pull steered along
    it (`cohesion.cohesion_pull`), each of the two as its own function computes it. `neighbours_enu_m`
    are the tracks' positions (n, 2 or 3; the horizontal columns are read)."""
    n_x, n_y = _uninformed_navigation(p_x, p_y, t_x, t_y, neighbours_enu_m, navigation_gain, lookahead_m,
                                      safety_radius_m, proximity_radius_m)
    if cohesion_weight == 0.0:
        return n_x, n_y
    pull_x, pull_y = _cohesion_pull(p_x, p_y, neighbours_enu_m, cohesion_weight, navigation_gain, proximity_radius_m,
                                    ramp_m, lookahead_m, True, n_x, n_y)
    return n_x + pull_x, n_y + pull_y
