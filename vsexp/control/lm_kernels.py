"""The compiled step of LM with a constant Jacobian (`control.lm`): v = M e, one product of the
damped operator M (6, m) formed once per damping with the error e (B, m), without the
(B, 6, m) temporary of numpy's broadcast product. Episodes whose operators are the same (the
same desired image, camera, depth and μ: a sweep over starts, gains or seeds) share one, read
from memory once a step for all of them (at 66,000 intensities an operator is 3.2 MB, and
reading it was the step's cost).

Each sum runs in the order `geometry.linalg.rowsum` adds its m terms (strictly in order where
m <= its `_LONG`, else numpy's pairwise summation of a contiguous row: blocks of at most 128
terms summed with eight accumulators, halved at multiples of 8), so the step has the bits of
`lm.operator_apply` and depends on m alone, never on the batch.
"""

from __future__ import annotations

import numba
import numpy as np

from vsexp.geometry.jit import OPTIONS, kernel
from vsexp.geometry.linalg import _LONG

_OP_S = 1e-6  # interpreted seconds per scalar operation (as `geometry.kernels`)
_BLOCK = 128  # numpy's PW_BLOCKSIZE
_U = numba.uint64  # (unsigned and signed integers mixed are floats to numba: every term is _U)


@numba.njit(**OPTIONS)
def _block(a, b, lo, n):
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
def _schedule(m):
    """numpy's pairwise summation of m (> `_BLOCK`) terms as a program: the recursion (a block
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
        if k <= _BLOCK:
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


@kernel(numba.void(numba.float64[:, :, ::1], numba.int64[::1], numba.float64[:, ::1],
                   numba.float64[:, ::1]),
        compile_s=2, interpreted_s=lambda M, group, e, out: _OP_S * 3 * out.size * e.shape[1])
def operator_product(M, group, e, out):
    """out[b, i] = Σ_k M[group[b], i, k] e[b, k] in `rowsum`'s order (the module docstring); M
    (U, n, m), the distinct operators, group (B,) each episode's (in [0, U)), e (B, m), out
    (B, n). The episodes of one operator go together, block by block of the sum, so each block
    of M is read from memory once a call however many episodes share it (the sums, and so the
    bits, are each episode's own)."""
    U, n, m = M.shape
    B = e.shape[0]
    if m <= _BLOCK:
        for b in range(B):
            eb = e[b]
            for i in range(n):
                row = M[group[b], i]
                if m == 0:
                    out[b, i] = 0.0
                elif m <= _LONG:
                    acc = row[0] * eb[0]
                    for k in range(1, m):
                        acc += row[k] * eb[k]
                    out[b, i] = acc
                else:
                    out[b, i] = _block(row, eb, 0, m)
        return
    ops, lo, size, deepest = _schedule(m)
    order = np.argsort(group, kind="mergesort")
    s = 0
    while s < B:
        u = group[order[s]]
        t = s
        while t < B and group[order[t]] == u:
            t += 1
        G = t - s
        vals = np.empty((deepest, n, G))
        top = 0
        for op in ops:
            if op >= 0:
                for g in range(G):
                    eb = e[order[s + g]]
                    for i in range(n):
                        vals[top, i, g] = _block(M[u, i], eb, lo[op], size[op])
                top += 1
            else:
                top -= 1
                for i in range(n):
                    for g in range(G):
                        vals[top - 1, i, g] = vals[top - 1, i, g] + vals[top, i, g]
        for g in range(G):
            for i in range(n):
                out[order[s + g], i] = vals[0, i, g]
        s = t
