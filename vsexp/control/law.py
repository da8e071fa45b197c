"""The protocol every control law follows, so the engine's loop never names a law.

A law is an object built once per batch (its structure: features, Jacobian policy, depth
source, pose estimator); the numbers are the `Episodes` (episode axis first) it is handed.
Each step the engine calls, in order:

- `error(state, ep, obs, k) -> enorm (B,)`: measure, and the norm the stopping rule compares
  with `controller.eterm`;
- `command(state, ep, obs, exact) -> (v (B, 6), singular (B,), jcond (B,))`: the velocity
  before the speed limit, which episodes the law cannot command, and the condition number of
  the Jacobian it inverts (NaN where not computed; `exact` asks for it, at step 0: it then
  also ends an episode above `controller.cond_limit` as singular);
- `motion(state, v, moving, clipped) -> D (B, 4, 4) | None`: the law's own camera motion for
  `controller.motion = "exp"` (None: the exponential of v);
- `moved(state, obs, v, D, cam)`: learn from the step (an estimate carried through the
  motion D, which is None when the exponential of v was applied);
- `condition(state, rows) -> (n,)`: the exact condition number of the matrix this step's
  command inverted, for the episodes the mask `rows` selects (the history's jcond; NaN for a
  law that inverts none). It feeds no metric or status, so a recorded step is any other step;
- `depth_error(state, Z) -> (B,) | None`, `trace(state, ep, Z, T_next) -> dict`: what the
  summary and the history keep of the law's beliefs (its features `s`, depths `z_est`, pose
  estimate `pose_est`).

Optionally, `fused(ep, options) -> stepper | None`: compiled steps for these episodes (see
`vsexp.control.fused`), which the engine runs instead of its generic step where it may (no
history kept, after step 0): stepper(k0, k1, ep, tracks, state, noisy, limit_speed) runs steps
k0 .. k1-1 of every episode to its end, in place on the engine's `Tracks` and the law's state,
and returns each episode's status, last step and error norm. None, or no such method: the
generic step, always.

`start(ep, look)` gives the law's state, a `Batch` of per-episode arrays that the engine
compacts when episodes finish (`state.take(keep)`); look(T) is the noise-free `Observation`
at camera poses T (B, 4, 4). `uses_plane` and `uses_image` say what the observation must hold.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from vsexp.features.base import Observation
from vsexp.features.depth import Batch

Array = NDArray[np.float64]


class Law(Protocol):
    """See the module docstring."""

    uses_plane: bool
    uses_image: bool

    def start(self, ep: Any, look: Callable[[Array], Observation]) -> Batch: ...

    def error(self, state: Batch, ep: Any, obs: Observation, k: int) -> Array: ...

    def command(self, state: Batch, ep: Any, obs: Observation, exact: bool
                ) -> tuple[Array, NDArray, Array]: ...

    def condition(self, state: Batch, rows: NDArray) -> Array: ...

    def motion(self, state: Batch, v: Array, moving: NDArray, clipped: NDArray | None
               ) -> Array | None: ...

    def moved(self, state: Batch, obs: Observation, v: Array, D: Array | None,
              cam: Any) -> None: ...

    def depth_error(self, state: Batch, Z: Array) -> Array | None: ...

    def trace(self, state: Batch, ep: Any, Z: Array, T_next: Array) -> dict[str, Array]: ...
