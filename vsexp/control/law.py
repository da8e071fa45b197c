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
- optionally, `halted(state, v) -> (B,)`: after the speed limit, the status code with which
  the law itself ends an episode before it moves (0: none; a pan/tilt head's `joint_limit`);
- optionally, `lost(state, ep) -> (B,) | None`: after `error`, which episodes end as
  `lost_feature` (a feature extracted from the image was lost, now or in the desired view:
  `features.discs`); None: none;
- `motion(state, v, moving, clipped) -> D (B, 4, 4) | None`: the law's own camera motion for
  `controller.motion = "exp"` (None: the exponential of v);
- optionally, `compose(T, D) -> (B, 4, 4)`: the camera's pose after the law's motion D, T D
  in the law's own order of operations (numpy's `@` otherwise; the arm's is the one its
  fused steps write out, so that the two agree to the bit: `control.fused_arm`);
- `moved(state, obs, v, D, cam)`: learn from the step (an estimate carried through the
  motion D, which is None when the exponential of v was applied);
- `condition(state, rows) -> (n,)`: the exact condition number of the matrix this step's
  command inverted, for the episodes the mask `rows` selects (the history's jcond; NaN for a
  law that inverts none). It feeds no metric or status, so a recorded step is any other step;
- `depth_error(state, Z) -> (B,) | None`, `trace(state, ep, Z, T_next) -> dict`: what the
  summary and the history keep of the law's beliefs (its features `s`, depths `z_est`, pose
  estimate `pose_est`);
- optionally, `own_metrics(state) -> dict[str, (B,)]`: as episodes end, the values of metrics
  only this law defines (`common.metrics`; the arm's joint_path, min_manipulability and
  max_joint_speed), NaN for every other law.

A law whose type declares the estimated feedforward of a moving goal (`LawType.feedforward`,
`control.goal_motion`) also has `goal_twist(state, u_prev, k) -> (B, 6)`, called after
`command`: its measurement of the goal's motion over the last step, in the current camera frame
(per step; NaN rows where it has none yet, as at step 0), given the camera's displacement over
that step u_prev (B, 6).

Compiled steps are never a law's own method (a subclass would inherit them and run its
parent's physics): a `LawType` registers them for exactly the feature types they serve
(`LawType.compiled`), and the assembly hands the one registered for the batch's (law, feature)
pair to the law as its `compiled` attribute (None: the generic step, always). The engine asks
it, through `compiled_stepper`, for a stepper for these episodes, which it runs instead of
its generic step where it may (no history kept, after step 0, the sampled loop ideal:
`control.loop`; compiled steps apply the command themselves): stepper(k0, k1, ep, tracks,
state, noisy, limit_speed) runs steps k0 .. k1-1 of every episode to its end, in place on the
engine's `Tracks` and the law's state, and returns each episode's status, last step and error
norm.

Each law type is one module of this package ending with `LAW = LawType(...)` (collected by
`control.registry`): its name (`controller.law`), settings, per-episode parameters, the
features it accepts, its defaults and Jacobian policies, its compiled steps and how it is
built.

`start(ep, look)` gives the law's state, a `Batch` of per-episode arrays that the engine
compacts when episodes finish (`state.take(keep)`); look(T) is the noise-free `Observation`
at camera poses T (B, 4, 4). `uses_plane` and `uses_image` say what the observation must hold.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from vsexp.common.setting import Param
from vsexp.features.base import Observation, Setup
from vsexp.features.depth import Batch

Array = NDArray[np.float64]

AXES = ("vx", "vy", "vz", "wx", "wy", "wz")
"""The velocity components, in the order of a twist (v, ω) and of an interaction matrix's
columns (`controller.axes` names them)."""


class Law(Protocol):
    """See the module docstring."""

    uses_plane: bool
    uses_image: bool
    compiled: Any  # the compiled steps registered for its (law, feature) pair, or None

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

    # only where `LawType.feedforward` holds "estimated" (see the module docstring)
    def goal_twist(self, state: Batch, u_prev: Array, k: int) -> Array: ...


class CompiledSteps(Protocol):
    """Compiled steps registered for a (law, feature) pair (`LawType.compiled`): a stepper for
    a law's structure and these episodes, or None where they have no code for it (a Jacobian
    policy, depth source or motion they do not know: the generic step then)."""

    def stepper(self, law: Any, ep: Any, options: Any) -> Callable | None: ...


def compiled_stepper(law: Law, ep: Any, options: Any) -> Callable | None:
    """The stepper of the compiled steps the assembly bound to `law` (`Law.compiled`), or None."""
    steps = getattr(law, "compiled", None)
    return None if steps is None else steps.stepper(law, ep, options)


