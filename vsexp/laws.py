"""Rules of the control laws that both the experiment spec and the Python API apply.

One function per rule, returning the problem in words (or None), so that a TOML file and a
notebook call are refused alike and with the same message.
"""

from __future__ import annotations

from typing import Any

# the laws whose features have no point depths for Eq. 15.13's estimator to estimate
_NO_DEPTH_ESTIMATE = ("ibvs_ellipse", "ibvs_lines", "ibvs_photometric", "pbvs")


def depth_problem(law: str, depth: Any) -> str | None:
    """Why `depth` (controller.depth) cannot serve the control law `law` (controller.type), or
    None when it can: the estimator (depth = 'estimate') is for point features alone."""
    if isinstance(depth, str) and depth == "estimate" and law in _NO_DEPTH_ESTIMATE:
        return ("depth = 'estimate' is the point-feature estimator (Eq. 15.13); "
                f"controller.type = '{law}' takes 'true' or a constant")
    return None
