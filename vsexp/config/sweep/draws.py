"""The random block's draws: one stream per key (from the master seed and the key's name alone),
its distributions drawn `_POSE_BATCH` rows at a time, and an axis's cells as one column."""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Callable
from typing import Any

import numpy as np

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
    """n draws of a `perturb` distribution as `poses.rounded_parts` (n, 6).

    The stream holds four blocks, each of all n draws (3n normals of the offset's direction, n
    uniforms of its radius, 3n normals of the rotation's axis, n uniforms of its angle); they
    are made `_POSE_BATCH` rows at a time, from a copy of the stream at each block's start (a
    numpy Generator's draws in pieces are its draws at once), so no array of every draw is made
    but the result."""
    T0 = parse_pose(d["perturb"])
    blocks: list[Callable[[np.random.Generator, int], np.ndarray]] = [
        lambda g, m: g.normal(size=(m, 3)), lambda g, m: g.uniform(size=(m, 1)),
        lambda g, m: g.normal(size=(m, 3)), lambda g, m: g.uniform(0.0, d["rotation"], size=m)]
    streams = []
    for i, draw in enumerate(blocks):  # each block's start: the stream past the blocks before
        streams.append(copy.deepcopy(rng) if i < len(blocks) - 1 else rng)
        if i < len(blocks) - 1:
            for start in range(0, n, _POSE_BATCH):
                draw(rng, min(_POSE_BATCH, n - start))
    out = np.empty((n, 6))
    for start in range(0, n, _POSE_BATCH):  # each row alone: the same numbers in any batch
        direction, radius, axis, angle = (draw(g, min(_POSE_BATCH, n - start))
                                          for draw, g in zip(blocks, streams, strict=True))
        direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
        offset = direction * (d["translation"] * np.cbrt(radius))
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
        T = T0 @ se3.angle_axis(angle, axis)
        T[:, :3, 3] = T0[:3, 3] + offset
        out[start:start + _POSE_BATCH] = rounded_parts(T)
    return out


def _choice(key: str, d: dict[str, Any], n: int, seed: int) -> np.ndarray:
    """The positions in `d["values"]` of n draws of a choice."""
    return _rng(seed, key).integers(len(d["values"]), size=n)
