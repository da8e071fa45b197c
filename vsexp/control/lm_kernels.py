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

from vsexp.geometry.jit import kernel
from vsexp.geometry.linalg import _LONG
from vsexp.geometry.pairwise import BLOCK as _BLOCK
from vsexp.geometry.pairwise import block as _block
from vsexp.geometry.pairwise import schedule as _schedule

_OP_S = 1e-6  # interpreted seconds per scalar operation (as `geometry.kernels`)


@kernel(numba.void(numba.float64[:, :, ::1], numba.int64[::1], numba.float64[:, ::1],
                   numba.float64[:, ::1]),
        compile_s=2, interpreted_s=lambda M, group, e, out: _OP_S * 3 * out.size * e.shape[1])
def operator_product(M, group, e, out):
    """out[b, i] = Σ_k M[group[b], i, k] e[b, k] in `rowsum`'s order (the module docstring); M
    (U, n, m), the distinct operators, group (B,) each episode's (in [0, U)), e (B, m), out
    (B, n). The episodes of one operator go together, block by block of the sum, so each block
    of M is read from memory once a call however many episodes share it (the sums, and so the
    bits, are each episode's own)."""
    n, m = M.shape[1], M.shape[2]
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
