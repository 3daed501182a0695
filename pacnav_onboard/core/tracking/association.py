"""Association: each track's detection in one frame, by global nearest neighbour (docs/design.md §5).

The assignment is the matching of gated pairs (`gating.gate`) with the most pairs and, among those,
the least summed cost d² + ln det S: what `scipy.optimize.linear_sum_assignment` returns once the
forbidden pairs it had to take are dropped. Identities constrain it through the gate, which forbids
pairs whose identities differ. Most frames need no solver: when no track and no detection has a second
allowed partner, the allowed pairs are the assignment (`sole_pairs`). Otherwise the allowed pairs fall
apart into small groups (the connected components of the gate's graph: in a 100-drone swarm, nine in ten of
them one track and two detections or the reverse, the largest a handful of each), and the best matching
of the whole is the best matching of each group, which `enumerated_assignment` finds by trying them all,
inside the compiled frame: cheaper than the solver's round trip through Python for groups this small.
Only a frame with a group of more than `MAX_ENUMERATED_MATCHINGS` candidate matchings returns the
solver's problem (`allowed_block`); `solve` runs in Python, and the frame is finished with its answer
(`solved_assignment`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from pacnav_onboard.core.compiled import kernel

#: The most candidate matchings (every track of a group taking one of its allowed detections or none)
#: `enumerated_assignment` tries for one group of the gate's graph before leaving the frame to the
#: solver. A candidate costs 20–40 ns (measured: 23 µs for the 1,024 of two tracks and 31 detections,
#: 40 µs for those of five tracks and three); the solver's round trip (the problem and the frame's arrays
#: out of the compiled frame, `solve`, a second call to finish it) about 10 µs.
MAX_ENUMERATED_MATCHINGS = 256


def solve(problem: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The solver's answer to a problem of `assign`: the rows and columns of the minimum-cost assignment."""
    return linear_sum_assignment(problem)


@kernel
def assign(allowed, cost):
    """Each track's detection (-1 for none) given the gate mask and costs (`gating.gate`), and None; or,
    when a group of the gate's graph is too large to try its matchings (`enumerated_assignment`), a
    non-assignment and the solver's problem, whose answer `solved_assignment` turns into the assignment."""
    assignment, ambiguous = sole_pairs(allowed)
    if not ambiguous:
        return assignment, None
    enumerated = enumerated_assignment(allowed, cost)
    if enumerated is not None:
        return enumerated, None
    return assignment, allowed_block(allowed, cost)[2]


@kernel
def sole_pairs(allowed):
    """Each track's detection (-1 for none) when no track and no detection has a second allowed
    partner: the allowed pairs are then the assignment, since every other one would contain a
    forbidden pair. Also returns whether some track or detection does have two (then the pairs
    returned are not an assignment, and the solver must choose)."""
    n_t, n_d = allowed.shape
    assignment = np.full(n_t, -1, dtype=np.int64)
    partnered = np.zeros(n_d, dtype=np.bool_)
    ambiguous = False
    for t in range(n_t):
        for d in range(n_d):
            if allowed[t, d]:
                ambiguous = ambiguous or assignment[t] >= 0 or partnered[d]
                assignment[t] = d
                partnered[d] = True
    return assignment, ambiguous


@kernel
def adjacency(allowed):
    """The allowed pairs as lists: the detections track t may take are `option[first[t]:first[t + 1]]`,
    ascending."""
    n_t, n_d = allowed.shape
    first = np.empty(n_t + 1, dtype=np.int64)
    option = np.empty(n_t * n_d, dtype=np.int64)
    k = 0
    for t in range(n_t):
        first[t] = k
        for d in range(n_d):
            if allowed[t, d]:
                option[k] = d
                k += 1
    first[n_t] = k
    return first, option[:k]


@kernel
def _root(parent, node):
    while parent[node] != node:
        node = parent[node]
    return node


@kernel
def groups(first, option, n_d):
    """The connected components of the gate's bipartite graph, whose nodes are the tracks and then the
    `n_d` detections and whose edges are the allowed pairs (`adjacency`): each node's label, the
    smallest node of its component (by union-find). A track with an allowed pair thus labels its group
    with a track's index; a node without one is its own group."""
    n_t = first.shape[0] - 1
    parent = np.arange(n_t + n_d)
    for t in range(n_t):
        for d in option[first[t]:first[t + 1]]:
            a, b = _root(parent, t), _root(parent, n_t + d)
            parent[max(a, b)] = min(a, b)
    for node in range(n_t + n_d):
        parent[node] = _root(parent, node)
    return parent


