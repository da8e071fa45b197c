"""Rules of the control laws that both the experiment spec and the Python API apply.

One function per rule, returning the problem in words (or None), so that a TOML file and a
notebook call are refused alike and with the same message.
"""

from __future__ import annotations

from typing import Any

# the fewest target points each law can work with, and why
_MIN_POINTS = {"ibvs_ellipse": (5, "an ellipse is fitted to at least 5 boundary points"),
               "ibvs_lines": (3, "three lines, through consecutive target points, fix the pose"),
               "ibvs": (3, "three points fix the pose"), "pbvs": (4, "pose estimation needs 4")}
# the laws whose features have no point depths for Eq. 15.13's estimator to estimate
_NO_DEPTH_ESTIMATE = ("ibvs_ellipse", "ibvs_lines", "ibvs_photometric", "pbvs")


def depth_problem(law: str, depth: Any) -> str | None:
    """Why `depth` (controller.depth) cannot serve the control law `law` (controller.type), or
    None when it can: the estimator (depth = 'estimate') is for point features alone."""
    if isinstance(depth, str) and depth == "estimate" and law in _NO_DEPTH_ESTIMATE:
        return ("depth = 'estimate' is the point-feature estimator (Eq. 15.13); "
                f"controller.type = '{law}' takes 'true' or a constant")
    return None


def points_problem(law: str, n: int) -> str | None:
    """Why a target of `n` points is too small for the control law `law`, or None."""
    if law in _MIN_POINTS and n < _MIN_POINTS[law][0]:
        least, why = _MIN_POINTS[law]
        return (f"controller.type = '{law}' needs at least {least} target points ({why}); "
                f"the target has {n}")
    return None
