"""Candidate criteria (i)–(iii) and the argmax with switching margin (paper eq. (2))."""

import numpy as np
import pytest

from pacnav_onboard.core.planning.target_selection import CandidateInputs, choose_target


def inputs(distance, newest, oldest, counts):
    return CandidateInputs((10, 11, 12)[: len(distance)], np.array(distance, float), np.array(newest, float),
                           np.array(oldest, float), np.array(counts))


def choose(candidates, previous=None, followed=None, persistence=None, similarity=None, margin=0.0):
    n = len(candidates.track_ids)
    gamma = np.zeros(n) if persistence is None else np.array(persistence, float)
    sigma = np.zeros((n, n)) if similarity is None else np.array(similarity, float)
    return choose_target(candidates, gamma, sigma, 4.0, 3, previous, followed, margin)


def mask(*args, **kwargs):
    return choose(*args, **kwargs).mask.tolist()


def test_criterion_i_excludes_neighbours_within_proximity_radius():
    assert mask(inputs([3.9, 4.1], [[0, 0], [0, 0]], [[0, 0], [0, 0]], [5, 5])) == [False, True]
    assert mask(inputs([4.0], [[0, 0]], [[0, 0]], [5])) == [False]          # on the radius is not beyond it


def test_criterion_iii_needs_three_elements():
    assert mask(inputs([6, 6], [[0, 0], [0, 0]], [[0, 0], [0, 0]], [2, 3])) == [False, True]


def test_criterion_ii_excludes_drones_converging_on_previous_target():
    previous = np.array([10.0, 0.0])
    # track 10 moved from x=0 to x=5 (closer to the previous target): excluded; 11 moved away: kept
    assert mask(inputs([6, 6], [[5, 0], [0, 5]], [[0, 0], [0, 3]], [5, 5]), previous) == [False, True]


def test_criterion_ii_exempts_the_followed_drone():
    previous = np.array([10.0, 0.0])
    assert mask(inputs([6, 6], [[5, 0], [0, 5]], [[0, 0], [0, 3]], [5, 5]), previous, followed=10) == [True, True]


STILL = [[0, 0]] * 3


def test_scores_sum_similarity_over_other_candidates_only():
    gamma = [0.5, 0.2, 0.9]
    sigma = [[0, 0.5, 0.4], [0.5, 0, 0.3], [0.4, 0.3, 0]]
    choice = choose(inputs([6, 6, 1], STILL, STILL, [5, 5, 5]), persistence=gamma, similarity=sigma)
    assert choice.mask.tolist() == [True, True, False]     # 12 is within the proximity radius
    assert np.allclose(choice.scores[:2], [0.5 + 0.5, 0.2 + 0.5])
    assert choice.row == 0


def test_argmax_and_switching_margin():
    candidates = inputs([6, 6, 1], STILL, STILL, [5, 5, 5])     # 12 scores best but is no candidate
    ids = candidates.track_ids

    def chosen(gamma, followed=None, margin=0.0):
        row = choose(candidates, followed=followed, persistence=gamma, margin=margin).row
        return ids[row] if row >= 0 else None

    assert chosen([1.0, 1.2, 5.0]) == 11
    assert chosen([1.0, 1.2, 5.0], followed=10) == 11                # plain argmax switches
    assert chosen([1.0, 1.2, 5.0], followed=10, margin=0.3) == 10    # 0.2 better is within the margin
    assert chosen([1.0, 1.5, 5.0], followed=10, margin=0.3) == 11
    assert chosen([1.0, 1.0, 5.0]) == 10                             # the first on a tie
    nobody = inputs([1, 1, 1], STILL, STILL, [5, 5, 5])
    assert choose(nobody, followed=10, margin=0.3).row == -1


def test_criterion_ii_keeps_a_drone_no_closer_to_the_previous_target():
    previous = np.array([10.0, 0.0])
    # 10 flew across (from y=−5 to y=5: equally far from the previous target), 11 hovered: neither is closer
    candidates = inputs([6, 6], [[0, 5], [3, 3]], [[0, -5], [3, 3]], [5, 5])
    assert mask(candidates, previous) == [True, True]


def test_a_followed_drone_that_is_no_candidate_is_not_kept_by_the_margin():
    # 10 is followed and scores best, but it came within the proximity radius: 11 is the only candidate
    candidates = inputs([1, 6], STILL[:2], STILL[:2], [5, 5])
    choice = choose(candidates, followed=10, persistence=[5.0, 1.0], margin=0.3)
    assert choice.mask.tolist() == [False, True] and choice.row == 1


def test_the_margin_keeps_a_followed_drone_in_any_row_and_a_lead_of_exactly_the_margin_switches():
    candidates = inputs([6, 6, 1], STILL, STILL, [5, 5, 5])
    ids = candidates.track_ids

    def chosen(gamma, followed, margin):
        return ids[choose(candidates, followed=followed, persistence=gamma, margin=margin).row]

    assert chosen([1.2, 1.0, 5.0], followed=11, margin=0.3) == 11    # the best is row 0, the followed row 1
    assert chosen([1.5, 1.0, 5.0], followed=11, margin=0.5) == 10    # ahead by exactly the margin
    assert chosen([1.5, 1.0, 5.0], followed=11, margin=0.75) == 11


def test_candidate_scores_map_each_candidates_id_to_its_score_in_row_order():
    choice = choose(inputs([5.0, 6.0, 7.0], [[1, 0], [2, 0], [3, 0]], [[0, 0], [0, 0], [0, 0]], [5, 2, 5]),
                    persistence=[0.5, 0.9, 0.25])
    scores = choice.candidate_scores((10, 11, 12))
    assert dict(scores) == {10: 0.5, 12: 0.25}          # 11 has too short a history: no candidate
    assert list(scores) == [10, 12] and len(scores) == 2 and scores[12] == 0.25 and 11 not in scores
    assert scores == {10: 0.5, 12: 0.25} and repr(scores) == "CandidateScores({10: 0.5, 12: 0.25})"
    with pytest.raises(KeyError):
        scores[11]
