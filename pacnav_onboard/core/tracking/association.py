"""Association: each track's detection in one frame, by global nearest neighbour (docs/design.md §5).

The assignment minimises the summed cost of the gated pairs (`gating.gate`: d² + ln det S) with
`scipy.optimize.linear_sum_assignment`; identities constrain it through the gate, which forbids pairs
whose identities differ. Most frames need no solver: when no track and no detection has a second
allowed partner, the allowed pairs are the assignment (`sole_pairs`). Otherwise the compiled frame
kernel returns the solver's problem (`allowed_block`), `solve` runs in Python, and the frame is finished
with its answer (`solved_assignment`).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from pacnav_onboard.core.compiled import kernel


def solve(problem: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The solver's answer to a problem of `assign`: the rows and columns of the minimum-cost assignment."""
    return linear_sum_assignment(problem)


@kernel
def assign(allowed, cost):
    """Each track's detection (-1 for none) given the gate mask and costs (`gating.gate`), and None; or,
    when the allowed pairs are not one-to-one, a non-assignment and the solver's problem, whose answer
    `solved_assignment` turns into the assignment."""
    assignment, ambiguous = sole_pairs(allowed)
    if ambiguous:
        return assignment, allowed_block(allowed, cost)[2]
    return assignment, None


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
