"""Batched least-squares velocity solves that never raise.

`np.linalg.solve` and `cholesky` raise for the whole batch when one matrix is singular; a batch of
episodes must instead carry on and mark that one episode. These solves factor many small
symmetric systems at once with the compiled kernels of `vsexp.geometry.kernels`, the episode axis
last and contiguous.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vsexp.geometry import jacobi, kernels

Array = NDArray[np.float64]


def _columns(J: Array) -> Array:
    """J (B, m, n) as contiguous (n, m, B): free when J is a transposed view of such a buffer."""
    C = J.transpose(2, 1, 0)
    return C if C.flags.c_contiguous else np.ascontiguousarray(C)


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


def pinv_apply(J: Array, e: Array) -> tuple[Array, Array]:
    """pinv(J) @ e for a batch J (B, m, 6), e (B, m), and the conditioning indicator.

    Tall or square J (m ≥ 6): normal equations (Jᵀ J) x = Jᵀ e. Wide J (m < 6, rank at most m):
    the minimum-norm solution Jᵀ (J Jᵀ)⁻¹ e. The indicator is the smallest LDLᵀ pivot over the
    largest diagonal entry: of the order of 1/cond(J)², non-positive or NaN when singular (and
    then the solution is NaN for that episode, never an exception).
    """
    C = _columns(J)  # (6, m, B)
    E = np.ascontiguousarray(e.T)[None]  # (1, m, B)
    if J.shape[-2] >= J.shape[-1]:
        x, ratio = kernels.normal_solve(C, E, rhs_of_rows=True)
        return x[:, 0].T, ratio
    R = C.transpose(1, 0, 2)  # rows of J: (m, 6, B)
    y, ratio = kernels.normal_solve(R, E.transpose(1, 0, 2))  # (J Jᵀ) y = e
    return kernels.products(C, y.transpose(1, 0, 2))[:, 0].T, ratio


def pinv(J: Array) -> tuple[Array, Array]:
    """Batched pseudo-inverse (B, 6, m) of full-rank J (B, m, 6) and the conditioning indicator."""
    C = _columns(J)
    m, n, B = J.shape[-2], J.shape[-1], J.shape[0]
    if m >= n:
        X, ratio = kernels.normal_solve(C, C)  # (JᵀJ) X = Jᵀ: (n, m, B)
        return X.transpose(2, 0, 1), ratio
    R = C.transpose(1, 0, 2)
    eye = np.broadcast_to(np.eye(m)[:, :, None], (m, m, B))
    Y, ratio = kernels.normal_solve(R, eye)  # (J Jᵀ) Y = I: (m, m, B)
    return kernels.products(C, Y.transpose(1, 0, 2)).transpose(2, 0, 1), ratio  # Jᵀ Y


JACOBI_ROWS = 32
"""condition_number's method by the matrix's longer side, never by the batch (an episode's value
must not depend on its neighbours): up to this many, one-sided Jacobi on 64 episodes side by
side; longer (photometric features), LAPACK, whose one call per episode is then the cheaper."""


def condition_number(J: Array) -> Array:
    """Exact 2-norm condition number of each J (B, m, n) from its singular values; inf where J
    is not finite. Both methods (`JACOBI_ROWS`) agree to rounding (`tests/test_jacobi.py`)."""
    finite = np.all(np.isfinite(J), axis=(-2, -1))
    if max(J.shape[-2:]) > JACOBI_ROWS:
        sv = np.linalg.svd(np.where(finite[:, None, None], J, 0.0), compute_uv=False)
    else:
        rows = np.ascontiguousarray((J if J.shape[-2] >= J.shape[-1] else J.transpose(0, 2, 1))
                                    .transpose(2, 1, 0), dtype=np.float64)  # (min(m, n), ., B)
        sv = np.empty((J.shape[0], rows.shape[0]))
        jacobi.singular_values(rows, sv)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(finite, sv[:, 0] / sv[:, -1], np.inf)


def norm(x: Array) -> Array:
    """Euclidean norm over the last axis, summed in a fixed order (see `rowsum`); a long one
    (photometric features) by the compiled `pairwise.row_sum_squares`, the same bits without the
    temporary of the squares."""
    m = x.shape[-1] if x.ndim else 0
    if m > _LONG and x.dtype == np.float64:
        from vsexp.geometry.pairwise import row_sum_squares

        flat = np.ascontiguousarray(x).reshape(-1, m)
        out = np.empty(len(flat))
        row_sum_squares(flat, out)
        return np.sqrt(out).reshape(x.shape[:-1])
    return np.sqrt(rowsum(np.moveaxis(x * x, -1, 0)))
