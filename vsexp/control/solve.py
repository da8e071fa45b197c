"""Batched least-squares velocity solves that never raise.

`np.linalg.solve` and `cholesky` raise for the whole batch when one matrix is singular; a batch of
episodes must instead carry on and mark that one episode. These kernels factor many small
symmetric systems at once: the loops run over the (fixed, small) matrix size and every operation
is a vector operation over the episode axis, laid out contiguously (numpy's batched matmul on
6 × 6 matrices is several times slower than this).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def _columns(J: Array) -> Array:
    """J (B, m, n) as contiguous (n, m, B): free when J is a transposed view of such a buffer."""
    C = J.transpose(2, 1, 0)
    return C if C.flags.c_contiguous else np.ascontiguousarray(C)


def _ldl(M: list[list[Array]], rhs: list[Array]) -> tuple[list[Array], Array]:
    """Solve with the LDLᵀ factors of M (lower triangle, entries (B,)); rhs entries (B,) or
    (k, B). Returns the solution entries and min pivot / max diagonal (≤ 0: singular)."""
    n = len(rhs)
    L: list[list[Array]] = [[None] * n for _ in range(n)]
    LD: list[list[Array]] = [[None] * n for _ in range(n)]
    D: list[Array] = []
    for j in range(n):
        s = M[j][j].copy()
        for k in range(j):
            s -= LD[j][k] * L[j][k]
        D.append(s)
        inv = 1.0 / np.where(s > 0, s, np.nan)
        for i in range(j + 1, n):
            t = M[i][j].copy()
            for k in range(j):
                t -= LD[i][k] * L[j][k]
            LD[i][j] = t
            L[i][j] = t * inv
    y: list[Array] = []
    for i in range(n):
        t = rhs[i].copy()
        for k in range(i):
            t -= L[i][k] * y[k]
        y.append(t)
    x: list[Array] = [None] * n
    for i in reversed(range(n)):
        t = y[i] / np.where(D[i] > 0, D[i], np.nan)
        for k in range(i + 1, n):
            t -= L[k][i] * x[k]
        x[i] = t
    scale = np.maximum.reduce([M[i][i] for i in range(n)])
    ratio = np.minimum.reduce(D) / np.where(scale > 0, scale, np.nan)
    return x, ratio


_LONG = 32  # sums over more terms than this reduce along a contiguous last axis


def rowsum(X: Array) -> Array:
    """Σ over the first axis of X (m, ...), in an order that depends on m alone.

    numpy's reductions switch between sequential and pairwise summation with the array's shape
    and layout, so an episode's sum (to the last bit) would depend on how many other episodes
    share its batch. Short sums add rows strictly in order; long ones (photometric features)
    move the summed axis last and contiguous, where numpy always sums pairwise per episode.
    Either way results are identical for any batch, chunk size or worker count.
    """
    if len(X) > _LONG:
        return np.ascontiguousarray(np.moveaxis(X, 0, -1)).sum(axis=-1)
    acc = X[0].copy()
    for row in X[1:]:
        acc += row
    return acc


def _gram(R: Array) -> list[list[Array]]:
    """Lower triangle of the Gram matrix of rows R (n, m, B): G_ij = Σ_m R_i R_j, each (B,)."""
    return [[rowsum(R[i] * R[j]) if j <= i else None for j in range(len(R))]
            for i in range(len(R))]


def pinv_apply(J: Array, e: Array) -> tuple[Array, Array]:
    """pinv(J) @ e for a batch J (B, m, 6), e (B, m), and the conditioning indicator.

    Tall or square J (m ≥ 6): normal equations (Jᵀ J) x = Jᵀ e. Wide J (m < 6, rank at most m):
    the minimum-norm solution Jᵀ (J Jᵀ)⁻¹ e. The indicator is the smallest LDLᵀ pivot over the
    largest diagonal entry: of the order of 1/cond(J)², non-positive when singular (and then
    the solution is NaN for that episode, never an exception).
    """
    C = _columns(J)
    E = np.ascontiguousarray(e.T)
    if J.shape[-2] >= J.shape[-1]:
        x, ratio = _ldl(_gram(C), [rowsum(c * E) for c in C])
        return np.stack(x, axis=-1), ratio
    R = C.transpose(1, 0, 2)  # rows of J: (m, 6, B)
    y, ratio = _ldl(_gram(R), list(E))
    return np.stack([sum(C[i, a] * y[a] for a in range(len(y))) for i in range(len(C))], -1), \
        ratio


def pinv(J: Array) -> tuple[Array, Array]:
    """Batched pseudo-inverse (B, 6, m) of full-rank J (B, m, 6) and the conditioning indicator."""
    C = _columns(J)
    m, n = J.shape[-2], J.shape[-1]
    if m >= n:
        x, ratio = _ldl(_gram(C), list(C))  # solves (JᵀJ) X = Jᵀ, entries (m, B)
        return np.stack(x, axis=0).transpose(2, 0, 1), ratio
    R = C.transpose(1, 0, 2)
    eye = np.broadcast_to(np.eye(m)[:, :, None], (m, m, J.shape[0]))
    y, ratio = _ldl(_gram(R), list(eye))  # (J Jᵀ) Y = I, entries (m, B)
    Y = np.stack(y, axis=0)  # (m, m, B)
    return np.einsum("imb,mkb->bik", C, Y), ratio


def condition_number(J: Array) -> Array:
    """Exact 2-norm condition number of each J (B, m, 6) from its singular values."""
    finite = np.all(np.isfinite(J), axis=(-2, -1))
    sv = np.linalg.svd(np.where(finite[:, None, None], J, 0.0), compute_uv=False)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(finite, sv[:, 0] / sv[:, -1], np.inf)
