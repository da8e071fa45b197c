"""The scene the contract servoes in: the camera, the targets a type may ask for, the starts,
and the servo of a feature type, registered or not.

The goal is 1 m in front of the desired camera (`desired.pose` SE3(0,0,1)); the target lies in
the goal's plane Z = 0 and the goal is the world's origin. `servo` builds episodes through the
real assembly (`run.servo.build`) for a registered type, and for a type the registry does not
hold (a user's own, or a deliberately broken one in a test) assembles the same episodes and
puts its features in the IBVS law as `run.assembly.assemble` does.
"""

from __future__ import annotations

from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vsexp.config.params import defaults
from vsexp.control.engine import observe
from vsexp.control.ibvs import IBVSLaw
from vsexp.features.base import FeatureType
from vsexp.features.registry import FEATURES
from vsexp.geometry import se3, targets
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import Servo, build

Array = NDArray[np.float64]

CAM = CentralCamera()
AXES = ("vx", "vy", "vz", "wx", "wy", "wz")
"""The velocity components, in the order of a twist and of an interaction matrix's columns."""
T_GOAL = se3.trans(0, 0, -1)
"""The desired camera pose in the world (world-from-camera): the goal 1 m straight ahead."""


def circle(n: int) -> Array:
    """Points on the circle of radius 0.3 m about the goal's origin, at least 10 (n, 3): planar
    and symmetric under rotation by 2π/n."""
    return targets.circle([0, 0, 0], 0.3, max(n, 10))


def asymmetric(n: int) -> Array:
    """Points on a spiral in the goal's plane, at least 7 (n, 3): planar, without any symmetry
    (radii 0.12 to 0.3 m, turned by the golden angle from one to the next), so that moments of
    every order and an orientation are defined."""
    n = max(n, 7)
    k = np.arange(n)
    r = 0.12 + 0.18 * k / (n - 1)
    theta = k * np.pi * (3 - np.sqrt(5))
    return np.stack([r * np.cos(theta), r * np.sin(theta), np.zeros(n)], axis=-1)


TARGETS: dict[str, Callable[[int], Array]] = {"circle": circle, "asymmetric": asymmetric}
"""The targets a `FeatureType.target` tag may name: each gives at least n goal-frame points."""

# starts near the desired view, about 0.2 m further back, as (B, 4, 4) world-from-camera poses
NEAR = np.stack([se3.trans(0.05, -0.03, -1.2) @ se3.rpy(0.05, -0.04, 0.1),
                 se3.trans(-0.04, 0.02, -1.1) @ se3.rpy(-0.03, 0.02, -0.08),
                 se3.trans(0.02, 0.05, -1.25) @ se3.rpy(0.02, 0.03, 0.05)])
# wider starts for the interaction matrix: up to about 0.3 m off and 1.5 rad about the axis
WIDE = se3.trans(0, 0, -1.2) @ se3.exp(np.random.default_rng(7).normal(
    scale=[0.1, 0.1, 0.2, 0.15, 0.15, 0.6], size=(6, 6)))
DEPTH_VALUES = {"true": "true", "constant": 1.1, "estimate": "estimate"}
"""The `controller.depth` value the contract gives each depth source."""


def target_of(kind: FeatureType) -> Array:
    """The goal-frame points (N, 3) the contract servoes `kind` on: its `target` tag (a name of
    `TARGETS`, or a function of the fewest points), with at least its fewest points."""
    make = TARGETS[kind.target] if isinstance(kind.target, str) else kind.target
    return np.asarray(make(kind.min_points[0]), dtype=float)


def starts_on(axes: tuple[str, ...]) -> Array:
    """The near starts (B, 4, 4), moved from the goal along `axes` alone: `NEAR` itself when
    all six are controlled, else each start's displacement from the goal with the other
    components of its twist set to zero."""
    if tuple(axes) == AXES:
        return NEAR
    mask = np.isin(AXES, axes)
    return T_GOAL @ se3.exp(se3.log(se3.inv(T_GOAL) @ NEAR) * mask)


def settings_of(kind: FeatureType) -> dict[str, Any]:
    """Resolved settings for `kind`: every key's default, its own rows' defaults among them."""
    return {**defaults(), **{p.key: p.default for p in kind.settings}}


def servo(kind: FeatureType, starts: Array, *, depth: str = "true", niter: int = 60,
          record: str | int = "none", jacobian: str = "current") -> Servo:
    """IBVS on `kind`'s features for the starts (B, 4, 4), on its target, seeds 0 .. B-1, its
    default gain and stop threshold; depth: one of its depth sources (`DEPTH_VALUES`)."""
    target, seeds = target_of(kind), np.arange(len(starts))
    options = {"niter": niter, "record": record, "jacobian": jacobian, "seed": seeds}
    if FEATURES.get(kind.name) is kind:  # the assembly every run goes through
        return build(kind.name, CAM, target, starts, depth=DEPTH_VALUES[depth], **options)
    # the same episodes (PBVS's assembly: no features), then the IBVS law on kind's features
    carrier = build("pbvs", CAM, target, starts, gain=kind.default_gain,
                    eterm=kind.default_eterm,
                    depth=DEPTH_VALUES[depth] if depth == "constant" else None, **options)
    ep = carrier.episodes
    features = kind.build(settings_of(kind), len(target))
    obs = observe(ep, ep.T_w_goal, 0, noisy=False)[0]
    obs.uv = ep.uv_star
    ep.s_star = features.measure(obs, ep.cam_model)
    law = IBVSLaw(features, jacobian, kind.depth_source(depth))
    return Servo(law, ep, carrier.options, True, kind.name)


def measure(servo: Servo, T: Array) -> tuple[Any, Any]:
    """What the features of `servo` measure from camera poses T (B, 4, 4), noise-free, and the
    observation."""
    ep, features = servo.episodes, servo.law.features
    obs = observe(ep, T, 0, False)[0]
    return features.measure(obs, ep.cam_model), obs


def vector(measured: Any) -> Array:
    """The feature vector s (B, m) of what a feature measured."""
    return getattr(measured, "s", measured)


def same(a, b, what: str = "") -> None:
    """Two engine results, status, metric by metric and pose by pose, bit for bit (NaN equals
    NaN)."""
    assert list(a.status) == list(b.status), f"{what}statuses {list(a.status)} != {list(b.status)}"
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=what + name)
    np.testing.assert_array_equal(a.pose, b.pose, err_msg=what + "final pose")


def concat(results) -> SimpleNamespace:
    """Engine results one after the other, as one."""
    return SimpleNamespace(
        status=np.concatenate([r.status for r in results]),
        metrics={n: np.concatenate([r.metrics[n] for r in results]) for n in results[0].metrics},
        pose=np.concatenate([r.pose for r in results]))
