"""The tracker's written-out linear algebra (pacnav_onboard/core/tracking/linalg.py) against NumPy's."""

from __future__ import annotations

import numpy as np
import pytest

from pacnav_onboard.core.tracking import linalg


def lower(A):
    return A[0, 0], A[1, 0], A[1, 1], A[2, 0], A[2, 1], A[2, 2]


def from_lower(a):
    A = np.zeros((3, 3))
    A[np.tril_indices(3)] = a
    return A + np.tril(A, -1).T


def reference_cholesky(a):
    """NumPy's factor of the symmetric matrix with lower triangle `a`, as (l00, l10, l11, l20, l21, l22);
    None when it is not positive definite (or not finite)."""
    if not np.all(np.isfinite(a)):
        return None
    try:
        return lower(np.linalg.cholesky(from_lower(a)))
    except np.linalg.LinAlgError:
        return None


def reference_sandwich(M, C, out, accumulate):
    """M C Mᵀ, added to `out` when accumulating; the new `out`."""
    product = M @ C @ M.T
    return out + product if accumulate else product


@pytest.mark.parametrize("seed", range(5))
def test_cholesky_whiten_and_definiteness_agree_with_numpy(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(0.0, 1.0, (3, 3))
    A = a @ a.T + 0.05 * np.eye(3)
    L = linalg.cholesky(*lower(A))
    np.testing.assert_allclose(L, reference_cholesky(lower(A)), rtol=1e-12)
    v = rng.normal(0.0, 1.0, 3)
    np.testing.assert_allclose(linalg.whiten(L, *v), np.linalg.solve(np.linalg.cholesky(A), v), rtol=1e-10)
    assert linalg.positive_definite(*lower(A))
    shifted = A - (np.linalg.eigvalsh(A)[0] + 1e-3) * np.eye(3)   # smallest eigenvalue -1e-3
    assert reference_cholesky(lower(shifted)) is None and not linalg.positive_definite(*lower(shifted))
    assert np.isnan(linalg.cholesky(*lower(shifted))[5])


@pytest.mark.parametrize("rows, inner", [(6, 6), (6, 3), (3, 3)])
def test_sandwich_is_m_c_mt(rows, inner):
    rng = np.random.default_rng(rows * inner)
    M, C = rng.normal(0.0, 1.0, (rows, inner)), rng.normal(0.0, 1.0, (inner, inner))
    for accumulate in (False, True):
        out = rng.normal(0.0, 1.0, (rows, rows))
        expected = reference_sandwich(M, C, out, accumulate)
        linalg.sandwich(M, C, out, np.empty((6, 6)), accumulate)
        np.testing.assert_allclose(out, expected, rtol=1e-12, atol=1e-12)
