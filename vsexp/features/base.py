"""What every feature type sees and measures, how several are stacked into one task, and the
record each feature type declares itself with (`FeatureType`, collected by `features.registry`).

A feature owns its measurement: `measure` returns a `Measurement`, a `Batch` holding the
feature vector `s` (B, m) and whatever the feature's interaction matrix needs later (a feature
that keeps more subclasses it); `interaction` receives that record. It compacts with the
episodes, so no state hides on the feature object."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from vsexp.common.setting import Param
from vsexp.features.depth import Batch, ConstantDepth, TrueDepth

if TYPE_CHECKING:
    from vsexp.geometry.camera import CentralCamera

Array = NDArray[np.float64]


@dataclass
class Observation:
    """One step's view of the target, batched over episodes.

    uv: measured pixel coordinates of the target points (B, N, 2), noise included;
    P_c: true target points in the camera frame (B, N, 3);
    plane_c: the target's plane (a, b, c, d) in the camera frame (B, 4), or None if not planar;
    T_c_g, cam: the goal's pose in the camera frame (B, 4, 4) and the true camera, for features
    that render what the camera sees (photometric); None otherwise.
    noise: for those rendering features, this step's measurement noise: noise(shape) gives
    (B, *shape) deviates of standard deviation σ (each episode's `noise.sigma`, its own seeded
    stream), which the feature adds to what it measures in its own units; None when noise-free.
    Their uv are then noise-free (they are not what such a feature measures).
    prior: the feature's own measurement of the previous step, for a feature that tracks
    (`features.discs` predicts where its points are from it); None at the first step.
    """

    uv: Array
    P_c: Array
    plane_c: Array | None
    T_c_g: Array | None = None
    cam: CentralCamera | None = None
    noise: Callable[[tuple[int, ...]], Array] | None = None
    prior: Measurement | None = None


@dataclass
class Measurement(Batch):
    """What a feature measured: its feature vector s (B, m). A feature whose interaction
    matrix needs more than s (the points behind a region's moments, say) subclasses it with
    those fields, per episode (episode axis first), so they compact with the episodes."""

    s: Array


@dataclass
class StackMeasurement(Measurement):
    """A `Stack`'s measurement: the parts' feature vectors concatenated (s, (B, Σm)) and each
    feature's own record (`parts`, in the stack's order)."""

    parts: tuple[Measurement, ...] = ()


class Feature(Protocol):
    """The contract of a feature type (see `vsexp.features`)."""

    size: int

    def measure(self, obs: Observation, cam: CentralCamera) -> Measurement: ...

    def depth_true(self, obs: Observation) -> Any: ...

    def depth_constant(self, Z: Array) -> Any: ...

    def interaction(self, meas: Measurement, depth: Any, cam: CentralCamera) -> Array: ...

    def error(self, s_star: Array, s: Array) -> Array: ...


def plane_inverse_depth(plane_c: Array) -> Array:
    """(α, β, γ) with 1/Z = αx + βy + γ on the plane aX + bY + cZ + d = 0: (B, 4) -> (B, 3)."""
    return -plane_c[..., :3] / plane_c[..., 3:4]


def fronto_parallel_plane(Z: Array) -> Array:
    """(α, β, γ) = (0, 0, 1/Z) of the plane facing the camera at each episode's first depth
    (B, ...) -> (B, 3): what a plane-based feature assumes under a constant `controller.depth`."""
    Z = np.asarray(Z, dtype=float).reshape(len(Z), -1)[:, 0]
    return np.stack([np.zeros_like(Z), np.zeros_like(Z), 1.0 / Z], axis=-1)


class Stack:
    """Several features servoed together: vectors and interaction matrices are stacked; its
    measurement is a `StackMeasurement` of the parts'."""

    def __init__(self, features: list[Feature]):
        self.features = features
        self.sizes = [f.size for f in features]
        self.size = sum(self.sizes)
        self.uses_plane = any(getattr(f, "uses_plane", False) for f in features)
        self.uses_image = any(getattr(f, "uses_image", False) for f in features)

    def _split(self, s: Array) -> list[Array]:
        return np.split(s, np.cumsum(self.sizes)[:-1], axis=-1)

    def measure(self, obs: Observation, cam: CentralCamera) -> StackMeasurement:
        if isinstance(obs.prior, StackMeasurement):  # each part its own previous measurement
            parts = tuple(f.measure(replace(obs, prior=p), cam)
                          for f, p in zip(self.features, obs.prior.parts, strict=True))
        else:
            parts = tuple(f.measure(obs, cam) for f in self.features)
        if len(parts) == 1:  # one feature's own s (a whole image's: no copy of it a step)
            return StackMeasurement(parts[0].s, parts)
        return StackMeasurement(np.concatenate([m.s for m in parts], axis=-1), parts)

    def depth_true(self, obs: Observation) -> list:
        return [f.depth_true(obs) for f in self.features]

    def depth_constant(self, Z: Array) -> list:
        return [f.depth_constant(Z) for f in self.features]

    def interaction(self, meas: StackMeasurement, depth: list, cam: CentralCamera) -> Array:
        if len(self.features) == 1:  # keep the feature's memory layout (see point_jacobian)
            return self.features[0].interaction(meas.parts[0], depth[0], cam)
        parts = zip(self.features, meas.parts, depth, strict=True)
        return np.concatenate([f.interaction(m, d, cam) for f, m, d in parts], axis=-2)

    def error(self, s_star: Array, s: Array) -> Array:
        if len(self.features) == 1:
            return self.features[0].error(s_star, s)
        parts = zip(self.features, self._split(s_star), self._split(s), strict=True)
        return np.concatenate([f.error(a, b) for f, a, b in parts], axis=-1)


