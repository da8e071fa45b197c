"""The random block's draws: one stream per key (from the master seed and the key's name alone),
its distributions drawn `_POSE_BATCH` rows at a time (a random pose's draws made again from
the stream's state for the rows asked for: `Draws`), and an axis's cells as one column."""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pandas as pd

from vsexp.config.keys import (
    param,
)
from vsexp.config.poses import (
    format_parts,
    parse_pose,
    rounded_parts,
)
from vsexp.geometry import se3

_POSE_BATCH = 1 << 16
"""Random poses composed at once: their matrices are temporary, 128 bytes a draw, so a sweep
of 10^7 draws never holds them all."""


def _column(key: str, values: Any) -> np.ndarray:
    """Cells of one column for the distinct values of an axis (see module docstring)."""
    if isinstance(values, np.ndarray):
        return values
    kind = param(key).kind
    if kind == "int":
        return np.array(values, dtype=np.int64)
    if all(isinstance(v, float) for v in values):
        return np.array(values, dtype=np.float64)
    if all(isinstance(v, str) for v in values):
        return np.array(values, dtype=object)
    return np.array([v if isinstance(v, str) else json.dumps(v) for v in values], dtype=object)


def _rng(seed: int, key: str) -> np.random.Generator:
    """The stream of one random key: depends on the master seed and the key name only."""
    tag = int.from_bytes(hashlib.blake2b(key.encode(), digest_size=8).digest(), "little")
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(tag,)))


def _draw(key: str, d: dict[str, Any], n: int, seed: int) -> np.ndarray:
    """The cells of n draws of one random key."""
    rng = _rng(seed, key)
    dist = d["dist"]
    with np.errstate(over="ignore", invalid="ignore"):  # `_check_draws` refuses non-finite draws
        if dist == "uniform":
            return rng.uniform(*d["uniform"], size=n)
        if dist == "normal":
            return rng.normal(*d["normal"], size=n)
        if dist == "loguniform":
            lo, hi = np.log(d["loguniform"])
            return np.exp(rng.uniform(lo, hi, size=n))
    if dist == "choice":
        return _column(key, d["values"])[_choice(key, d, n, seed)]
    return np.array(format_parts(_perturbed(d, n, rng)), dtype=object)


def _perturbed(d: dict[str, Any], n: int, rng: np.random.Generator) -> np.ndarray:
    """n draws of a `perturb` distribution as `poses.rounded_parts` (n, 6), all at once (the
    sweep keeps them as `Draws`, made a piece at a time)."""
    return Draws(d, n, rng)[np.arange(n)]


