"""The PACNav navigator on hand-made path histories: loop-aware persistence (docs/design.md §4, pitfalls)."""

import dataclasses
import math

import numpy as np
import pytest

from pacnav_onboard.config.settings import PlannerSettings
from pacnav_onboard.core.messages import Track
from pacnav_onboard.core.planning.navigator import NavigationContext
from pacnav_onboard.core.planning.pacnav import PacnavNavigator
from pacnav_onboard.core.planning.path_history import PathHistories
from pacnav_onboard.core.planning.path_metrics import path_persistence, path_similarity, path_steps
from tests.builders import track_set

SAMPLE_S = 0.5
EPOCHS = 9                     # a 4 s window sampled every 0.5 s


def circling(k):
    """Nine-tenths of a 3 m circle around (20, 0) over the window: every step turns by 0.71 rad."""
    angle = 2 * math.pi * 0.9 * k / (EPOCHS - 1)
    return 20.0 + 3.0 * math.cos(angle), 3.0 * math.sin(angle)


def zigzagging(k):
    """Eastwards at 1 m/s, 0.3 m side to side: a lower step-to-step cosine than the circle, but going somewhere."""
    return -20.0 + 0.5 * k, 5.0 + 0.15 * (-1) ** k


def reversing(k):
    return 0.0, 20.0 + 0.5 * (-1) ** k


def scores(paths, followed=None, **planner):
    """Every candidate's eq. (2) score after the histories of `paths` (id → position at epoch k) filled the
    window, for an uninformed drone at the origin following `followed`; and the track it follows then."""
    settings = dataclasses.replace(PlannerSettings(), **planner)
    histories = PathHistories(settings.history_window_s, settings.history_sample_s)
    for k in range(EPOCHS):
        tracks = track_set(Track(i, k * SAMPLE_S, np.array([*path(k), 2.0]), np.zeros(3), np.eye(3))
                             for i, path in paths.items())
        histories.update(tracks, k * SAMPLE_S)
    context = NavigationContext(t_s=(EPOCHS - 1) * SAMPLE_S, position_enu_m=np.zeros(2), velocity_enu_m_s=np.zeros(2),
                                previous_command_enu_m_s=np.zeros(2), tracks=tracks, histories=histories,
                                goal_enu_m=None, settings=settings)
    navigator = PacnavNavigator(settings)
    navigator.target_id = followed
    decision = navigator.decide(context)
    return decision.candidate_scores, decision.target_id, histories


def cosine_scores(histories, ids):
    """γ_ij + Σ_l σ_ijl with the paper's persistence (mean step-to-step cosine), every track a candidate."""
    steps = path_steps(histories.positions(ids), PlannerSettings().motion_threshold_m)
    return dict(zip(ids, path_persistence(steps) + path_similarity(steps).sum(axis=1)))


def test_a_circling_path_scores_lower_than_a_straight_one_only_with_loop_aware_persistence():
    paths = {1: circling, 2: zigzagging}
    aware, aware_target, _ = scores(paths, loop_aware_persistence=True)
    plain, plain_target, histories = scores(paths, loop_aware_persistence=False)
    expected = cosine_scores(histories, (1, 2))
    assert plain == pytest.approx(expected, rel=1e-12)
    assert plain[1] > plain[2] and plain_target == 1      # by step cosines alone the circle looks purposeful
    assert aware[1] < aware[2] and aware_target == 2
    assert aware[1] < plain[1] and aware[2] < plain[2]     # both paths are bent, the circle much more


def test_the_faithful_rules_use_the_plain_persistence():
    paths = {1: circling, 2: zigzagging}
    faithful, _, histories = scores(paths, loop_aware_persistence=True, faithful=True)
    assert faithful == pytest.approx(cosine_scores(histories, (1, 2)), rel=1e-12)


def test_straightness_never_raises_a_negative_persistence():
    # a drone flying back and forth has γ = −1 and no net displacement: γ · straightness would be 0
    aware, _, _ = scores({1: reversing}, loop_aware_persistence=True)
    assert aware == {1: pytest.approx(-1.0)}


