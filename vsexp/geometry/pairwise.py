"""numpy's pairwise summation, compiled: the order in which numpy sums a contiguous row of more
than a few terms (`geometry.linalg.rowsum`'s long sums), so compiled code can form such sums
(of products, of squares) without their temporary and keep numpy's bits: blocks of at most
128 terms summed with eight accumulators, halved at multiples of 8 (numpy's
`pairwise_sum`, `PW_BLOCKSIZE`).
"""

from __future__ import annotations

import numba
import numpy as np

from vsexp.geometry.jit import OPTIONS, kernel

_OP_S = 1e-6  # interpreted seconds per scalar operation (as `geometry.kernels`)
BLOCK = 128  # numpy's PW_BLOCKSIZE
_U = numba.uint64  # (unsigned and signed integers mixed are floats to numba: every term is _U)


@numba.njit(**OPTIONS)
def block(a, b, lo, n):
    """Σ a[k] b[k] over k in [lo, lo + n), numpy's pairwise leaf (n < 8: in order; else eight
    accumulators, then the rest in order). The indices are unsigned (`_U`): numba then reads
    a[k] without the test of a negative index, twice as fast."""
    if n < 8:
        res = 0.0
        for k in range(lo, lo + n):
            res += a[k] * b[k]
        return res
    k, end = _U(lo), _U(lo + n - n % 8)
    r0 = a[k] * b[k]
    r1 = a[k + _U(1)] * b[k + _U(1)]
    r2 = a[k + _U(2)] * b[k + _U(2)]
    r3 = a[k + _U(3)] * b[k + _U(3)]
    r4 = a[k + _U(4)] * b[k + _U(4)]
    r5 = a[k + _U(5)] * b[k + _U(5)]
    r6 = a[k + _U(6)] * b[k + _U(6)]
    r7 = a[k + _U(7)] * b[k + _U(7)]
    k += _U(8)
    while k < end:
        r0 += a[k] * b[k]
        r1 += a[k + _U(1)] * b[k + _U(1)]
        r2 += a[k + _U(2)] * b[k + _U(2)]
        r3 += a[k + _U(3)] * b[k + _U(3)]
        r4 += a[k + _U(4)] * b[k + _U(4)]
        r5 += a[k + _U(5)] * b[k + _U(5)]
        r6 += a[k + _U(6)] * b[k + _U(6)]
        r7 += a[k + _U(7)] * b[k + _U(7)]
        k += _U(8)
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while k < _U(lo + n):
        res += a[k] * b[k]
        k += _U(1)
    return res


@numba.njit(**OPTIONS)
def schedule(m):
    """numpy's pairwise summation of m (> `BLOCK`) terms as a program: the recursion (a block
    of at most 128 terms, else the first half, rounded down to a multiple of 8, then the rest)
    in post-order, `ops[k]` >= 0 a leaf (its terms [lo[ops[k]], lo + n[ops[k]])), -1 the sum of
    the two values last computed (left + right), and the deepest stack it needs."""
    cap = 2 * (m // 32) + 8  # leaves hold more than 56 terms each
    ops = np.empty(cap, np.int64)
    lo_out = np.empty(cap, np.int64)
    n_out = np.empty(cap, np.int64)
    lo_s = np.empty(128, np.int64)
    n_s = np.empty(128, np.int64)
    seen = np.zeros(128, np.bool_)
    top, nops, nleaf, depth, deepest = 1, 0, 0, 0, 0
    lo_s[0], n_s[0], seen[0] = 0, m, False
    while top > 0:
        top -= 1
        lo, k = lo_s[top], n_s[top]
        if k <= BLOCK:
            lo_out[nleaf], n_out[nleaf] = lo, k
            ops[nops] = nleaf
            nleaf += 1
            depth += 1
            deepest = max(deepest, depth)
        elif seen[top]:
            ops[nops] = -1
            depth -= 1
        else:
            half = k // 2
            half -= half % 8
            seen[top] = True
            top += 1
            lo_s[top], n_s[top], seen[top] = lo + half, k - half, False
            lo_s[top + 1], n_s[top + 1], seen[top + 1] = lo, half, False
            top += 2
            # the node itself (seen) stays below its two children: it adds them when popped
            continue
        nops += 1
    return ops[:nops], lo_out[:nleaf], n_out[:nleaf], deepest


@numba.njit(**OPTIONS)
def dot(a, b, n):
    """Σ a[k] b[k] (k < n) in numpy's pairwise order (`block`, `schedule`)."""
    if n <= BLOCK:
        return block(a, b, 0, n)
    ops, lo, size, deepest = schedule(n)
    vals = np.empty(deepest)
    top = 0
    for op in ops:
        if op >= 0:
            vals[top] = block(a, b, lo[op], size[op])
            top += 1
        else:
            top -= 1
            vals[top - 1] = vals[top - 1] + vals[top]
    return vals[0]


@kernel(numba.void(numba.float64[:, ::1], numba.float64[::1]), compile_s=1,
        interpreted_s=lambda x, out: _OP_S * 2 * x.size)
def row_sum_squares(x, out):
    """out[b] = Σ_k x[b, k]² in numpy's pairwise order: the bits of `(x * x).sum(axis=-1)` of a
    contiguous x (B, m), m > 0, without its (B, m) temporary."""
    for b in range(x.shape[0]):
        out[b] = dot(x[b], x[b], x.shape[1])