class Draws:
    """n draws of a `perturb` distribution as `poses.rounded_parts`, read like their (n, 6)
    array (`len`, indexing by rows, `pieces` in order) but never held whole: 48 bytes a draw
    would be 458 MiB of a parent at 10^7.

    The stream holds four blocks, each of all n draws (3n normals of the offset's direction, n
    uniforms of its radius, 3n normals of the rotation's axis, n uniforms of its angle). One
    pass through the stream keeps a copy of it at the start of every `_POSE_BATCH` rows of each
    block (a numpy Generator's draws in pieces are its draws at once); rows are then made, a
    piece at a time, from those copies, the same numbers whichever rows are asked for (each
    piece composed alone, as `_perturbed` composes it). The last `_CACHED` pieces made are
    kept: a run's chunks, in row order, make each piece once."""

    _CACHED = 2

    def __init__(self, d: dict[str, Any], n: int, rng: np.random.Generator) -> None:
        self.d, self.n, self.batch = d, n, _POSE_BATCH
        self.T0 = parse_pose(d["perturb"])
        self.shape = (n, 6)
        self.ndim = 2
        self.dtype = np.dtype(np.float64)
        self._states: list[list[np.random.Generator]] = [[] for _ in range(0, n, self.batch)]
        for draw in self._blocks():  # each block's start: the stream past the blocks before
            for b, start in enumerate(range(0, n, self.batch)):
                self._states[b].append(copy.deepcopy(rng))
                draw(rng, min(self.batch, n - start))
        self._made: dict[int, np.ndarray] = {}

    def _blocks(self) -> list[Callable[[np.random.Generator, int], np.ndarray]]:
        rotation = self.d["rotation"]
        return [lambda g, m: g.normal(size=(m, 3)), lambda g, m: g.uniform(size=(m, 1)),
                lambda g, m: g.normal(size=(m, 3)), lambda g, m: g.uniform(0.0, rotation, size=m)]

    def __len__(self) -> int:
        return self.n

    def piece(self, b: int) -> np.ndarray:
        """Rows [b * batch, (b + 1) * batch) of the draws (at most `batch`, 6)."""
        made = self._made.get(b)
        if made is None:
            m = min(self.batch, self.n - b * self.batch)
            direction, radius, axis, angle = (
                draw(copy.deepcopy(g), m)
                for draw, g in zip(self._blocks(), self._states[b], strict=True))
            direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
            offset = direction * (self.d["translation"] * np.cbrt(radius))
            axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
            T = self.T0 @ se3.angle_axis(angle, axis)
            T[:, :3, 3] = self.T0[:3, 3] + offset
            made = rounded_parts(T)
            self._made = {**dict(list(self._made.items())[1 - self._CACHED:]), b: made}
        return made

    def pieces(self) -> Iterator[np.ndarray]:
        """Every draw, `batch` rows at a time, in order."""
        for b in range(len(self._states)):
            yield self.piece(b)

    def take(self, rows: np.ndarray) -> _Taken:
        """The draws at sorted `rows`, read like `Draws` (a piece at a time), not made here."""
        return _Taken(self, rows)

    def __getitem__(self, rows: Any) -> np.ndarray:
        """The draws at `rows` (integer positions, any order) (len(rows), 6)."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        out = np.empty((len(rows), 6))
        which = rows // self.batch
        order = np.argsort(which, kind="stable")
        bounds = np.searchsorted(which[order], np.arange(len(self._states) + 1))
        for b in np.flatnonzero(np.diff(bounds)).tolist():
            at = order[bounds[b]:bounds[b + 1]]
            out[at] = self.piece(b)[rows[at] - b * self.batch]
        return out


class _Taken:
    """Some rows of `Draws`, read like it: `len`, indexing by rows, `pieces` in order."""

    def __init__(self, draws: Draws, rows: np.ndarray) -> None:
        self.draws, self.rows = draws, np.asarray(rows, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, rows: Any) -> np.ndarray:
        return self.draws[self.rows[rows]]

    def pieces(self) -> Iterator[np.ndarray]:
        for start in range(0, len(self.rows), self.draws.batch):
            yield self.draws[self.rows[start:start + self.draws.batch]]


def distinct_codes(draws: Draws) -> tuple[np.ndarray, np.ndarray]:
    """(texts (m,) objects, codes (n,)): each distinct draw's `poses.format_parts` text, in
    order of first appearance, and the code of every draw into them (draws equal in value share
    one), a piece at a time: each draw hashed (`rows`), the hashes factorised, and every draw
    compared with the first of its hash; were two different draws to share a hash (a 2^-64
    chance a pair), the codes come from np.unique of every draw at once instead."""
    from vsexp.config.sweep.rows import _bits, _row_hashes

    n = len(draws)
    h = np.empty(n, dtype=np.uint64)
    start = 0
    for piece in draws.pieces():  # + 0.0: -0.0 as 0.0, which it equals
        h[start:start + len(piece)] = _row_hashes(_bits(piece + 0.0))
        start += len(piece)
    codes = pd.factorize(h)[0]
    del h
    first = np.empty(int(codes.max()) + 1 if n else 0, dtype=np.int64)
    first[codes[::-1]] = np.arange(n - 1, -1, -1)  # the last written, the first appearance
    start = 0
    for piece in draws.pieces():
        if (piece != draws[first[codes[start:start + len(piece)]]]).any():
            uniq, codes = np.unique(draws[np.arange(n)], axis=0, return_inverse=True)
            return np.array(format_parts(uniq), dtype=object), codes.reshape(-1)
        start += len(piece)
    texts = [np.array(format_parts(p), dtype=object) for p in draws.take(first).pieces()]
    return (np.concatenate(texts) if texts else np.empty(0, dtype=object)), codes


def _choice(key: str, d: dict[str, Any], n: int, seed: int) -> np.ndarray:
    """The positions in `d["values"]` of n draws of a choice."""
    return _rng(seed, key).integers(len(d["values"]), size=n)