def commanded_axes(settings: Mapping[str, Any]) -> NDArray | None:
    """The indices (n,) into the twist of `controller.axes` (a law that commands a subset of
    the axes), or None for all six (the law's own default path, to the last bit)."""
    names = settings.get("controller.axes")
    if names is None or len(names) == len(AXES):
        return None
    return np.array([AXES.index(a) for a in AXES if a in names])


def singularity(ratio: Array, cond_limit: Array, exact: bool,
                J: Array | Callable[[], Array]) -> tuple[NDArray, Array]:
    """A law's `singular` and `jcond` (B,) for `command`, from the conditioning indicator
    `ratio` (B,) of its solve (`geometry.linalg.pinv_apply`): singular where the indicator is
    not above cond_limit⁻² (NaN included); with `exact` (step 0) also where the exact condition
    number of the inverted matrix J (B, m, n), or of what J() gives (computed then alone),
    exceeds cond_limit (B,), and jcond is that number (NaN otherwise)."""
    from vsexp.geometry.linalg import condition_number

    singular = ~(ratio > cond_limit ** -2)
    jcond = np.full(len(ratio), np.nan)
    if exact:
        jcond = condition_number(J() if callable(J) else J)
        singular |= jcond > cond_limit
    return singular, jcond


def no_params(setup: Setup) -> None:
    """The per-episode parameters of a law that has none of its own."""
    return None


@dataclass(frozen=True)
class LawType:
    """One control law's declaration (see the module docstring).

    name: its `controller.law`; build(setup): the law object for a batch (`features.base.Setup`:
    the table, its features, ...), whose `compiled` the assembly then sets; params(setup): its
    per-episode parameters, a `Batch` (`Episodes.law_params`) or None; features: it servoes on
    any registered feature type (`controller.type`), or, False, on none (its features are its
    own, as PBVS's estimated pose); settings: the `Param` rows it adds (their `used_by`
    defaults to this law alone); default_gain, default_eterm: its own defaults, or None for
    the feature type's; min_points: (the fewest target points, why), or None for the feature
    type's; depth_modes: the `controller.depth` modes it takes, or None for the feature type's
    depth sources; jacobians: `controller.jacobian` -> the policy class it offers (the setting's
    choices are the union over the laws); compiled: feature type name -> a function giving the
    compiled steps (`CompiledSteps`) registered for exactly that pair (imported when first
    asked: the parameter table reads every law module's declaration, and the commands that
    only read a file must not wait for numba); compiled_tolerance: how far (rtol and atol, in
    each metric's own units) its results with compiled steps may be from the generic step's:
    the same bits where both do the same IEEE operations, rounding where libm and numpy differ
    (noise, first-order motion); feedforward: the `controller.feedforward` modes besides
    "none" it takes for a moving goal (`control.goal_motion`; "estimated" needs its
    `goal_twist`); rank: its place in listings; frame(table, ep, P_g, T_cd_g, poses) -> (ep, P_g,
    T_cd_g): for a law whose controlled frame is not the camera (a camera fixed in the world:
    `control.eye_to_hand`), the assembled episodes, target points and goal re-framed into what
    the engine moves (None: the camera is the controlled frame). Such a law's object also has
    `controlled_pose(ep, T) -> (B, 4, 4)`, the controlled frame's pose of the engine's camera
    poses T, which the final pose error compares.
    Capability tags, which the contract (`vsexp.testing`) reads: axes, the velocity components
    it controls (its convergence check moves the start along them and the feature's); target,
    the target it is checked on when it takes no features (as `FeatureType.target`).
    """

    name: str
    build: Callable[[Setup], Law]
    params: Callable[[Setup], Batch | None] = no_params
    features: bool = True
    feature_types: tuple[str, ...] | None = None
    settings: tuple[Param, ...] = ()
    default_gain: float | None = None
    default_eterm: float | None = None
    min_points: tuple[int, str] | None = None
    depth_modes: tuple[str, ...] | None = None
    jacobians: Mapping[str, type] = field(default_factory=dict)
    compiled: Mapping[str, Callable[[], CompiledSteps]] = field(default_factory=dict)
    compiled_tolerance: float = 0.0
    feedforward: tuple[str, ...] = ()
    rank: int = 100
    doc: str = ""
    frame: Callable[..., tuple[Any, Any, Any]] | None = None
    # capability tags (vsexp.testing)
    axes: tuple[str, ...] = ("vx", "vy", "vz", "wx", "wy", "wz")
    target: str | Callable[[int], Any] = "circle"

    def takes(self, feature: str) -> bool:
        """Whether it servoes on the feature type named `feature` (`controller.type`)."""
        return self.features and (self.feature_types is None or feature in self.feature_types)

    def compiled_steps(self, feature: str | None) -> CompiledSteps | None:
        """The compiled steps registered for this law with the feature type `feature`, or None."""
        load = self.compiled.get(feature) if feature is not None else None
        return None if load is None else load()
