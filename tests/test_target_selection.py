"""Candidate criteria (i)–(iii) and the argmax with switching margin (paper eq. (2))."""

import numpy as np

from pacnav_onboard.target_selection import CandidateInputs, candidate_mask, candidate_scores, select_target


def inputs(distance, newest, oldest, counts):
    return CandidateInputs((10, 11, 12)[: len(distance)], np.array(distance, float), np.array(newest, float),
                           np.array(oldest, float), np.array(counts))


def test_criterion_i_excludes_neighbours_within_proximity_radius():
    mask = candidate_mask(inputs([3.9, 4.1], [[0, 0], [0, 0]], [[0, 0], [0, 0]], [5, 5]), 4.0, 3, None, None)
    assert mask.tolist() == [False, True]


def test_criterion_iii_needs_three_elements():
    mask = candidate_mask(inputs([6, 6], [[0, 0], [0, 0]], [[0, 0], [0, 0]], [2, 3]), 4.0, 3, None, None)
    assert mask.tolist() == [False, True]


def test_criterion_ii_excludes_drones_converging_on_previous_target():
    previous = np.array([10.0, 0.0])
    # track 10 moved from x=0 to x=5 (closer to the previous target): excluded; 11 moved away: kept
    mask = candidate_mask(inputs([6, 6], [[5, 0], [0, 5]], [[0, 0], [0, 3]], [5, 5]), 4.0, 3, previous, None)
    assert mask.tolist() == [False, True]


def test_criterion_ii_exempts_the_followed_drone():
    previous = np.array([10.0, 0.0])
    mask = candidate_mask(inputs([6, 6], [[5, 0], [0, 5]], [[0, 0], [0, 3]], [5, 5]), 4.0, 3, previous, 10)
    assert mask.tolist() == [True, True]


def test_scores_sum_similarity_over_other_candidates_only():
    gamma = np.array([0.5, 0.2, 0.9])
    sigma = np.array([[0, 0.5, 0.4], [0.5, 0, 0.3], [0.4, 0.3, 0]])
    mask = np.array([True, True, False])
    scores = candidate_scores(gamma, sigma, mask)
    assert np.allclose(scores[:2], [0.5 + 0.5, 0.2 + 0.5])


def test_argmax_and_switching_margin():
    ids = (10, 11, 12)
    scores = np.array([1.0, 1.2, 5.0])
    mask = np.array([True, True, False])
    assert select_target(ids, scores, mask, None, 0.0) == 11
    assert select_target(ids, scores, mask, 10, 0.0) == 11            # plain argmax switches
    assert select_target(ids, scores, mask, 10, 0.3) == 10            # 0.2 better is within the margin
    assert select_target(ids, np.array([1.0, 1.5, 5.0]), mask, 10, 0.3) == 11
    assert select_target(ids, scores, np.zeros(3, bool), 10, 0.3) is None