@kernel
def enumerated_assignment(allowed, cost):
    """Each track's detection (-1 for none) in the matching of allowed pairs with the most pairs and,
    among those, the least summed cost, which is what the solver returns once its forbidden pairs are
    dropped (each costs more than any sum of allowed ones); or None when a group has more than
    `MAX_ENUMERATED_MATCHINGS` candidates.

    The groups (`groups`) share no track and no detection, so the best matching is each group's best
    one, found here by trying every candidate of the group: each of its tracks takes one of its
    allowed detections, or none (mixed-radix counting over the tracks; a candidate giving one detection
    to two tracks is skipped)."""
    n_t, n_d = allowed.shape
    first, option = adjacency(allowed)
    label = groups(first, option, n_d)
    assignment = np.full(n_t, -1, dtype=np.int64)
    radix = np.empty(n_t, dtype=np.int64)
    taken_in = np.zeros(n_d, dtype=np.int64)   # taken_in[d] == candidate + 1: d is taken in that candidate
    order = np.argsort(label[:n_t], kind="mergesort")   # the tracks group by group, ascending in each
    end = 0
    while end < n_t:
        start, end = end, end + 1
        while end < n_t and label[order[end]] == label[order[start]]:
            end += 1
        rows = order[start:end]
        candidates = 1
        for i in range(rows.shape[0]):
            radix[i] = first[rows[i] + 1] - first[rows[i]] + 1
            candidates *= radix[i]
            if candidates > MAX_ENUMERATED_MATCHINGS:
                return None
        best, best_pairs, best_cost = 0, -1, math.inf
        for candidate in range(candidates):
            code, pairs, total, feasible = candidate, 0, 0.0, True
            for i in range(rows.shape[0]):
                choice = code % radix[i]
                code //= radix[i]
                if choice:
                    d = option[first[rows[i]] + choice - 1]
                    if taken_in[d] == candidate + 1:
                        feasible = False
                        break
                    taken_in[d] = candidate + 1
                    pairs += 1
                    total += cost[rows[i], d]
            if feasible and (pairs > best_pairs or (pairs == best_pairs and total < best_cost)):
                best, best_pairs, best_cost = candidate, pairs, total
        for i in range(rows.shape[0]):
            choice = best % radix[i]
            best //= radix[i]
            if choice:
                assignment[rows[i]] = option[first[rows[i]] + choice - 1]
    return assignment


@kernel
def allowed_rows_columns(allowed):
    """The tracks and the detections that have an allowed pair: indices of the gate mask's rows and
    columns with a True."""
    n_t, n_d = allowed.shape
    row_allowed = np.zeros(n_t, dtype=np.bool_)
    column_allowed = np.zeros(n_d, dtype=np.bool_)
    for t in range(n_t):
        for d in range(n_d):
            if allowed[t, d]:
                row_allowed[t] = column_allowed[d] = True
    return np.flatnonzero(row_allowed), np.flatnonzero(column_allowed)


@kernel
def allowed_block(allowed, cost):
    """The rows and columns of `allowed_rows_columns` and their block of `cost`: the solver's problem,
    smaller than the whole and with the same answer."""
    rows, columns = allowed_rows_columns(allowed)
    block = np.empty((rows.shape[0], columns.shape[0]))
    for a in range(rows.shape[0]):
        for b in range(columns.shape[0]):
            block[a, b] = cost[rows[a], columns[b]]
    return rows, columns, block


@kernel
def solved_assignment(allowed, solved):
    """Each track's detection (-1 for none) in the solver's answer (`solved`: the rows and columns of
    the `allowed_block` problem it assigned), without the forbidden pairs it had to take."""
    rows, columns = allowed_rows_columns(allowed)
    assignment = np.full(allowed.shape[0], -1, dtype=np.int64)
    for a, b in zip(solved[0], solved[1]):
        t, d = rows[a], columns[b]
        if allowed[t, d]:
            assignment[t] = d
    return assignment
