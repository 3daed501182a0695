"""The 3×3 and 6×6 linear algebra the tracker's kernels share (docs/design.md §5), written out.

For one track's 6×6 products and one pair's 3×3 factorisation a LAPACK or NumPy call costs more than
the arithmetic, so these are loops and closed forms, compiled and inlined into their callers.
"""

from __future__ import annotations

import math

from pacnav_onboard.core.compiled import kernel


@kernel
def sandwich(M, C, out, scratch, accumulate=False):
    """out = M C Mᵀ (or out += M C Mᵀ) for a square C and an M of at most 6×6, written out: the 6×6
    products of one track cost less as loops than as calls. `scratch` holds M C (at least M's shape).
    The loops run to 6, the state's size, and skip what lies outside M: with constant trip counts the
    compiler unrolls them, which halves the time of the 6×6 products."""
    rows, inner = M.shape
    for i in range(6):
        if i < rows:
            for j in range(6):
                if j < inner:
                    total = 0.0
                    for m in range(6):
                        if m < inner:
                            total += M[i, m] * C[m, j]
                    scratch[i, j] = total
    for i in range(6):
        if i < rows:
            for j in range(6):
                if j < rows:
                    total = 0.0
                    for m in range(6):
                        if m < inner:
                            total += scratch[i, m] * M[j, m]
                    out[i, j] = out[i, j] + total if accumulate else total


@kernel
def cholesky(a00, a10, a11, a20, a21, a22):
    """The Cholesky factor L (lower triangular, L Lᵀ = A) of the symmetric 3×3 matrix A with this lower
    triangle, as (l00, l10, l11, l20, l21, l22). A pivot that is not positive (A not positive definite,
    or NaN) gives NaN, which spreads to l22."""
    l00 = math.sqrt(a00) if a00 > 0.0 else math.nan
    l10, l20 = a10 / l00, a20 / l00
    d11 = a11 - l10 * l10
    l11 = math.sqrt(d11) if d11 > 0.0 else math.nan
    l21 = (a21 - l20 * l10) / l11
    d22 = a22 - l20 * l20 - l21 * l21
    l22 = math.sqrt(d22) if d22 > 0.0 else math.nan
    return l00, l10, l11, l20, l21, l22


@kernel
def whiten(L, v0, v1, v2):
    """w = L⁻¹ v by forward substitution, for a factor L of `cholesky` (so |w|² = vᵀ A⁻¹ v)."""
    l00, l10, l11, l20, l21, l22 = L
    w0 = v0 / l00
    w1 = (v1 - l10 * w0) / l11
    w2 = (v2 - l20 * w0 - l21 * w1) / l22
    return w0, w1, w2


@kernel
def positive_definite(a00, a10, a11, a20, a21, a22):
    """Whether the symmetric 3×3 matrix with this lower triangle has a Cholesky factor."""
    return cholesky(a00, a10, a11, a20, a21, a22)[5] > 0.0
