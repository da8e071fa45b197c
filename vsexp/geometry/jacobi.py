"""Singular values of many small matrices by one-sided Jacobi, compiled.

The exact condition number of each episode's interaction matrix at step 0 (`linalg.
condition_number`, for matrices up to `linalg.JACOBI_ROWS` rows) was numpy's batched SVD, one
LAPACK call per episode: at B = 8192 point-IBVS episodes a sixth of the whole run. One-sided
(Hestenes) Jacobi rotates pairs of columns until they are orthogonal; the singular values are
then the columns' norms (Demmel & Veselić, "Jacobi's method is more accurate than QR", SIAM J.
Matrix Anal. Appl. 13(4), 1992: it finds even the smallest singular value to high relative
accuracy, where bidiagonalisation is accurate only relative to the largest). Each episode's
arithmetic is its own, so its values are the same bits in any batch; against LAPACK they agree
to rounding (`tests/test_jacobi.py`: to 1e-13 of the largest value, and the condition number to
rtol 1e-13 + 1e-15 cond).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from vsexp.geometry.kernels import _OP_S, _compile

ORTHOGONAL = 1e-15
"""A pair of columns counts as orthogonal when |cᵢ·cⱼ| ≤ ORTHOGONAL ‖cᵢ‖ ‖cⱼ‖."""
MAX_SWEEPS = 60
"""Sweeps over all pairs; a few (6–10) make a 8 × 6 matrix orthogonal to rounding."""


LANES = 64
"""Episodes rotated side by side (fewer in a smaller batch): each statement is a loop over them
(SIMD). A lane whose columns are already orthogonal gets the rotation c = 1, s = 0, which leaves
its numbers as they are, bit for bit, so its values do not depend on the episodes beside it."""


@_compile(numba.void(numba.float64[:, :, ::1], numba.float64[:, ::1]), compile_s=4,
          interpreted_s=lambda A, out: _OP_S * 8 * A.size * A.shape[0])
def singular_values(A, out):
    """The singular values of each matrix A[:, :, b] (n, m), n ≤ m, given by its n rows (the
    episode axis last: `linalg._columns` of J), into out (B, n), largest first. A matrix that is
    not finite gives NaN values."""
    n, m, B = A.shape
    W = min(LANES, B)
    X, a, g = np.empty((n, m, W)), np.empty((n, W)), np.empty(W)
    t, c, s = np.empty(W), np.empty(W), np.empty(W)
    bad, sv = np.empty(W, np.bool_), np.empty(n)
    for b0 in range(0, B, W):
        w = min(W, B - b0)
        bad[:] = False
        for i in range(n):
            for k in range(m):
                for q in range(w):
                    x = A[i, k, b0 + q]
                    bad[q] |= not math.isfinite(x)
                    X[i, k, q] = x
                for q in range(w, W):
                    X[i, k, q] = 0.0
        for q in range(w):
            if bad[q]:
                for i in range(n):
                    for k in range(m):
                        X[i, k, q] = 0.0
        for _ in range(MAX_SWEEPS):
            for i in range(n):
                for q in range(W):
                    a[i, q] = 0.0
                for k in range(m):
                    for q in range(W):
                        a[i, q] += X[i, k, q] * X[i, k, q]
            rotated = False
            for i in range(n - 1):
                for j in range(i + 1, n):
                    for q in range(W):
                        g[q] = 0.0
                    for k in range(m):
                        for q in range(W):
                            g[q] += X[i, k, q] * X[j, k, q]
                    for q in range(W):
                        gq, ai, aj = g[q], a[i, q], a[j, q]
                        turn = abs(gq) > ORTHOGONAL * math.sqrt(ai * aj)
                        zeta = (aj - ai) / (2.0 * gq) if turn else 0.0
                        big = abs(zeta) > 1e150  # (1 + ζ²) would overflow: t ≈ 1 / 2ζ
                        tq = 0.5 / zeta if big else math.copysign(1.0, zeta) / (
                            abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                        tq = tq if turn else 0.0
                        cq = 1.0 / math.sqrt(1.0 + tq * tq)
                        t[q], c[q], s[q] = tq, cq, cq * tq
                        rotated |= turn
                    for k in range(m):
                        for q in range(W):
                            x, y = X[i, k, q], X[j, k, q]
                            X[i, k, q] = c[q] * x - s[q] * y
                            X[j, k, q] = s[q] * x + c[q] * y
                    for q in range(W):
                        a[i, q] -= t[q] * g[q]
                        a[j, q] += t[q] * g[q]
            if not rotated:
                break
        for q in range(w):
            for i in range(n):
                sq = 0.0
                for k in range(m):
                    sq += X[i, k, q] * X[i, k, q]
                sv[i] = math.sqrt(sq)
            v = np.sort(sv)
            for i in range(n):
                out[b0 + q, i] = np.nan if bad[q] else v[n - 1 - i]
