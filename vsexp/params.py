"""The engine's parameter table: every setting an experiment can fix or sweep.

One declaration serves three readers: `spec` validates a TOML file and `--set` overrides against
it, `sweep` knows which keys are structural (shared by a batch) and which may differ per episode,
and `batch` fills in defaults before building engine arrays. Keys are dotted TOML paths.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

# Value kinds: "float", "int", "str" (one of `choices`), "floats" (list of numbers),
# "pose" (an SE(3) written as in `vsexp.poses`), "points" (list of [x, y, z] or [u, v] rows),
# "depth" (the string "true" or "estimate", a positive number, or one positive number a point),
# "gain" (a positive number or a list of six), "history" ("none", "full" or a positive int).


@dataclass(frozen=True)
class Param:
    """One experiment setting: its kind, default, admissible values and role in batching."""

    key: str
    kind: str
    default: Any
    doc: str
    choices: tuple[str, ...] = ()
    structural: bool = False
    minimum: float | None = None
    exclusive_minimum: bool = False
    length: int | None = None
    extra: dict = field(default_factory=dict)
    maximum: float | None = None


def _p(*args, **kwargs) -> Param:
    return Param(*args, **kwargs)


PARAMS: dict[str, Param] = {
    p.key: p
    for p in [
        # --- the true camera (what produces the measurements)
        _p("camera.f", "float", 8e-3, "focal length (m)", minimum=0, exclusive_minimum=True),
        _p("camera.rho", "float", 10e-6, "pixel pitch (m)", minimum=0, exclusive_minimum=True),
        _p("camera.width", "int", 1024, "image width (px)", minimum=1, maximum=65536),
        _p("camera.height", "int", 1024, "image height (px)", minimum=1, maximum=65536),
        _p("camera.u0", "float", None, "principal point u (px); default image centre"),
        _p("camera.v0", "float", None, "principal point v (px); default image centre"),
        # --- the controller's model of the camera (calibration error); None = the true value
        _p("model.f", "float", None, "controller's focal length (m)", minimum=0,
           exclusive_minimum=True),
        _p("model.u0", "float", None, "controller's principal point u (px)"),
        _p("model.v0", "float", None, "controller's principal point v (px)"),
        # --- the goal object
        _p("target.type", "str", "grid", "goal geometry", choices=("grid", "circle", "points"),
           structural=True),
        _p("target.n", "int", 2, "grid: n x n points; circle: n boundary points", minimum=1,
           maximum=1000, structural=True),
        _p("target.side", "float", 0.5, "grid side length (m)", minimum=0,
           exclusive_minimum=True),
        _p("target.radius", "float", 0.5, "circle radius (m)", minimum=0, exclusive_minimum=True),
        _p("target.points", "points", None, "explicit world points (N, 3) for type 'points'",
           structural=True, extra={"columns": 3}),
        _p("target.pose", "pose", "SE3()", "pose of the goal in the world"),
        # --- the control law
        _p("controller.type", "str", "ibvs", "control law and feature type",
           choices=("ibvs", "pbvs", "ibvs_lines", "ibvs_ellipse", "ibvs_photometric",
                    "flowfield"), structural=True),
        _p("controller.gain", "gain", None,
           "gain lambda: a number or six diagonal values; default 0.08 (IBVS), 0.05 (PBVS)"),
        _p("controller.depth", "depth", "true",
           "depth for the Jacobian: 'true', a constant (or one a point), or 'estimate'"),
        _p("controller.depth0", "float", 1.0, "initial depth guess for 'estimate' (m)",
           minimum=0, exclusive_minimum=True),
        _p("controller.jacobian", "str", "current", "where the interaction matrix is evaluated",
           choices=("current", "desired", "second_order", "mean"), structural=True),
        _p("controller.vmax", "float", float("inf"), "largest norm of the commanded velocity",
           minimum=0, exclusive_minimum=True, extra={"allow_inf": True}),
        _p("controller.eterm", "float", None,
           "stop when the feature error norm falls below this; default 0.5 px (IBVS), "
           "1e-3 (PBVS: norm of the remaining motion twist)", minimum=0),
        _p("controller.niter", "int", 200, "largest number of steps", minimum=1,
           maximum=10_000_000),
        _p("controller.motion", "str", "exp", "pose update: SE(3) exponential or first-order delta",
           choices=("exp", "delta"), structural=True),
        _p("controller.fov", "str", "ignore", "when features leave the image: compute on, or fail",
           choices=("ignore", "fail"), structural=True),
        _p("controller.cond_limit", "float", 1e8, "Jacobian condition number deemed singular",
           minimum=1, extra={"allow_inf": True}),
        _p("controller.diverge_limit", "float", 1e3,
           "distance from the goal (m) beyond which an episode has diverged", minimum=0,
           exclusive_minimum=True, extra={"allow_inf": True}),
        _p("controller.velocity", "floats", [1.0, 0, 0, 0, 0, 0],
           "flowfield: the camera velocity (vx, vy, vz, wx, wy, wz)", length=6),
        _p("controller.grid", "int", 9, "flowfield: grid points per image side", minimum=2,
           maximum=1000, structural=True),
        # --- photometric features (controller.type = "ibvs_photometric")
        _p("photometric.grid", "int", 24, "pixels per side of the sampled intensity grid",
           minimum=4, maximum=1000, structural=True),
        _p("photometric.region", "float", 0.5, "fraction of the image side the grid spans",
           minimum=0, exclusive_minimum=True, structural=True),
        _p("photometric.sigma", "float", 1.0,
           "derivative-of-Gaussian sigma (grid samples) for image gradients; 0: central "
           "differences", minimum=0, structural=True),
        _p("photometric.texture", "int", 0, "seed of the procedural texture on the target plane",
           minimum=0, structural=True),
        # --- start and goal
        _p("initial.pose", "pose", "SE3(1,1,-3)*SE3.Rz(0.6)", "initial camera pose in the world"),
        _p("desired.pose", "pose", None,
           "desired pose of the goal seen from the camera (Cd_T_G); default SE3(0,0,1)"),
        _p("desired.pstar", "points", None,
           "desired image points (N, 2) in pixels, points IBVS only; overrides desired.pose",
           structural=True, extra={"columns": 2}),
        # --- measurement
        _p("noise.sigma", "float", 0.0, "Gaussian pixel noise standard deviation (px)", minimum=0),
        # --- what is kept
        _p("record.history", "history", "none", "per-step history: 'none', 'full' or every k-th",
           structural=True),
    ]
}

STRUCTURAL_KEYS: tuple[str, ...] = tuple(k for k, p in PARAMS.items() if p.structural)

DEFAULT_GAIN = {"ibvs": 0.08, "ibvs_lines": 0.08, "ibvs_ellipse": 0.08, "ibvs_photometric": 0.3,
                "pbvs": 0.05, "flowfield": 0.0}
DEFAULT_ETERM = {"ibvs": 0.5, "ibvs_lines": 1e-4, "ibvs_ellipse": 1e-4, "ibvs_photometric": 1e-3,
                 "pbvs": 1e-3, "flowfield": 0.0}


def defaults() -> dict[str, Any]:
    """Every key with its default value."""
    return {k: p.default for k, p in PARAMS.items()}