@dataclass(frozen=True)
class Setup:
    """What the assembly knows of a batch when a law type (`control.law.LawType`) and a
    feature type build their objects and per-episode parameters.

    table: the batch's resolved settings (a `pandas.DataFrame`, one row per episode, one column
    per `vsexp.config.params` key); settings: its first row (the structural keys); episodes:
    the engine's `Episodes`, without the law's and features' parameters yet; P_g: the target
    points in the goal's frame (B, N, 3); T_cd_g: the goal seen from the desired camera
    (B, 4, 4); feature, features: the feature type (`controller.type`) and its built `Stack`,
    None for a law that takes no features; goal_view: the noise-free `Observation` at the
    desired pose, its uv the desired image (None without features); depth_mode: the mode of
    `controller.depth` ("true", "constant", "estimate").
    """

    table: Any
    settings: Mapping[str, Any]
    episodes: Any
    P_g: Array
    T_cd_g: Array
    feature: FeatureType | None = None
    features: Stack | None = None
    goal_view: Observation | None = None
    depth_mode: str = "true"


@dataclass
class FeatureParams(Batch):
    """A feature type's per-episode parameters (`Episodes.feature_params`), by default
    (`feature_params`): the desired measurement `s_star` (its `Measurement` at the goal), the
    constant depths of `controller.depth` (B, N) (None unless constant) and the depth
    estimator's initial guess `controller.depth0` (B,)."""

    s_star: Measurement
    depth: Array | None = None
    depth0: Array | None = None


def feature_params(setup: Setup) -> FeatureParams:
    """The default `FeatureType.params`: the features measured in the desired view, and the
    depth settings their depth sources read."""
    table, N = setup.table, setup.P_g.shape[1]
    with np.errstate(over="ignore", invalid="ignore"):  # non-finite: the episode's status
        s_star = setup.features.measure(setup.goal_view, setup.episodes.cam_model)
    depth = None if setup.depth_mode != "constant" else np.array(
        [np.broadcast_to(np.asarray(d, dtype=float), (N,)) for d in table["controller.depth"]])
    depth0 = np.array(table["controller.depth0"].to_numpy(), dtype=float)
    return FeatureParams(s_star, depth, depth0)


@dataclass(frozen=True)
class FeatureType:
    """One feature type's declaration (see the module docstring).

    name: its `controller.type`; build(settings, n_points): the stacked features
    (`features.base.Stack`) from resolved settings (a mapping of `vsexp.config.params` keys) for a
    target of n_points points; min_points: (the fewest target points, why); needs_plane: its
    interaction matrix uses the target's plane; depth_sources: `controller.depth` mode -> the
    depth source class (`features.depth`); settings: the `Param` rows it adds (their
    `used_by` defaults to this type alone); image_points: its features are the target points'
    pixels, so `desired.pstar` and `target.subset` apply; rank: its place in listings;
    fd_tolerance: how far (relative, per column of L) its interaction matrix may be from central
    differences of its own `measure` at its default settings (`tests/test_contract.py`):
    round-off for an analytic matrix, more where the matrix is itself an estimate;
    params(setup): its per-episode parameters (`Episodes.feature_params`, a `Batch`; by
    default `FeatureParams`).
    Capability tags, which the contract (`vsexp.testing`) reads: axes, the velocity components
    its features control (the rank of its interaction matrix near the goal, and the directions
    the contract moves the start along); target, the target it is servoed on there: a name of
    `vsexp.testing.TARGETS` ("circle": planar and symmetric; "asymmetric": planar, no
    symmetry) or a function n -> goal-frame points (N >= n, 3), given its fewest points;
    contract_settings, the settings the contract's scene runs it with over its defaults.
    """

    name: str
    build: Callable[[Mapping[str, Any], int], Any]
    min_points: tuple[int, str]
    default_gain: float
    default_eterm: float
    needs_plane: bool = False
    depth_sources: Mapping[str, type] = field(
        default_factory=lambda: {"true": TrueDepth, "constant": ConstantDepth})
    settings: tuple[Param, ...] = ()
    image_points: bool = False
    rank: int = 100
    doc: str = ""
    fd_tolerance: float = 1e-6
    params: Callable[[Setup], Batch] = feature_params
    # capability tags (vsexp.testing)
    axes: tuple[str, ...] = ("vx", "vy", "vz", "wx", "wy", "wz")
    target: str | Callable[[int], Any] = "circle"
    contract_settings: Mapping[str, Any] = field(default_factory=dict)  # a lighter image, say
    target_problem: Callable[[Array], str | None] | None = None
    """target_problem(P): what is wrong with goal-frame target points P (N, 3) for this type
    (one line, checked with the experiment file), None if nothing; None: any target."""

    def depth_source(self, mode: str):
        """The depth source object for `controller.depth`'s mode ("true", "constant", ...)."""
        return self.depth_sources[mode]()

    # the runner's memory bound asks the type how many values an episode's feature vector holds
    n_values: Callable[[Mapping[str, Any], int], int] | None = None
    """n_values(settings, n_points): the length of s for resolved settings (each key's largest
    value over the episodes considered) and a target of n_points points; None: two a point."""

    def values_per_episode(self, settings: Mapping[str, Any], n_points: int) -> int:
        """How many feature values an episode measures a step (`n_values`; by default two a
        target point)."""
        return 2 * n_points if self.n_values is None else self.n_values(settings, n_points)
