"""Batched least-squares velocity solves that never raise.

`np.linalg.solve` and `cholesky` raise for the whole batch when one matrix is singular; a batch of
episodes must instead carry on and mark that one episode. These kernels factor many small
symmetric systems at once with the loops over the (fixed, small) matrix size and the arithmetic
vectorised over the episode axis.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def ldl_solve(M: Array, b: Array) -> tuple[Array, Array]:
    """Solve M x = b for symmetric positive (semi)definite M (B, n, n), b (B, n) or (B, n, k).

    Returns x and a conditioning indicator: the smallest LDLᵀ pivot over the largest diagonal
    entry of M. It is ≤ 1/cond(M) in order of magnitude; non-positive means singular, and then x
    is NaN for that episode (never an exception).
    """
    n = M.shape[-1]
    vec = b.ndim == 2
    rhs = b[..., None] if vec else b
    L = np.zeros_like(M)
    D = np.empty(M.shape[:-1])
    for j in range(n):
        s = M[:, j, j] - np.einsum("bk,bk,bk->b", L[:, j, :j], L[:, j, :j], D[:, :j])
        D[:, j] = s
        L[:, j, j] = 1.0
        safe = np.where(s > 0, s, np.nan)
        if j + 1 < n:
            cross = np.einsum("bik,bk,bk->bi", L[:, j + 1 :, :j], L[:, j, :j], D[:, :j])
            L[:, j + 1 :, j] = (M[:, j + 1 :, j] - cross) / safe[:, None]
    # forward, diagonal and backward substitution
    y = np.empty_like(rhs)
    for i in range(n):
        y[:, i] = rhs[:, i] - np.einsum("bk,bkr->br", L[:, i, :i], y[:, :i])
    y = y / np.where(D > 0, D, np.nan)[..., None]
    x = np.empty_like(y)
    for i in reversed(range(n)):
        x[:, i] = y[:, i] - np.einsum("bk,bkr->br", L[:, i + 1 :, i], x[:, i + 1 :])
    scale = np.max(np.diagonal(M, axis1=-2, axis2=-1), axis=-1)
    ratio = np.min(D, axis=-1) / np.where(scale > 0, scale, np.nan)
    return (x[..., 0] if vec else x), ratio


def pinv_apply(J: Array, e: Array) -> tuple[Array, Array]:
    """pinv(J) @ e for a batch J (B, m, 6), e (B, m), and the conditioning indicator.

    Tall or square J (m ≥ 6): normal equations (Jᵀ J) x = Jᵀ e. Wide J (m < 6, rank at most m):
    the minimum-norm solution Jᵀ (J Jᵀ)⁻¹ e.
    """
    Jt = np.swapaxes(J, -1, -2)
    if J.shape[-2] >= J.shape[-1]:
        return ldl_solve(Jt @ J, (Jt @ e[..., None])[..., 0])
    y, ratio = ldl_solve(J @ Jt, e)
    return (Jt @ y[..., None])[..., 0], ratio


def pinv(J: Array) -> tuple[Array, Array]:
    """Batched pseudo-inverse (B, 6, m) of full-rank J (B, m, 6) and the conditioning indicator."""
    Jt = np.swapaxes(J, -1, -2)
    if J.shape[-2] >= J.shape[-1]:
        return ldl_solve(Jt @ J, Jt)
    y, ratio = ldl_solve(J @ Jt, np.broadcast_to(np.eye(J.shape[-2]), (len(J), *J.shape[-2:])))
    return Jt @ y, ratio


def condition_number(J: Array) -> Array:
    """Exact 2-norm condition number of each J (B, m, 6) from its singular values."""
    sv = np.linalg.svd(J, compute_uv=False)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.all(np.isfinite(J), axis=(-2, -1)), sv[:, 0] / sv[:, -1], np.inf)
