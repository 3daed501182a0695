"""Persistence γ, similarity σ and straightness against hand-computed values (docs/design.md §4)."""

import math

import numpy as np
import pytest

from pacnav_onboard.core.planning.path_metrics import path_persistence, path_similarity, path_steps, path_straightness


def newest_first(points):
    return np.asarray(points, float)[::-1][None]


def test_straight_path_has_persistence_one():
    samples = newest_first([[0, 0], [0.5, 0], [1, 0], [1.5, 0], [2, 0]])
    assert path_persistence(path_steps(samples, 0.02))[0] == pytest.approx(1.0)


def test_reversal_has_persistence_minus_one():
    samples = newest_first([[0, 0], [1, 0], [0, 0], [1, 0]])
    assert path_persistence(path_steps(samples, 0.02))[0] == pytest.approx(-1.0)


def test_right_angle_turn_is_mean_of_cosines():
    # displacements: +x, +x, +y → cosines 1, 0 → mean 0.5
    samples = newest_first([[0, 0], [1, 0], [2, 0], [2, 1]])
    assert path_persistence(path_steps(samples, 0.02))[0] == pytest.approx(0.5)


def test_below_three_elements_is_minus_one():
    samples = np.full((1, 9, 2), np.nan)
    samples[0, :2] = [[1, 0], [0, 0]]
    assert path_persistence(path_steps(samples, 0.02))[0] == -1.0


def test_hovering_counts_as_no_motion_not_nan():
    samples = newest_first([[1, 1]] * 5)
    gamma = path_persistence(path_steps(samples, 0.02))
    assert gamma[0] == 0.0
    assert path_straightness(path_steps(samples, 0.02))[0] == 0.0
    assert np.all(path_similarity(path_steps(np.concatenate([samples, samples]), 0.02)) == 0.0)


def test_parallel_histories_have_similarity_one():
    a = [[0, 0], [1, 0], [2, 0], [3, 0]]
    b = [[0, 5], [1, 5], [2, 5], [3, 5]]
    sigma = path_similarity(path_steps(np.concatenate([newest_first(a), newest_first(b)]), 0.02))
    assert sigma[0, 1] == pytest.approx(1.0) and sigma[1, 0] == pytest.approx(1.0)
    assert sigma[0, 0] == 0.0


def test_opposite_histories_have_similarity_minus_one():
    a = [[0, 0], [1, 0], [2, 0]]
    b = [[2, 5], [1, 5], [0, 5]]
    sigma = path_similarity(path_steps(np.concatenate([newest_first(a), newest_first(b)]), 0.02))
    assert sigma[0, 1] == pytest.approx(-1.0)


def test_similarity_aligns_by_time_not_index():
    """j flew east then north; l appeared late and has flown north only. By index, l's first interval
    would be compared with j's first (east): cosine 0. By time, both go north: cosine 1."""
    slots = 5
    j = np.full((slots, 2), np.nan)
    j[:] = np.array([[2, 2], [2, 1], [2, 0], [1, 0], [0, 0]])   # newest first
    l = np.full((slots, 2), np.nan)
    l[:3] = np.array([[5, 2], [5, 1], [5, 0]])                # only the newest three instants
    sigma = path_similarity(path_steps(np.stack([j, l]), 0.02))
    assert sigma[0, 1] == pytest.approx(1.0)


def test_loop_has_high_step_cosine_but_low_straightness():
    angles = np.linspace(0, 2 * math.pi * 0.9, 9)
    circle = np.stack([3 * np.cos(angles), 3 * np.sin(angles)], axis=1)
    samples = newest_first(circle)
    assert path_persistence(path_steps(samples, 0.02))[0] > 0.7
    assert path_straightness(path_steps(samples, 0.02))[0] < 0.25
    assert path_straightness(path_steps(newest_first([[0, 0], [1, 0], [2, 0]]), 0.02))[0] == pytest.approx(1.0)


def test_newest_and_oldest_skip_missing_slots():
    samples = np.full((2, 4, 2), np.nan)
    samples[0, 1:3] = [[2, 0], [1, 0]]            # newest slot missing, oldest slot missing
    steps = path_steps(samples, 0.02)
    newest, oldest = steps.newest_enu_m, steps.oldest_enu_m
    assert steps.element_count.tolist() == [2, 0]
    assert np.allclose(newest[0], [2, 0]) and np.allclose(oldest[0], [1, 0])
    assert np.isnan(newest[1]).all() and np.isnan(oldest[1]).all()


def test_three_elements_are_enough_by_default():
    samples = newest_first([[0, 0], [1, 0], [2, 0]])
    assert path_persistence(path_steps(samples, 0.02))[0] == pytest.approx(1.0)
