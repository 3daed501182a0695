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


def test_metrics_carried_over_a_change_of_tracks_are_those_computed_afresh():
    """Tracks come and go between the grid instants: the metrics `carried` from the previous set, row by
    row, must be bit for bit what the new histories give when computed from their samples."""
    from pacnav_onboard.core.planning.path_history import PathHistories
    from pacnav_onboard.core.planning.path_metrics import carried
    from tests.builders import track_set
    from pacnav_onboard.core.messages import Track

    rng = np.random.default_rng(5)
    h = PathHistories(window_s=4.0, sample_s=0.5)
    alive = {1: rng.normal(0, 5, 2), 2: rng.normal(0, 5, 2), 3: rng.normal(0, 5, 2)}
    next_id, carries = 4, 0

    def fresh():
        steps = path_steps(h.positions(), 0.02)
        return steps, path_persistence(steps), path_similarity(steps)

    metrics = fresh()
    for k in range(400):
        t = k * 0.05
        for track_id in alive:
            alive[track_id] = alive[track_id] + rng.normal(0.03, 0.05, 2)
        if rng.random() < 0.3 and len(alive) > 1:
            del alive[int(rng.choice(list(alive)))]
        if rng.random() < 0.3:
            alive[next_id], next_id = rng.normal(0, 5, 2), next_id + 1
        before = (h.sample_version, h.membership_version)
        h.update(track_set([Track(i, t, np.array([*p, 0.0]), np.zeros(3), np.eye(3)) for i, p in sorted(alive.items())]), t)
        expected = fresh()
        if h.sample_version == before[0] and h.membership_version == before[1] + 1:
            got, carries = carried(metrics[0], metrics[1], metrics[2], h.carried_rows), carries + 1
            for a, b in zip((*got[0].__dict__.values(), got[1], got[2]),
                            (*expected[0].__dict__.values(), expected[1], expected[2])):
                np.testing.assert_array_equal(a, b)
        metrics = expected
    assert carries > 100
