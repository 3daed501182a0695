"""Association (pacnav_onboard/core/tracking/association.py, docs/design.md §5) against an exhaustive
search: global nearest neighbour takes as many gated pairs as possible and, among those matchings, the
one of least total cost. The reference also serves tests/test_compiled.py."""

from __future__ import annotations

import numpy as np
import pytest

from pacnav_onboard.core.tracking import association, gating


def reference_assignment(allowed, cost):
    """Each track's detection (-1 for none) in the matching of allowed pairs with the most pairs and,
    among those, the least summed cost, found by trying every matching."""
    n_t, n_d = allowed.shape
    best = [(-1, 0.0), None]

    def visit(t, used, chosen, total):
        if t == n_t:
            if (len(chosen), -total) > best[0]:
                best[0], best[1] = (len(chosen), -total), list(chosen)
            return
        visit(t + 1, used, chosen, total)
        for d in np.flatnonzero(allowed[t]):
            if d not in used:
                visit(t + 1, used | {d}, chosen + [(t, d)], total + cost[t, d])

    visit(0, frozenset(), [], 0.0)
    assignment = np.full(n_t, -1, dtype=np.int64)
    for t, d in best[1]:
        assignment[t] = d
    return assignment


def tracker_assignment(allowed, cost):
    """What a frame does: `assign`, and when it returns a problem, the solver's answer's allowed pairs;
    and whether it went to the solver."""
    assignment, problem = association.assign(allowed, cost)
    if problem is not None:
        assignment = association.solved_assignment(allowed, association.solve(problem))
    return assignment, problem is not None


def random_gate(rng, n_t, n_d, density):
    allowed = rng.random((n_t, n_d)) < density
    return allowed, np.where(allowed, rng.uniform(-5.0, 16.0, (n_t, n_d)), gating.FORBIDDEN_COST)


def test_global_nearest_neighbour_minimises_the_sum_not_each_pair():
    """Greedy nearest neighbour would give track 0 its cheapest detection (cost 1) and leave track 1 the
    costly one (10): 11 in all; the global assignment crosses over for 3.5."""
    allowed = np.ones((2, 2), dtype=bool)
    cost = np.array([[1.0, 2.0], [1.5, 10.0]])
    assignment, solved = tracker_assignment(allowed, cost)
    assert assignment.tolist() == [1, 0] and not solved      # a group small enough to try every matching


def test_one_to_one_gated_pairs_need_no_solver():
    allowed = np.array([[False, True, False], [False, False, False], [True, False, False]])
    assignment, solved = tracker_assignment(allowed, np.where(allowed, 1.0, gating.FORBIDDEN_COST))
    assert assignment.tolist() == [1, -1, 0] and not solved


def test_a_forbidden_pair_the_solver_needs_to_fill_its_matrix_is_not_taken():
    allowed = np.array([[True, True], [True, False], [True, False]])   # detection 1 only fits track 0
    cost = np.where(allowed, [[5.0, 9.0], [1.0, 0.0], [2.0, 0.0]], gating.FORBIDDEN_COST)
    assignment, _ = tracker_assignment(allowed, cost)
    assert assignment.tolist() == reference_assignment(allowed, cost).tolist() == [1, 0, -1]


@pytest.mark.parametrize("seed", range(4))
def test_assignment_is_the_best_matching_of_gated_pairs(seed):
    rng = np.random.default_rng(seed)
    ambiguous = 0
    for _ in range(200):
        allowed, cost = random_gate(rng, int(rng.integers(0, 6)), int(rng.integers(0, 7)), rng.uniform(0.1, 0.7))
        assignment, _ = tracker_assignment(allowed, cost)
        ambiguous += association.sole_pairs(allowed)[1]
        assert assignment.tolist() == reference_assignment(allowed, cost).tolist()
        taken = assignment[assignment >= 0]
        assert len(set(taken.tolist())) == len(taken) and all(allowed[t, d] for t, d in enumerate(assignment) if d >= 0)
    assert ambiguous > 50


def test_groups_are_the_connected_components_of_the_gate():
    """Tracks 0 and 2 share detection 1, track 2 also has detection 3; track 1 and detection 2 stand alone;
    track 3 and detection 0 are a group of their own."""
    allowed = np.zeros((4, 4), dtype=bool)
    allowed[0, 1] = allowed[2, 1] = allowed[2, 3] = allowed[3, 0] = True
    label = association.groups(*association.adjacency(allowed), 4)
    assert label.tolist() == [0, 1, 0, 3, 3, 0, 6, 0]   # tracks 0..3, then detections 0..3 at 4..7


@pytest.mark.parametrize("seed", range(3))
def test_a_group_with_too_many_matchings_to_try_goes_to_the_solver_with_the_same_answer(seed):
    """Five tracks and six detections nearly all within each other's gates: more than
    MAX_ENUMERATED_MATCHINGS candidates, so the solver answers, beside a small group that is tried."""
    rng = np.random.default_rng(seed)
    allowed, cost = random_gate(rng, 7, 8, 1.0)
    allowed[:5, 6:] = allowed[5:, :6] = False         # tracks 5, 6 and detections 6, 7: the small group
    allowed[0, 0] = False
    cost[~allowed] = gating.FORBIDDEN_COST
    assert np.prod(allowed[:5].sum(axis=1) + 1) > association.MAX_ENUMERATED_MATCHINGS
    assignment, solved = tracker_assignment(allowed, cost)
    assert solved and assignment.tolist() == reference_assignment(allowed, cost).tolist()
    assert association.enumerated_assignment(allowed, cost) is None


@pytest.mark.parametrize("detections, solved", [(15, False), (16, True)])
def test_a_group_of_as_many_matchings_as_the_limit_is_tried(detections, solved):
    """Two tracks that may each take any of `detections`: (detections + 1)² candidates, 256 at 15."""
    rng = np.random.default_rng(detections)
    allowed = np.ones((2, detections), dtype=bool)
    cost = rng.uniform(-5.0, 16.0, allowed.shape)
    assignment, went_to_solver = tracker_assignment(allowed, cost)
    assert went_to_solver == solved
    assert assignment.tolist() == reference_assignment(allowed, cost).tolist()
