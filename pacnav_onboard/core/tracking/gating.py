"""Gating: which (track, detection) pairs may be associated, and at what cost (docs/design.md §5).

A pair passes when its identities are compatible and its squared Mahalanobis distance
d² = νᵀ S⁻¹ ν, against the pair's innovation covariance S = H P Hᵀ + R (`kalman.innovation`), is at most
the chi-square quantile of `gate_probability` with 3 degrees of freedom (a position detection of the
track's target falls outside with probability 1 − `gate_probability`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import chi2

from pacnav_onboard.core.compiled import kernel
from pacnav_onboard.core.tracking.kalman import innovation
from pacnav_onboard.core.tracking.linalg import cholesky, whiten

#: Cost of a forbidden (gated-out or identity-incompatible) pair. It only has to dominate every allowed
#: cost (d² ≤ gate ≈ 16, |ln det S| ≲ 100); such assignments are discarded after the solver.
FORBIDDEN_COST = 1e9


def gate_threshold(gate_probability: float) -> float:
    """The gate on d²: the `gate_probability` quantile of the chi-square distribution with 3 degrees of
    freedom, the distribution of d² for a 3-D position detection of the track's own target."""
    return float(chi2.ppf(gate_probability, 3))


@kernel
def compatible(a, b):
    """Whether two identities may belong to one drone: equal, or either unknown (negative)."""
    return a < 0 or b < 0 or a == b


@kernel
def mahalanobis(nu, S, gate_d2):
    """The squared Mahalanobis distance d² = νᵀ S⁻¹ ν and ln det S of an innovation (`kalman.innovation`).

    A cheap necessary test comes first: d² ≥ |ν|²/λmax(S) and λmax(S) ≤ tr S, so |ν|² > gate · tr S
    cannot pass `gate_d2`; such a ν gets d² = inf. S is factorised by hand (`linalg.cholesky`); one that
    is not positive definite gives NaN. It runs for every pair and takes tuples, not array views: this
    kernel divides, so it may raise and is not inlined, and every view passed to it cost tens of
    nanoseconds a call."""
    nu0, nu1, nu2 = nu
    if not nu0 * nu0 + nu1 * nu1 + nu2 * nu2 <= gate_d2 * (S[0] + S[2] + S[5]):
        return math.inf, math.inf
    L = cholesky(*S)
    w0, w1, w2 = whiten(L, nu0, nu1, nu2)
    return w0 * w0 + w1 * w1 + w2 * w2, 2.0 * (math.log(L[0]) + math.log(L[2]) + math.log(L[5]))


@kernel
def gate(x, P, z, R, track_ids, detection_ids, gate_d2):
    """The gate mask (tracks × detections) and the assignment cost of every pair, for tracks (x, P) and
    detections (z, R) in one frame.

    A pair is allowed when its identities are compatible (`compatible`) and its squared Mahalanobis
    distance d² (`mahalanobis`) is within the gate; its cost is d² + ln det S, the pair's negative
    log-likelihood up to a constant (so a vague track does not win a detection from a sharp one just
    because its d² is small); forbidden pairs cost `FORBIDDEN_COST`."""
    n_t, n_d = x.shape[0], z.shape[0]
    allowed = np.zeros((n_t, n_d), dtype=np.bool_)
    cost = np.full((n_t, n_d), FORBIDDEN_COST)
    for t in range(n_t):
        for d in range(n_d):
            if not compatible(track_ids[t], detection_ids[d]):
                continue
            d2, logdet = mahalanobis(*innovation(x[t], P[t], z[d], R[d]), gate_d2)
            if d2 <= gate_d2 and math.isfinite(logdet):   # a NaN d² fails the comparison
                allowed[t, d] = True
                cost[t, d] = d2 + logdet
    return allowed, cost
