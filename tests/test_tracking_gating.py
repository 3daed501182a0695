"""Gating (pacnav_onboard/core/tracking/gating.py, docs/design.md §5) against a direct chi-square
computation: the threshold from the closed-form chi-square distribution with 3 degrees of freedom, d²
and ln det S from NumPy. The references also serve tests/test_compiled.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pacnav_onboard.config.settings import TrackerSettings
from pacnav_onboard.core.messages import DetectionFrame
from pacnav_onboard.core.tracking import gating
from pacnav_onboard.core.tracking.tracker import Tracker


def chi2_cdf_3(x):
    """P(χ²₃ ≤ x) = erf(√(x/2)) − √(2x/π) e^(−x/2)."""
    return math.erf(math.sqrt(x / 2.0)) - math.sqrt(2.0 * x / math.pi) * math.exp(-x / 2.0)


def chi2_quantile_3(p):
    """The x with P(χ²₃ ≤ x) = p, by bisection."""
    lo, hi = 0.0, 200.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if chi2_cdf_3(mid) < p else (lo, mid)
    return 0.5 * (lo + hi)


def reference_d2_logdet(x, P, z, R):
    """d² = νᵀ S⁻¹ ν and ln det S for S = H P Hᵀ + R (P symmetrised), or None when S is not positive
    definite."""
    S = 0.5 * (P[:3, :3] + P[:3, :3].T) + R
    if not np.all(np.isfinite(S)) or not np.all(np.isfinite(z - x[:3])):
        return None
    sign, logdet = np.linalg.slogdet(S)
    if sign <= 0 or np.linalg.eigvalsh(S)[0] <= 0:
        return None
    nu = z - x[:3]
    return float(nu @ np.linalg.solve(S, nu)), float(logdet)


def reference_compatible(a, b):
    return a == b or min(a, b) < 0


def reference_gate(x, P, z, R, track_ids, detection_ids, gate_d2):
    """Every pair: allowed when the identities may be one drone's and d² ≤ gate; cost d² + ln det S,
    else `gating.FORBIDDEN_COST`."""
    allowed = np.zeros((len(x), len(z)), dtype=bool)
    cost = np.full((len(x), len(z)), gating.FORBIDDEN_COST)
    for t in range(len(x)):
        for d in range(len(z)):
            pair = reference_d2_logdet(x[t], P[t], z[d], R[d])
            if reference_compatible(track_ids[t], detection_ids[d]) and pair is not None and pair[0] <= gate_d2:
                allowed[t, d] = True
                cost[t, d] = pair[0] + pair[1]
    return allowed, cost


@pytest.mark.parametrize("probability", [0.9, 0.99, 0.999, 0.9999])
def test_gate_threshold_is_the_chi_square_quantile_with_3_degrees_of_freedom(probability):
    assert gating.gate_threshold(probability) == pytest.approx(chi2_quantile_3(probability), rel=1e-9)


def test_gate_allows_the_pairs_within_the_quantile_at_their_cost():
    rng = np.random.default_rng(4)
    n_t, n_d = 5, 7
    x = np.column_stack([rng.normal(0, 1.0, (n_t, 3)), rng.normal(0, 1, (n_t, 3))])
    a = rng.normal(0, 0.3, (n_t, 6, 6))
    P = a @ np.swapaxes(a, 1, 2) + 0.01 * np.eye(6)
    z = rng.normal(0, 1.0, (n_d, 3))
    b = rng.normal(0, 0.1, (n_d, 3, 3))
    R = b @ np.swapaxes(b, 1, 2) + 0.001 * np.eye(3)
    track_ids, detection_ids = rng.choice([-1, 1, 2], n_t), rng.choice([-1, 1, 2], n_d)
    gate_d2 = chi2_quantile_3(0.99)
    allowed, cost = gating.gate(x, P, z, R, track_ids, detection_ids, gate_d2)
    ref_allowed, ref_cost = reference_gate(x, P, z, R, track_ids, detection_ids, gate_d2)
    assert allowed.tolist() == ref_allowed.tolist() and 0 < allowed.sum() < allowed.size
    np.testing.assert_allclose(cost, ref_cost, rtol=1e-10)


def test_identities_that_differ_are_never_compatible():
    assert [gating.compatible(a, b) for a, b in [(1, 1), (1, 2), (-1, 2), (3, -1), (-1, -1)]] == \
           [True, False, True, True, True]


def offset_at_d2(S, d2, direction):
    """The offset ν along `direction` with νᵀ S⁻¹ ν = d²."""
    u = np.asarray(direction, dtype=float)
    return u * math.sqrt(d2 / (u @ np.linalg.solve(S, u)))


@pytest.mark.parametrize("probability", [0.99, 0.999])
@pytest.mark.parametrize("direction", [(1.0, 0.0, 0.0), (0.3, -1.0, 0.5)])
def test_a_detection_just_inside_the_chi_square_gate_is_associated_and_one_just_outside_is_not(probability,
                                                                                              direction):
    """One confirmed track at a known point with a known covariance; the next detection, at the same
    time, is placed at d² = (1 ± 1 %) × the χ²₃ quantile of the gate probability against
    S = P_pos + R = 2 R. Inside, it updates the track; outside, it starts another."""
    settings = TrackerSettings(confirm_hits=1, confirm_window=1, gate_probability=probability)
    cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.02, 0.005], [0.0, 0.005, 0.03]])
    gate_d2 = chi2_quantile_3(probability)
    for factor, associated in ((0.99, True), (1.01, False)):
        tracker = Tracker(settings)
        tracker.process(DetectionFrame(0.0, [[5.0, 1.0, 0.0]], [cov], [-1]), np.zeros(3), 0.0)
        (track,) = tracker.confirmed(0.0)
        S = track.position_covariance_m2 + cov
        np.testing.assert_allclose(S, 2 * cov, rtol=1e-12)
        z = track.position_enu_m + offset_at_d2(S, factor * gate_d2, direction)
        report = tracker.process(DetectionFrame(0.0, [z], [cov], [-1]), np.zeros(3), 0.0)
        assert (report.assigned, report.started) == ((1, 0) if associated else (0, 1)), factor
        assert tracker.track_count == (1 if associated else 2)
