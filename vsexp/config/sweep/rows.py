"""Distinct rows of a float array, counted exactly in little memory (a 64-bit hash per row)."""

from __future__ import annotations

from typing import Any

import numpy as np

from vsexp.geometry import rng

_MIX, _AVALANCHE = rng.GOLDEN, rng.M1  # SplitMix64's odd 64-bit constants (`geometry.rng`)
_PAIRS = 1 << 16  # rows hashed, or compared, at once


def distinct_rows(x: Any) -> int:
    """How many distinct rows (by their bits) an array (n, k) of floats has, exactly, in about
    two n-long integer arrays of extra memory (np.unique(x, axis=0) copies and sorts the rows
    themselves): each row hashed to 64 bits and the distinct hashes counted; the rows whose hash
    repeats are ordered by it, neighbours of one hash compared, and a run of one hash holding
    different rows (a collision) counted by np.unique of its rows alone. `x` may instead be
    an object read like the array, whose `pieces()` give its rows in order (`draws.Draws`):
    it is then read a piece at a time, never held whole."""
    n = len(x)
    if n == 0:
        return 0
    pieces = x.pieces() if hasattr(x, "pieces") else (x[s:s + _PAIRS] for s in range(0, n, _PAIRS))
    h = np.empty(n, dtype=np.uint64)
    start = 0
    for piece in pieces:
        h[start:start + len(piece)] = _row_hashes(_bits(piece))
        start += len(piece)
    s = np.sort(h)
    repeated = np.unique(s[1:][s[1:] == s[:-1]])
    count = n - int(np.count_nonzero(s[1:] == s[:-1]))
    del s
    if not len(repeated):
        return count
    rows = np.flatnonzero(np.isin(h, repeated))
    rows = rows[np.argsort(h[rows], kind="stable")]
    h = h[rows]
    same = np.flatnonzero(h[1:] == h[:-1])  # rows[i] and rows[i + 1] share a hash
    differ = []
    for start in range(0, len(same), _PAIRS):
        i = same[start:start + _PAIRS]
        unequal = (_bits(x[rows[i]]) != _bits(x[rows[i + 1]])).any(axis=1)
        differ.extend(i[unequal].tolist())
    for value in np.unique(h[differ]):  # a collision: count its run's rows exactly
        run = rows[np.flatnonzero(h == value)]
        count += len(np.unique(_bits(x[run]), axis=0)) - 1
    return count


def _bits(x: np.ndarray) -> np.ndarray:
    """Rows of floats (m, k) as their bits (m, k) uint64."""
    return np.ascontiguousarray(x, dtype=np.float64).view(np.uint64).reshape(len(x), -1)


def _row_hashes(bits: np.ndarray) -> np.ndarray:
    """A 64-bit hash (m,) of each row of bits (m, k)."""
    h = np.zeros(len(bits), dtype=np.uint64)
    for j in range(bits.shape[1]):
        h ^= bits[:, j]
        h *= _MIX
        h ^= h >> np.uint64(29)
    h *= _AVALANCHE
    return h ^ (h >> np.uint64(32))
