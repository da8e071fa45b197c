"""Rules of the control laws that both the experiment spec and the Python API apply.

One function per rule, returning the problem in words (or None), so that a TOML file and a
notebook call are refused alike and with the same message. The rules of an IBVS feature type
are its own declaration (`vsexp.features.registry`); PBVS's are `control.pbvs`'s.
"""

from __future__ import annotations

from typing import Any

from vsexp.features.registry import feature_type

# the fewest target points of the laws that servo on no image feature
_LAW_MIN_POINTS = {"pbvs": (4, "pose estimation needs 4")}
# the depth modes of the laws without image features: PBVS reads no depth; any but 'estimate'
# is accepted (and ignored), as a constant may be swept over every law
_LAW_DEPTHS = {"pbvs": ("true", "constant")}


def depth_modes(law: str) -> tuple[str, ...] | None:
    """The `controller.depth` modes the law takes ("true", "constant", "estimate"), or None for
    a law that takes any."""
    if (f := feature_type(law)) is not None:
        return tuple(f.depth_sources)
    return _LAW_DEPTHS.get(law)


def depth_mode(depth: Any) -> str:
    """The mode of a `controller.depth` value: "true", "estimate", or "constant" for numbers."""
    return depth if isinstance(depth, str) else "constant"


def depth_problem(law: str, depth: Any) -> str | None:
    """Why `depth` (controller.depth) cannot serve the control law `law` (controller.type), or
    None when it can: each feature type declares the depth sources it supports, and the
    estimator (depth = 'estimate') is the point features' alone."""
    modes = depth_modes(law)
    if depth is None or modes is None or depth_mode(depth) in modes:
        return None
    if depth_mode(depth) == "estimate":
        return ("depth = 'estimate' is the point-feature estimator (Eq. 15.13); "
                f"controller.type = '{law}' takes 'true' or a constant")
    return (f"depth = {depth!r} is not a depth source of controller.type = '{law}'; it takes "
            + ", ".join(f"'{m}'" for m in modes))


def min_points(law: str) -> tuple[int, str] | None:
    """The fewest target points the law works with and why, or None (no limit)."""
    if (f := feature_type(law)) is not None:
        return f.min_points
    return _LAW_MIN_POINTS.get(law)


def points_problem(law: str, n: int) -> str | None:
    """Why a target of `n` points is too small for the control law `law`, or None."""
    least = min_points(law)
    if least is not None and n < least[0]:
        return (f"controller.type = '{law}' needs at least {least[0]} target points "
                f"({least[1]}); the target has {n}")
    return None


def needs_plane(law: str) -> bool:
    """Whether the law's features need a planar target (their interaction matrix uses it)."""
    f = feature_type(law)
    return f is not None and f.needs_plane


PLANE_PROBLEM = ("controller.type = '{law}' needs a planar target (its interaction matrix uses "
                 "the target's plane)")


def takes_image_points(law: str) -> bool:
    """Whether the law servoes on the target points' pixels (desired.pstar applies)."""
    f = feature_type(law)
    return f is not None and f.image_points