def test_the_followed_drone_is_kept_within_the_margin_except_by_the_faithful_rules():
    paths = {1: circling, 2: zigzagging}
    plain, best, _ = scores(paths, loop_aware_persistence=False)
    assert best == 1 and 0 < plain[1] - plain[2] < 0.5
    assert scores(paths, followed=2, loop_aware_persistence=False, switching_margin=0.5)[1] == 2
    assert scores(paths, followed=2, loop_aware_persistence=False, switching_margin=0.1)[1] == 1
    assert scores(paths, followed=2, loop_aware_persistence=False, switching_margin=0.5, faithful=True)[1] == 1


def test_an_informed_drone_aims_at_the_goal():
    histories = PathHistories(4.0, 0.5)
    histories.update(track_set([]), 0.0)
    context = NavigationContext(t_s=0.0, position_enu_m=np.zeros(2), velocity_enu_m_s=np.zeros(2),
                                previous_command_enu_m_s=np.zeros(2), tracks=track_set([]), histories=histories,
                                goal_enu_m=np.array([30.0, 40.0]), settings=PlannerSettings())
    decision = PacnavNavigator(PlannerSettings()).decide(context)
    assert decision.target_id is None and decision.target_enu_m.tolist() == [30.0, 40.0]
    # alone (no neighbour in view, the regroup on): not slowed; the paper's drone flies at V^m, eq. (5)
    assert decision.navigation_enu_m_s == pytest.approx(1.2 * 1.5 * np.array([0.6, 0.8]))
    faithful = dataclasses.replace(context, settings=PlannerSettings(faithful=True))
    decision = PacnavNavigator(faithful.settings).decide(faithful)
    assert decision.navigation_enu_m_s == pytest.approx(0.3 * 1.2 * 1.5 * np.array([0.6, 0.8]))


def tracks_at(positions_by_id, t_s):
    return track_set(Track(i, t_s, np.array([*xy, 2.0]), np.zeros(3), np.eye(3)) for i, xy in positions_by_id.items())


def decide(navigator, histories, tracks, t_s):
    return navigator.decide(NavigationContext(t_s=t_s, position_enu_m=np.zeros(2), velocity_enu_m_s=np.zeros(2),
                                              previous_command_enu_m_s=np.zeros(2), tracks=tracks,
                                              histories=histories, goal_enu_m=None, settings=PlannerSettings()))


def test_the_target_is_the_newest_history_element_and_is_remembered():
    navigator, histories = PacnavNavigator(PlannerSettings()), PathHistories(4.0, SAMPLE_S)
    for k in range(EPOCHS):
        histories.update(tracks_at({1: zigzagging(k)}, k * SAMPLE_S), k * SAMPLE_S)
    now = (EPOCHS - 1) * SAMPLE_S + 0.2                  # between two samples: the track has moved on
    moved = tracks_at({1: (zigzagging(EPOCHS - 1)[0] + 0.2, 5.0)}, now)
    histories.update(moved, now)
    decision = decide(navigator, histories, moved, now)
    assert decision.target_id == 1 and navigator.target_id == 1
    assert decision.target_enu_m.tolist() == list(zigzagging(EPOCHS - 1))   # d_i[k] = [H_ij*]_1, eq. (1)


def test_a_followed_drone_is_kept_without_candidates_and_aimed_at_directly_before_its_first_sample():
    # without the lost-follower search (tests/test_behaviours.py), nobody to follow means holding
    navigator, histories = PacnavNavigator(PlannerSettings(lost_follower=False)), PathHistories(4.0, SAMPLE_S)
    histories.update(tracks_at({1: (20.0, 0.0)}, 0.0), 0.0)
    tracks = tracks_at({1: (20.0, 0.0), 2: (2.0, 1.0)}, 0.2)   # 2 appeared between samples, within R^f
    histories.update(tracks, 0.2)
    navigator.target_id = 2
    decision = decide(navigator, histories, tracks, 0.2)
    assert decision.candidate_scores == {}                  # 1 has one sample, 2 none: no candidates
    assert decision.target_id == 2 and decision.target_enu_m.tolist() == [2.0, 1.0]
    navigator.target_id = None
    holding = decide(navigator, histories, tracks, 0.2)    # nobody followed and no candidates: hold
    assert holding.target_id is None and holding.target_enu_m is None and holding.candidate_scores == {}
    assert holding.navigation_enu_m_s.tolist() == [0.0, 0.0] and navigator.target_id is None


