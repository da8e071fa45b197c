"""Counter-based random numbers, one independent stream per episode.

An episode's noise must not depend on which batch, chunk or worker ran it, so draws are a pure
function of (episode seed, step, index): a SplitMix64 hash of the counter, turned into normal
deviates by Box–Muller. Vectorised over the whole batch; no generator objects per episode.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

GOLDEN = np.uint64(0x9E3779B97F4A7C15)
"""SplitMix64's increment (2⁶⁴ over the golden ratio, odd)."""
M1 = np.uint64(0xBF58476D1CE4E5B9)
M2 = np.uint64(0x94D049BB133111EB)
"""SplitMix64's two multipliers."""


def mix(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    """SplitMix64's finaliser of x (uint64, an array or a scalar): the one definition, run by
    numpy here and compiled by numba in the fused steps (`control.fused`), which is why this
    module imports no numba (a plan loads it without)."""
    x = (x ^ (x >> np.uint64(30))) * M1
    x = (x ^ (x >> np.uint64(27))) * M2
    return x ^ (x >> np.uint64(31))


def _uniform(seeds: NDArray[np.uint64], counter: NDArray[np.uint64]) -> NDArray[np.float64]:
    """Uniform deviates in (0, 1), one per (seed, counter) pair (broadcast)."""
    with np.errstate(over="ignore"):
        x = mix(mix(seeds + GOLDEN) ^ (counter * GOLDEN + GOLDEN))
    return ((x >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / 2**53)


def normal(seeds: ArrayLike, step: int, shape: tuple[int, ...], stream: int = 0) -> NDArray:
    """Standard normal deviates (B, *shape) for `step` of each episode in the batch.

    `stream` separates independent uses (pixel noise, random initial conditions) of one seed.
    """
    seeds = np.asarray(seeds, dtype=np.uint64).reshape(-1, *([1] * len(shape)))
    n = int(np.prod(shape))
    base = (np.uint64(stream) << np.uint64(48)) + np.uint64(step) * np.uint64(2 * n + 1)
    k = np.arange(n, dtype=np.uint64).reshape(shape)
    u1 = _uniform(seeds, base + 2 * k)
    u2 = _uniform(seeds, base + 2 * k + np.uint64(1))
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2 * np.pi * u2)


def uniform(seeds: ArrayLike, shape: tuple[int, ...], stream: int) -> NDArray:
    """Uniform deviates in (0, 1), (B, *shape), drawn once per episode from its own `stream`
    (for choices made before the first step, such as `vsexp.config.subsets`' random points)."""
    seeds = np.asarray(seeds, dtype=np.uint64).reshape(-1, *([1] * len(shape)))
    k = np.arange(int(np.prod(shape)), dtype=np.uint64).reshape(shape)
    return _uniform(seeds, (np.uint64(stream) << np.uint64(48)) + k)
