"""Depth sources: where an interaction matrix's 3-D information comes from (`controller.depth`).

A source is an object the IBVS law holds; each feature type declares the sources it supports
(`FeatureType.depth_sources`), so a source a feature cannot use is refused at validation, never
run. `TrueDepth` and `ConstantDepth` serve every feature through its own `depth_true` /
`depth_constant`; the point-feature estimator of Eq. 15.13 is `features.points.EstimatedDepth`.

The protocol: `start(ep)` gives the source's per-episode state (a `Batch`, or None);
`current(features, obs, ep, state)` the depth information for this step's Jacobian;
`desired(features, ep, observe_goal)` that for the Jacobian at the goal; `update(state, obs,
v, cam)` learns from the step's motion; `estimate(state)` the depths it believes (B, N), or
None; `error(state, Z)` the largest relative error of those (B,), or None.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass
class Batch:
    """Per-episode arrays (episode axis first); `take` keeps the rows `keep` of every array
    field (and of nested `Batch` fields, alone or in a tuple), so compaction never names a
    field."""

    def take(self, keep: NDArray) -> Batch:
        return type(self)(**{f.name: _take(getattr(self, f.name), keep) for f in fields(self)})


def _take(v: Any, keep: NDArray) -> Any:
    """The rows `keep` of a field: of an array, a `Batch` or a tuple of them; else v itself."""
    if isinstance(v, Batch):
        return v.take(keep)
    if isinstance(v, np.ndarray):
        return v[keep]
    if isinstance(v, tuple):
        return tuple(_take(x, keep) for x in v)
    return v


class TrueDepth:
    """The true depth information of the current view (and of the goal's view)."""

    name = "true"

    def start(self, ep) -> None:
        return None

    def current(self, features, obs, ep, state) -> Any:
        return features.depth_true(obs)

    def desired(self, features, ep, observe_goal) -> Any:
        return features.depth_true(observe_goal())

    def update(self, state, obs, v, cam) -> None:
        return None

    def estimate(self, state) -> None:
        return None

    def error(self, state, Z) -> None:
        return None


class ConstantDepth(TrueDepth):
    """A constant depth per point and episode (`Episodes.depth`, (B, N)), now and at the goal."""

    name = "constant"

    def current(self, features, obs, ep, state) -> Any:
        return features.depth_constant(ep.depth)

    def desired(self, features, ep, observe_goal) -> Any:
        return features.depth_constant(ep.depth)