def test_a_follower_scores_tracks_that_come_and_go_as_if_it_computed_every_tick_afresh():
    """Between the grid instants the navigator carries its path metrics over a change of tracks
    (`path_metrics.carried`); its candidate scores must be those of a navigator that recomputes them at
    every tick, also when the histories changed twice between two decisions and when the decision
    is asked about other tracks than the histories hold."""
    settings = PlannerSettings()
    rng = np.random.default_rng(3)
    histories = PathHistories(settings.history_window_s, settings.history_sample_s)
    navigator, alive, next_id, scored = PacnavNavigator(settings), {}, 1, 0
    for k in range(600):
        t = k * 0.05
        for track_id in alive:
            alive[track_id] = alive[track_id] + [0.05, 0.0] + rng.normal(0.0, 0.03, 2)
        for _ in range(1 + (rng.random() < 0.2)):              # now and then two updates between decisions
            if rng.random() < 0.1 and len(alive) > 4:
                del alive[int(rng.choice(list(alive)))]
            if rng.random() < 0.1 or len(alive) < 4:
                alive[next_id], next_id = rng.uniform(-8, 8, 2) + [5.0 + 0.05 * k, 0.0], next_id + 1
            tracks = track_set(Track(i, t, np.array([*p, 2.0]), np.zeros(3), np.eye(3)) for i, p in sorted(alive.items()))
            histories.update(tracks, t)
        if rng.random() < 0.1:                                  # asked about some of the tracks only
            tracks = track_set(list(tracks)[1:])
        context = NavigationContext(t_s=t, position_enu_m=np.array([0.05 * k, 0.0]), velocity_enu_m_s=np.zeros(2),
                                    previous_command_enu_m_s=np.zeros(2), tracks=tracks, histories=histories,
                                    goal_enu_m=None, settings=settings)
        afresh = PacnavNavigator(settings)
        afresh.target_id, afresh.previous_target_enu_m = navigator.target_id, navigator.previous_target_enu_m
        expected = dict(afresh.decide(context).candidate_scores)
        assert dict(navigator.decide(context).candidate_scores) == expected, k
        scored += len(expected) > 1
    assert scored > 100                                         # ticks that weighed several candidates


def test_a_followers_navigation_is_n_u_plus_the_pull_steered_along_it_bit_for_bit():
    """The follower's one compiled call (`pacnav._follower_navigation`) composes the two public rules
    as the navigator used to call them one after the other: n_U, then the cohesion pull steered along it."""
    from pacnav_onboard.core.planning.cohesion import cohesion_pull
    from pacnav_onboard.core.planning.navigation import uninformed_navigation
    from pacnav_onboard.core.planning.pacnav import _follower_navigation

    s, rng = PlannerSettings(), np.random.default_rng(9)
    for case in range(500):
        p, target = rng.normal(0, 2, 2), rng.normal(0, 6, 2)
        tracks = rng.normal(0, 5, (int(rng.integers(0, 10)), 3))
        weight = float(rng.choice([0.0, s.cohesion_follower_weight, 0.7]))
        n_u = uninformed_navigation(p, target, tracks[:, :2], s.navigation_gain, s.lookahead_m, s.safety_radius_m,
                                    s.proximity_radius_m)
        expected = n_u + cohesion_pull(p, tracks[:, :2], weight, s.navigation_gain, s.proximity_radius_m,
                                       s.cohesion_ramp_m, s.lookahead_m, steer_only_along_enu=n_u)
        got = _follower_navigation(*p, *target, tracks, s.navigation_gain, s.lookahead_m, s.safety_radius_m,
                                   s.proximity_radius_m, weight, s.cohesion_ramp_m)
        assert np.array_equal(np.array(got) + 0.0, expected + 0.0), case     # + 0.0: the sign of a zero aside
