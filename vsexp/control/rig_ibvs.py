"""IBVS of a rig of cameras (`controller.law = "rig"`): each camera observes its own features,
and the law stacks them, each camera's interaction matrix carried to the rig frame by the
adjoint of its mounting pose (`geometry.rig`), v = λ J⁺ e with J = [L_1 Ad(ʳT_1⁻¹); …].

The engine's camera pose is the rig frame's, the controlled frame; the engine's own camera
(`camera.*`) is a reference camera at that frame, whose view its metrics measure (final_err_px,
the image path: a virtual camera between the rig's). The rig (`rig.layout`):

- "stereo": two cameras with the reference camera's intrinsics, `rig.baseline` apart on the
  rig's x axis, symmetric about its origin, each turned toward the other by half of
  `rig.vergence` (`geometry.rig.stereo_mounts`); both settings per episode, so sweepable;
- "mounts": one camera per row of `rig.mounts` ([x, y, z, roll, pitch, yaw] of ʳT_c), each
  with its own focal length and image size (`rig.f`, `rig.width`, `rig.height`: one per
  camera; default the reference camera's), its principal point at its image centre.

The controller's model of each camera (`model.f`, `model.u0`, `model.v0`) carries the
reference camera's calibration error: the same relative focal-length error and the same
principal-point offset. The desired features of every camera are its view from the one desired
rig pose (`desired.pose`). Each step each camera sees the target with its own pixel noise
(σ = `noise.sigma`, stream `NOISE_STREAM` of the episode's seed, independent of the reference
camera's), and the episode ends as `behind_camera` where a target point is behind one of the
rig's cameras, and, with `controller.fov = "fail"`, as `left_image` where a target point's true
(noise-free) pixel is outside one camera's own image, [0, width] × [0, height] of that camera
(`rig.width`, `rig.height`), as the engine tests its one camera (`halted`: after the command,
so an episode that meets its stopping rule, or whose solve is singular, at that step ends as
such, where one camera's `left_image` would take precedence). The reference camera's own
view is the engine's: with `controller.fov = "fail"` it ends an episode too where it loses a
point (a parallel stereo pair's reference camera sees whatever both cameras see; for another
rig, camera.* sizes it), and the metric first_left_image and the history's pixels are its.
The stop threshold is on the norm of the whole stacked error.

The depth (`controller.depth`): "true", a constant (the same depth in every camera), or
"stereo": each point's depth in each camera from the least-squares triangulation of its
measured (noisy) pixels in all the rig's cameras, with the controller's camera models
(`geometry.rig.triangulate`; point features alone, two cameras or more). Jacobian policy:
the current one. No compiled steps: the generic step, with a history kept or not.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vsexp.common.metrics import CODES
from vsexp.common.setting import Param
from vsexp.control.ibvs import Current, IBVSLaw, IBVSState
from vsexp.control.law import LawType, commanded_axes, singularity
from vsexp.features.base import Measurement, Observation, Setup
from vsexp.features.depth import Batch
from vsexp.geometry import rig

Array = NDArray[np.float64]
BEHIND, LEFT = CODES["behind_camera"], CODES["left_image"]
NOISE_STREAM = 3
"""The rig cameras' pixel noise: one draw (C, N, 2) a step from this stream of each episode's
seed (the engine's reference camera draws from 1)."""
LAYOUTS = ("stereo", "mounts")
MAX_CAMERAS = 16
DEPTH_MODES = ("true", "constant", "stereo")
FEATURE_TYPES = ("ibvs", "ibvs_lines", "ibvs_normalized", "ibvs_points_lines")
"""The feature types each of the rig's cameras may observe: those measured from the target's
points and plane alone (a rendered image is the reference camera's)."""

_STEREO = {"rig.layout": ("stereo",)}
_MOUNTS = {"rig.layout": ("mounts",)}
SETTINGS = (
    Param("rig.layout", "str", "stereo",
          "the rig of controller.law = 'rig': 'stereo' (two cameras with camera.*'s intrinsics, "
          "rig.baseline apart, verged by rig.vergence) or 'mounts' (one camera per row of "
          "rig.mounts)", choices=LAYOUTS, structural=True, extra={"unit": ""}),
    Param("rig.baseline", "float", 0.2,
          "stereo rig: the distance between the two optical centres, on the rig frame's x axis "
          "(m)", minimum=0, exclusive_minimum=True, maximum=100.0, used_when=_STEREO,
          extra={"unit": "m"}),
    Param("rig.vergence", "float", 0.0,
          "stereo rig: the angle between the two optical axes, each camera turned toward the "
          "other by half of it about its y axis (rad; 0: parallel)", minimum=-3.0, maximum=3.0,
          used_when=_STEREO, extra={"unit": "rad"}),
    Param("rig.mounts", "points", None,
          "the rig's cameras, one [x, y, z, roll, pitch, yaw] row each: the camera's pose on "
          "the rig frame, rig-from-camera (m, rad; R = Rz(yaw) Ry(pitch) Rx(roll)); at least "
          f"one, at most {MAX_CAMERAS}", structural=True, used_when=_MOUNTS,
          extra={"columns": 6, "unit": "m, rad",
                 "want": "one [x, y, z, roll, pitch, yaw] row per camera (a rig has at least "
                         "one camera)"}),
    Param("rig.f", "floats", None,
          "rig.mounts: each camera's focal length (m), one per camera; default camera.f",
          minimum=0, exclusive_minimum=True, used_when=_MOUNTS, extra={"unit": "m"}),
    Param("rig.width", "floats", None,
          "rig.mounts: each camera's image width (px), one per camera; default camera.width",
          minimum=1, maximum=65536, used_when=_MOUNTS, extra={"unit": "px"}),
    Param("rig.height", "floats", None,
          "rig.mounts: each camera's image height (px), one per camera; default camera.height",
          minimum=1, maximum=65536, used_when=_MOUNTS, extra={"unit": "px"}),
)


@dataclass
class RigParams(Batch):
    """Per episode (`Episodes.law_params`): the mounts (B, C, 4, 4) and their Ad(ʳT_c⁻¹)
    (B, C, 6, 6); each camera's true intrinsics fpix, u0, v0, width, height and the model's
    mfpix, mu0, mv0 (B, C); the pixel pitch rho (B,); the desired measurement of each camera
    (`s_star`, a tuple of C `Measurement`s) and their concatenation s (B, m); the constant
    depths (B, N) (None unless constant)."""

    mounts: Array
    ad: Array
    fpix: Array
    u0: Array
    v0: Array
    width: Array
    height: Array
    mfpix: Array
    mu0: Array
    mv0: Array
    rho: Array
    s_star: tuple = ()
    s: Array | None = None
    depth: Array | None = None

    @property
    def cameras(self) -> int:
        return self.mounts.shape[1]

    def camera(self, c: int, model: bool) -> Any:
        """Camera c as a batched `CentralCamera`: the true one, or the controller's model."""
        from vsexp.geometry.camera import CentralCamera

        f, u0, v0 = ((self.mfpix, self.mu0, self.mv0) if model else
                     (self.fpix, self.u0, self.v0))
        return CentralCamera(f[:, c] * self.rho, self.rho,
                             (self.width[:, c], self.height[:, c]), (u0[:, c], v0[:, c]))


def camera_views(p: RigParams, obs: Observation, noise: Array | None = None
                 ) -> list[Observation]:
    """What each of the rig's cameras sees of the target, from the observation `obs` in the
    rig frame (its true points P_c and plane): per camera an `Observation` of its pixels
    (B, N, 2), plus noise[:, c] (B, N, 2) where given, its points and plane."""
    return _views(p, obs, noise)[0]


def _views(p: RigParams, obs: Observation, noise: Array | None
           ) -> tuple[list[Observation], NDArray]:
    """`camera_views`, and per episode (B,) whether every target point is inside every
    camera's image [0, width] × [0, height], noise-free (the engine's test of its camera)."""
    from vsexp.geometry import se3
    from vsexp.geometry.targets import transform_plane

    out, inside = [], np.ones(len(obs.P_c), dtype=bool)
    for c in range(p.cameras):
        mount = p.mounts[:, c]
        P = rig.to_camera(obs.P_c, mount)
        uv = rig.project(P, p.fpix[:, c], p.u0[:, c], p.v0[:, c])
        with np.errstate(invalid="ignore"):  # (a NaN pixel is outside: its episode diverged)
            inside &= np.all((uv[..., 0] >= 0) & (uv[..., 0] <= p.width[:, c, None])
                             & (uv[..., 1] >= 0) & (uv[..., 1] <= p.height[:, c, None]), axis=-1)
        if noise is not None:
            uv = uv + noise[:, c]
        plane = None if obs.plane_c is None else transform_plane(obs.plane_c, se3.inv(mount))
        out.append(Observation(uv, P, plane))
    return out, inside


@dataclass
class RigState(IBVSState):
    """IBVS's state, and this step's: each camera's view (`views`) and measurement (`parts`),
    the smallest depth of a target point in any camera zmin (B,), whether every camera sees
    every point inside its image (B,), and the triangulated depths in the rig frame z_est
    (B, N) (None unless stereo)."""

    views: tuple = ()
    parts: tuple = ()
    zmin: Array | None = None
    inside: NDArray | None = None
    z_est: Array | None = None


class RigLaw(IBVSLaw):
    """IBVS of a camera rig (see the module docstring); `features` is the feature stack each
    camera observes."""

    def __init__(self, features, depth_mode: str, axes: NDArray | None = None,
                 fov: str = "ignore"):
        from vsexp.features.depth import TrueDepth

        super().__init__(features, "current", TrueDepth(), axes)
        self.mode = depth_mode
        self.fov = fov  # `controller.fov`: "fail" ends an episode as a camera loses a point

    def start(self, ep, look) -> RigState:
        return RigState()

    def error(self, state: RigState, ep, obs: Observation, k: int) -> Array:
        from vsexp.geometry import rng
        from vsexp.geometry.linalg import norm

        p = ep.law_params
        noise = None
        if np.any(ep.sigma > 0):
            noise = ep.sigma[:, None, None, None] * rng.normal(
                ep.seeds, k, (p.cameras, obs.P_c.shape[1], 2), stream=NOISE_STREAM)
        views, state.inside = _views(p, obs, noise)
        parts = tuple(self.features.measure(v, p.camera(c, model=True))
                      for c, v in enumerate(views))
        s = np.concatenate([m.s for m in parts], axis=-1)
        state.views, state.parts, state.meas = tuple(views), parts, Measurement(s)
        state.zmin = np.min([v.P_c[..., 2].min(axis=-1) for v in views], axis=0)
        state.e = self.features.error(p.s, s) if p.cameras == 1 else _error(
            self.features, p.s_star, parts)
        return norm(state.e)

    def depths(self, state: RigState, ep) -> list:
        """Each camera's depth information for its features (the feature stack's own form)."""
        p = ep.law_params
        if self.mode == "true":
            return [self.features.depth_true(v) for v in state.views]
        if self.mode == "constant":
            return [self.features.depth_constant(p.depth)] * p.cameras
        uv = np.stack([v.uv for v in state.views], axis=1)
        P = rig.triangulate(uv, p.mounts, p.mfpix, p.mu0, p.mv0)
        state.z_est = P[..., 2]
        return [[1.0 / rig.to_camera(P, p.mounts[:, c])[..., 2]] for c in range(p.cameras)]

    def interaction(self, state: RigState, ep) -> Array:
        """The stacked interaction matrix of the rig's twist (B, m, 6)."""
        p = ep.law_params
        depth = self.depths(state, ep)
        return np.concatenate([
            rig.to_rig(self.features.interaction(m, d, p.camera(c, model=True)), p.ad[:, c])
            for c, (m, d) in enumerate(zip(state.parts, depth, strict=True))], axis=-2)

    def command(self, state: RigState, ep, obs: Observation, exact: bool):
        from vsexp.geometry.linalg import pinv_apply

        L = self.columns(self.interaction(state, ep))
        v, ratio = pinv_apply(L, state.e)
        v = self.widen(v)
        v *= ep.gain
        state.L = L
        singular, jcond = singularity(ratio, ep.cond_limit, exact, L)
        return v, singular, jcond

    def halted(self, state: RigState, v: Array) -> NDArray:
        """`behind_camera` where a target point is behind one of the rig's cameras, else, with
        `controller.fov = "fail"`, `left_image` where one is outside a camera's image."""
        left = ~state.inside if self.fov == "fail" else False
        return np.where(state.zmin <= 0, BEHIND, np.where(left, LEFT, 0))

    def moved(self, state, obs, v, D, cam) -> None:
        return None

    def depth_error(self, state: RigState, Z: Array) -> Array | None:
        """stereo: the largest relative error of the triangulated depths (rig frame)."""
        if state.z_est is None:
            return None
        return np.max(np.abs(state.z_est - Z) / Z, axis=-1)

    def trace(self, state: RigState, ep, Z: Array, T_next: Array) -> dict[str, Array]:
        z = state.z_est
        return {"s": state.meas.s, "z_est": np.full_like(Z, np.nan) if z is None else z,
                "pose_est": np.full_like(T_next, np.nan)}


def _error(features, s_star: tuple, parts: tuple) -> Array:
    return np.concatenate([features.error(a.s, b.s) for a, b in zip(s_star, parts, strict=True)],
                          axis=-1)


def _build(setup: Setup) -> RigLaw:
    return RigLaw(setup.features, setup.depth_mode, commanded_axes(setup.settings),
                  setup.settings.get("controller.fov") or "ignore")


def mounts_of(table, B: int) -> Array:
    """The mounts (B, C, 4, 4) of a batch's settings."""
    first = table.iloc[0]
    if first["rig.layout"] == "stereo":
        return rig.stereo_mounts(np.array(table["rig.baseline"].to_numpy(), dtype=float),
                                 np.array(table["rig.vergence"].to_numpy(), dtype=float))
    return rig.rows_mounts(first["rig.mounts"], B)


def _per_camera(table, key: str, C: int, default: Array) -> Array:
    """A per-camera list setting (B, C), or `default` (B,) for every camera where unset."""
    cells = list(table[key]) if key in table else [None] * len(default)
    return np.array([np.broadcast_to(d, (C,)) if c is None or (isinstance(c, float)
                                                               and np.isnan(c))
                     else np.asarray(c, dtype=float) for c, d in zip(cells, default,
                                                                      strict=True)])


def _params(setup: Setup) -> RigParams:
    ep, table = setup.episodes, setup.table
    B = len(table)
    mounts = mounts_of(table, B)
    C = mounts.shape[1]
    cam, model = ep.cam.batch(B), ep.cam_model.batch(B)

    def each(x):
        return np.broadcast_to(np.asarray(x, dtype=float)[:, None], (B, C)).copy()

    if table.iloc[0]["rig.layout"] == "stereo":
        fpix, width, height = each(cam.fpix), each(cam.width), each(cam.height)
        u0, v0 = each(cam.u0), each(cam.v0)
    else:
        f = _per_camera(table, "rig.f", C, cam.f)
        width = _per_camera(table, "rig.width", C, cam.width)
        height = _per_camera(table, "rig.height", C, cam.height)
        fpix = f / cam.rho[:, None]
        sized = [k in table and any(c is not None for c in table[k])
                 for k in ("rig.width", "rig.height")]
        u0 = width / 2 if sized[0] else each(cam.u0)
        v0 = height / 2 if sized[1] else each(cam.v0)
    mfpix = fpix * (model.fpix / cam.fpix)[:, None]
    mu0, mv0 = u0 + (model.u0 - cam.u0)[:, None], v0 + (model.v0 - cam.v0)[:, None]
    ad = np.stack([rig.adjoint_inverse(mounts[:, c]) for c in range(C)], axis=1)
    p = RigParams(mounts, ad, fpix, u0, v0, width, height, mfpix, mu0, mv0,
                  np.array(cam.rho, dtype=float))
    goal = setup.goal_view
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        p.s_star = tuple(setup.features.measure(v, p.camera(c, model=True))
                         for c, v in enumerate(camera_views(p, goal)))
    p.s = np.concatenate([m.s for m in p.s_star], axis=-1)
    if setup.depth_mode == "constant":
        N = setup.P_g.shape[1]
        p.depth = np.array([np.broadcast_to(np.asarray(d, dtype=float), (N,))
                            for d in table["controller.depth"]])
    return p


LAW = LawType(
    name="rig", rank=9, build=_build, params=_params, settings=SETTINGS,
    feature_types=FEATURE_TYPES, jacobians={"current": Current}, depth_modes=DEPTH_MODES,
    doc="IBVS of a rig of cameras (a stereo pair, or any mounts): each camera's features, "
        "stacked after the adjoint of its mounting pose")
