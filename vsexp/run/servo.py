"""A notebook API that reads like the chapter: `IBVS(cam, pose0=..., pstar=...).run()`.

Each constructor assembles a control law (structure: `vsexp.control.law`) and `Episodes`
(numbers) for the engine. A pose0
of shape (B, 4, 4) runs B episodes at once, and every result field gains a leading B axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from vsexp.common.errors import Source, SpecError, VsexpError
from vsexp.config.keys import check_value
from vsexp.config.laws import (
    PLANE_PROBLEM,
    depth_problem,
    image_points_problem,
    jacobian_problem,
    law_problem,
    needs_plane,
    points_problem,
)
from vsexp.config.params import PARAMS, default_eterm, default_gain, reader
from vsexp.config.poses import parse_pose
from vsexp.config.rig import rig_problem
from vsexp.control import diagram
from vsexp.control.arm_law import arm_problem
from vsexp.control.engine import STATUSES, EngineResult, Episodes, Options, simulate
from vsexp.control.eye_to_hand import depth_points, eye_to_hand_problem
from vsexp.control.goal_motion import goal_problem
from vsexp.control.loop import loop_problem
from vsexp.control.registry import AUTO
from vsexp.control.simulator import simulator_problem
from vsexp.geometry import se3, targets
from vsexp.geometry.camera import CentralCamera
from vsexp.run.assembly import all_same, assemble, distinct
from vsexp.run.batch import _table
from vsexp.run.tables import POSE_COLUMNS, history_frame, summary_frame  # noqa: F401 (POSE_COLUMNS: re-exported)

if TYPE_CHECKING:  # matplotlib loads only when a plot method runs
    from vsexp.plot.episode import EpisodeView

Array = NDArray[np.float64]


class ArgumentError(VsexpError, ValueError):
    """An argument of the Python API that an experiment file would be refused for: the message
    names the argument, the experiment key it stands for, and the spec's own words."""

    def __init__(self, argument: str, key: str, message: str):
        self.argument, self.key, self.message = argument, key, message
        super().__init__(f"{argument} ({key}): {message}")


_API = Source("<api>")


def _check_one(argument: str, key: str, value) -> None:
    """Validate a Python value as the spec validates `key`, or raise ArgumentError."""
    try:
        check_value(key, value, _API)
    except SpecError as e:
        raise ArgumentError(argument, key, e.message) from None


def _check(argument: str, key: str, values: ArrayLike) -> None:
    """Validate every distinct value of an argument (scalar or per episode) as the spec validates
    `key`; raise ArgumentError with the spec's message on the first it refuses."""
    for value in np.unique(np.asarray(values)).tolist():
        _check_one(argument, key, value)


def _check_settings(law: str, N: int, *, gain, depth, depth0, eterm, niter, jacobian, vmax,
                    motion, fov, noise, record, cond_limit, diverge_limit, pstar,
                    extra: dict[str, Any]) -> None:
    """Refuse what `vsexp.config.spec` refuses for the same settings, with its messages."""
    for key, value in extra.items():
        if key not in PARAMS:
            raise ArgumentError("settings", key, "not a setting (see `vsexp keys`)")
        for one in (value if isinstance(value, list | np.ndarray) else [value]):
            _check_one("settings", key, one.item() if isinstance(one, np.generic) else one)
    if found := loop_problem(extra):
        raise ArgumentError("settings", *found)
    if found := simulator_problem({"controller.type": law, **extra}):
        raise ArgumentError("settings", *found)
    if found := goal_problem({"controller.type": law, **extra}):
        raise ArgumentError("settings", *found)
    if found := eye_to_hand_problem({"controller.type": law, **extra}):
        raise ArgumentError("settings", *found)
    q0 = extra.get("robot.q0")  # per episode: a list of joint vectors, or one for all
    for one in (q0 if q0 is not None and len(q0) and isinstance(q0[0], list | np.ndarray)
                else [q0]):
        if found := arm_problem({**extra, "robot.q0": None if one is None else list(one)}):
            raise ArgumentError("settings", *found)
    rig = {k: v for k, v in extra.items() if k.startswith("rig.")}  # per episode: lists
    for i in range(max([len(v) for v in rig.values() if isinstance(v, list | np.ndarray)],
                       default=1)):
        one = {k: v[i] if isinstance(v, list | np.ndarray) else v for k, v in rig.items()}
        if found := rig_problem({"controller.type": law, **extra, **one,
                                 "controller.depth": depth if isinstance(depth, str) else None}):
            raise ArgumentError("settings", *found)
    choice = extra.get("controller.law", AUTO)
    if problem := law_problem(law, choice):
        raise ArgumentError("settings", "controller.law", problem)
    for argument, key, value in [
            ("niter", "controller.niter", niter), ("noise", "noise.sigma", noise),
            ("eterm", "controller.eterm", eterm), ("vmax", "controller.vmax", vmax),
            ("depth0", "controller.depth0", depth0), ("jacobian", "controller.jacobian", jacobian),
            ("motion", "controller.motion", motion), ("fov", "controller.fov", fov),
            ("record", "record.history", record), ("cond_limit", "controller.cond_limit",
                                                    cond_limit),
            ("diverge_limit", "controller.diverge_limit", diverge_limit)]:
        _check(argument, key, value)
    if problem := jacobian_problem(law, jacobian, choice):
        raise ArgumentError("jacobian", "controller.jacobian", problem)
    g = np.asarray(gain, dtype=float)
    if g.shape[-1:] == (6,):  # six diagonal gains (per episode): the spec's list form
        for row in np.unique(g.reshape(-1, 6), axis=0).tolist():
            _check_one("gain", "controller.gain", row)
            if not any(x > 0 for x in row):
                raise ArgumentError("gain", "controller.gain",
                                    "all six gains are zero; expected at least one > 0")
    else:
        _check("gain", "controller.gain", g)
    if isinstance(depth, str):
        _check("depth", "controller.depth", depth)
    elif depth is not None:
        _check("depth", "controller.depth", np.asarray(depth, dtype=float))
    if problem := depth_problem(law, depth, choice):
        raise ArgumentError("depth", "controller.depth", problem)
    if problem := points_problem(law, N, choice):
        raise ArgumentError("P", "target.points", problem)
    if pstar is not None:
        if problem := image_points_problem(law, choice):
            raise ArgumentError("pstar", "desired.pstar", problem)
        n_star = np.shape(pstar)[-2] if np.ndim(pstar) >= 2 else 0
        if np.shape(pstar)[-1:] != (2,) or n_star != N:
            raise ArgumentError("pstar", "desired.pstar", f"{n_star} points given; expected "
                                f"{N}, one per target point")


@dataclass
class Result:
    """What `.run()` returns: status, steps, final pose and the per-step history.

    history holds p (K, N, 2) measured at the start of each step, pose (K, 4, 4) after the step's
    motion, pose_est (K, 4, 4) the camera pose that PBVS's estimate implies after the same motion
    (NaN for IBVS; `pose_est - pose` is the estimation error), vel (K, 6), enorm (K,), jcond (K,),
    z_true and z_est (K, N), s (K, m) — each with a leading B axis (and NaN-padded to a common
    K) when the run was batched.
    """

    engine: EngineResult
    batched: bool
    episodes: Episodes | None = None  # what was run: initial poses, target, camera (plots)
    law: str = ""  # controller.type: "ibvs", "pbvs", "ibvs_lines", ...

    def _pick(self, a):
        return a if self.batched else a[0]

    @property
    def status(self):
        names = np.array(self.engine.status_names)
        return names if self.batched else str(names[0])

    @property
    def steps(self):
        return self._pick(self.engine.steps)

    @property
    def pose(self):
        return self._pick(self.engine.pose)

    @property
    def summary(self) -> pd.DataFrame:
        """One row per episode: the status, every metric of `common.metrics`, in order, and the
        goal columns (`metrics.GOAL`)."""
        return summary_frame(self.engine)

    @cached_property
    def history(self) -> dict[str, Array]:
        h = self.engine.history
        if not h:
            return {}
        B = len(self.engine.steps)
        rows = {"p": "uv", "pose": "pose", "pose_est": "pose_est", "vel": "vel", "enorm": "enorm",
                "jcond": "jcond", "z_true": "z_true", "z_est": "z_est", "s": "s"}
        steps = np.unique(h["step"])
        pos = np.searchsorted(steps, h["step"])
        out = {}
        for name, col in rows.items():
            a = np.full((B, len(steps), *h[col].shape[1:]), np.nan)
            a[h["episode"], pos] = h[col]
            out[name] = a if self.batched else a[0]
        out["step"] = steps
        return out

    def to_dataframe(self) -> pd.DataFrame:
        """The history in long form: one row per (episode, recorded step)."""
        return history_frame(self.engine.history)

    # --- the book's plots: the report's episode panels (`vsexp.plot.episode`) ----------------

    def view(self, episode: int = 0) -> EpisodeView:
        """One episode's history as the chapter's panels draw it (episode: its index in the
        batch). A run without history (record="none") has nothing to draw."""
        from vsexp.plot.episode import EpisodeView

        h = self.engine.history
        mine = np.flatnonzero(h["episode"] == episode) if h else np.zeros(0, dtype=int)
        if self.episodes is None or not len(mine):
            raise VsexpError(f"episode {episode} has no recorded history to plot: run with "
                             "record='full' (or a step interval)")
        ep = self.episodes
        steps = int(self.engine.steps[episode])
        step = np.asarray(h["step"])[mine]
        moved = step < steps
        x0 = se3.to_xyzrpy(ep.T0[episode])
        xyzrpy = se3.to_xyzrpy(np.asarray(h["pose"])[mine][moved])
        rpy = np.vstack([x0[3:], xyzrpy[:, 3:]])
        rpy[0] = np.where(rpy[0] <= -np.pi + 1e-9, rpy[0] + 2 * np.pi, rpy[0])  # +pi, not -pi
        cam = ep.cam.take(np.array([episode]))
        w, hgt = int(np.ravel(cam.width)[0]), int(np.ravel(cam.height)[0])
        fpix = float(np.ravel(cam.fpix)[0])
        return EpisodeView(
            law=self.law, step=step, uv=np.asarray(h["uv"])[mine],
            vel=np.asarray(h["vel"])[mine], enorm=np.asarray(h["enorm"])[mine],
            jcond=np.asarray(h["jcond"])[mine], z_true=np.asarray(h["z_true"])[mine],
            z_est=np.asarray(h["z_est"])[mine], moved=moved, t=np.r_[0, step[moved] + 1],
            xyz=np.vstack([x0[:3], xyzrpy[:, :3]]), rpy=np.unwrap(rpy, axis=0),
            size=(w, hgt), pstar=np.asarray(self.engine.uv_star[episode]),
            points=np.asarray(ep.P_w[episode]), half_fov=(w / 2 / fpix, hgt / 2 / fpix))

    def _plot(self, kind: str, episode: int, fig):
        from vsexp.plot import draw
        from vsexp.plot.episode import TITLES, panel

        if fig is None:
            tall = 1.5 if kind == "pose" else 1.2 if kind in ("paths", "view3d") else 1.0
            fig = draw.new_figure(4.2, 3.2 * tall)
        import matplotlib as mpl

        with mpl.rc_context(draw.STYLE):
            panel(fig, kind, self.view(episode))
        fig.suptitle(TITLES[kind], fontsize=9)
        return fig

    def plot_p(self, episode: int = 0, fig=None):
        """Image-plane feature paths, ○ initial and ☆ desired (the book's `plot_p`); for line
        features the initial, final and desired lines. Returns the matplotlib figure (or draws
        on `fig`, a Figure or SubFigure)."""
        return self._plot("paths", episode, fig)

    def plot_vel(self, episode: int = 0, fig=None):
        """The six commanded velocity components against time (`plot_vel`)."""
        return self._plot("velocity", episode, fig)

    def plot_camera(self, episode: int = 0, fig=None):
        """Camera position over roll-pitch-yaw against time (`plot_camera`)."""
        return self._plot("pose", episode, fig)

    def plot_jcond(self, episode: int = 0, fig=None):
        """The image Jacobian's condition number against time (`plot_jcond`); PBVS inverts no
        Jacobian, so it has none: ValueError."""
        if self.law == "pbvs":
            from vsexp.plot.episode import NO_JACOBIAN

            raise ValueError(f"{NO_JACOBIAN}; plot_error shows its remaining motion")
        return self._plot("condition", episode, fig)

    def plot_error(self, episode: int = 0, fig=None):
        """The law's error norm against time, in the law's unit (PBVS: the remaining-motion
        twist; lines: θ and ρ), on a log scale."""
        return self._plot("error", episode, fig)

    def plot_world(self, episode: int = 0, fig=None):
        """The camera's path in 3-D, with the target and the cameras at start and end."""
        return self._plot("view3d", episode, fig)

    def plot_all(self, episode: int = 0):
        """Every panel that applies to the law, as the report's episode figure draws them."""
        from vsexp.plot import draw
        from vsexp.plot.episode import TITLES, panel, panels_of

        view = self.view(episode)
        kinds = panels_of(view)
        rows = -(-len(kinds) // 3)
        fig = draw.new_figure(11.1, rows * 4.2 + 0.3)
        import matplotlib as mpl

        with mpl.rc_context(draw.STYLE):
            for sub, kind in zip(fig.subfigures(rows, 3).ravel(), kinds, strict=False):
                panel(sub, kind, view)
                sub.suptitle(TITLES[kind], fontsize=9)
        return fig


def _batch_poses(pose0: ArrayLike) -> tuple[Array, bool]:
    T = np.asarray(pose0, dtype=float)
    return (T, True) if T.ndim == 3 else (T[None], False)


def _per_episode(value, B: int, width: int | None = None) -> Array:
    """A scalar or (B,) value as (B,); with `width`, a vector of that length (shared) or a
    (B,) / (B, width) array as (B, width)."""
    a = np.asarray(value, dtype=float)
    if width is None:
        return np.broadcast_to(a, (B,)).copy()
    if a.ndim == 1 and len(a) != width:
        a = a[:, None]
    return np.broadcast_to(a, (B, width)).copy()


class Servo:
    """A configured set of episodes; `.run()` simulates them."""

    def __init__(self, law, episodes: Episodes, options: Options, batched: bool,
                 kind: str = "", simulator: str = "engine"):
        self.law, self.episodes, self.options, self.batched = law, episodes, options, batched
        self.kind = kind  # controller.type, for the plots
        self.simulator = simulator  # loop.simulator: the engine, or the block diagram

    def run(self) -> Result:
        run = diagram.simulate if self.simulator == "bdsim" else simulate
        return Result(run(self.law, self.episodes, self.options), self.batched,
                      self.episodes, self.kind)


def _one_value(v: Any, B: int) -> list | pd.Series:
    """A setting's one value as a column of B rows: a number repeated as numbers, any other
    value as B references to it (as `[v] * B` would make them, without its cells' types
    inferred one by one)."""
    if isinstance(v, bool | int | float | np.number) or v is None:
        return [v] * B
    out = np.empty(B, dtype=object)
    out.fill(v)
    return pd.Series(out, dtype=object, copy=False)  # (text as objects, not pandas' text)


def _depth_setting(depth, B: int, N: int, batched: bool) -> tuple[str, Array | None]:
    """The depth mode ("true", "estimate", "constant") and, for a constant, depths (B, N).

    A constant may be a scalar, one per point (N,) for a single episode, one per episode (B,)
    for a batch, or (B, N).
    """
    if depth is None or (isinstance(depth, str) and depth == "true"):
        return "true", None
    if isinstance(depth, str):
        return depth, None
    d = np.asarray(depth, dtype=float)
    if d.ndim == 1 and batched:
        d = d[:, None]
    return "constant", np.broadcast_to(d, (B, N)).copy()


def build(law: str, cam: CentralCamera, P_g: ArrayLike, pose0: ArrayLike, *,
          target_pose: ArrayLike | None = None, posef: ArrayLike | None = None,
          pstar: ArrayLike | None = None, gain=None, depth=None, depth0=1.0,
          eterm=None, niter=200, jacobian: str = "current", vmax=np.inf, motion: str = "exp",
          fov: str = "ignore", noise=0.0, model: CentralCamera | None = None, seed=0,
          record: str | int = "full", cond_limit=1e8, diverge_limit=1e3,
          photometric: dict | None = None, settings: dict[str, Any] | None = None) -> Servo:
    """Assemble any controller; the named constructors below fix `law` and the features.

    law: the controller type, "ibvs", "pbvs", "ibvs_lines", "ibvs_ellipse" or
    "ibvs_photometric" (photometric: the keyword arguments of `PhotometricFeature`), or any
    registered feature type. settings: any other keys of the parameter table (`vsexp keys`),
    each a value or a list of one per episode, checked as an experiment file's: the law
    (`{"controller.law": "lm", "controller.mu": 0.1}`) and a law's or feature type's own
    settings, which this signature need not know. P_g: target points (N, 3) or (B, N, 3)
    in the goal frame, placed in the world by target_pose (default identity). posef: desired
    pose of the goal seen from the camera, Cd_T_G (default SE3(0, 0, 1)); pstar instead gives
    the desired image points (point IBVS). Every numeric argument may be per episode (a leading
    B axis); a 6-vector gain is the diagonal gain of every episode. model: the controller's
    camera model, differing from cam in f and the principal point only.

    The arguments become a table of settings, one row per episode, that
    `vsexp.run.assembly.assemble` turns into the engine's law and episodes, as it does for the
    runner. Raises ArgumentError (a ValueError) for a setting that an experiment file would be
    refused for, with the spec's message. Whatever it accepts, one episode's numbers decide
    that episode alone: a non-finite target point ends its own episode (`diverged`), never the
    batch.
    """
    T0, batched = _batch_poses(pose0)
    B = len(T0)
    P_g = np.broadcast_to(np.asarray(P_g, dtype=float), (B, *np.shape(P_g)[-2:])).copy()
    N = P_g.shape[1]
    extra = dict(settings or {})
    choice = extra.get("controller.law", AUTO)
    gain = default_gain(law, choice) if gain is None else gain
    eterm = default_eterm(law, choice) if eterm is None else eterm
    _check_settings(law, N, gain=gain, depth=depth, depth0=depth0, eterm=eterm, niter=niter,
                    jacobian=jacobian, vmax=vmax, motion=motion, fov=fov, noise=noise,
                    record=record, cond_limit=cond_limit, diverge_limit=diverge_limit,
                    pstar=pstar, extra=extra)
    first, again = distinct(P_g)  # one plane fit per distinct target
    planes = targets.planes_of(P_g[first])[again]
    flat = np.isnan(planes[:, 0]) & np.all(np.isfinite(P_g), axis=(1, 2))
    if needs_plane(law, choice) and np.any(flat):
        raise ArgumentError("P", "target.points", PLANE_PROBLEM.format(law=law))
    cam_b = cam.batch(B)
    model_b = cam_b if model is None else model.batch(B)
    if not (np.array_equal(model_b.rho, cam_b.rho) and np.array_equal(model_b.width, cam_b.width)
            and np.array_equal(model_b.height, cam_b.height)):
        raise ArgumentError("model", "model.f", "the controller's camera model may differ from "
                            "the camera in f and the principal point only, not in pixel pitch "
                            "or resolution")
    # (a constant depth is one per point the law's camera sees: the end-effector's, eye-to-hand)
    depth_mode, depth_values = _depth_setting(
        depth, B, depth_points({"controller.type": law, **extra}, N), batched)

    def rows(values) -> list | pd.Series:
        """One cell per episode: the rows of a (B, ...) array, or, where every row is the same
        (one value given for all), one copy of it in every cell, as the runner's constants
        reach the assembly (which then converts it once)."""
        values = np.asarray(values)
        if len(values) > 1 and all_same(values):
            return _one_value(values[0].copy(), len(values))
        return list(values)

    T_w_g = np.broadcast_to(np.eye(4) if target_pose is None else np.asarray(target_pose, float),
                            (B, 4, 4))
    values = {
        "controller.type": law, "target.type": "points", "target.points": rows(P_g),
        "target.pose": rows(T_w_g), "initial.pose": rows(T0),
        "camera.f": cam_b.f, "camera.rho": cam_b.rho, "camera.width": cam_b.width,
        "camera.height": cam_b.height, "camera.u0": cam_b.u0, "camera.v0": cam_b.v0,
        "model.f": model_b.f, "model.u0": model_b.u0, "model.v0": model_b.v0,
        "controller.gain": rows(_per_episode(gain, B, 6)),
        "controller.depth": depth_mode if depth_values is None else rows(depth_values),
        "controller.depth0": _per_episode(depth0, B), "controller.eterm": _per_episode(eterm, B),
        "controller.niter": np.broadcast_to(np.asarray(niter, dtype=np.int64), (B,)),
        "controller.jacobian": jacobian, "controller.vmax": _per_episode(vmax, B),
        "controller.motion": motion, "controller.fov": fov,
        "controller.cond_limit": _per_episode(cond_limit, B),
        "controller.diverge_limit": _per_episode(diverge_limit, B),
        "noise.sigma": _per_episode(noise, B), "record.history": record}
    if pstar is not None:
        values["desired.pstar"] = rows(np.broadcast_to(np.asarray(pstar, float), (B, N, 2)))
    else:
        posef = parse_pose(targets.DESIRED_POSE) if posef is None else np.asarray(posef, float)
        values["desired.pose"] = rows(np.broadcast_to(posef, (B, 4, 4)))
    names = {"n": "grid", "region": "region", "sigma": "sigma", "texture": "texture"}
    values.update({f"photometric.{names[k]}": v for k, v in (photometric or {}).items()})
    values.update(extra)
    # per episode, or one value for all (a column of that one object); the defaults as the
    # runner's worker fills them (`batch._table`)
    table = _table(pd.DataFrame({k: v if isinstance(v, list | np.ndarray | pd.Series) else
                                 _one_value(v, B) for k, v in values.items()}))
    a = assemble(table, np.broadcast_to(np.asarray(seed, dtype=np.uint64), (B,)))
    # the plots' kind: the feature type, or a law that takes none by its name ("pbvs")
    return Servo(a.law, a.episodes, a.options, batched, reader(law, choice)[1], a.simulator)


def IBVS(cam: CentralCamera, P: ArrayLike | None = None, pose0: ArrayLike | None = None,
         pstar: ArrayLike | None = None, **options) -> Servo:
    """Point-feature IBVS (Eq. 15.11). Defaults are the chapter's: the 0.5 m square at Z = 0,
    pose0 = SE3(1,1,-3)·Rz(0.6), p* the 400 × 400 square about the principal point, gain 0.08,
    eterm 0.5 px, the true depth (pass depth=3.0 for a constant, or "estimate")."""
    P = targets.mkgrid(2, 0.5) if P is None else P
    pose0 = se3.trans(1, 1, -3) @ se3.rz(0.6) if pose0 is None else pose0
    if pstar is None and options.get("posef") is None:
        n = np.shape(P)[-2]
        if n != 4:
            raise ArgumentError("pstar", "desired.pstar", f"4 points given; expected {n}, one "
                                "per target point (the default pstar is the chapter's 4-point "
                                "square: give pstar, or posef for the desired view)")
        pstar = np.asarray(cam.pp, dtype=float) + 200 * np.array([[-1, -1], [-1, 1], [1, 1],
                                                                 [1, -1]])
    return build("ibvs", cam, P, pose0, pstar=pstar, **options)


def PBVS(cam: CentralCamera, P: ArrayLike | None = None, pose0: ArrayLike | None = None,
         posef: ArrayLike | None = None, **options) -> Servo:
    """PBVS (Sect. 15.1): defaults as the chapter's example, gain 0.05, Cd_T_G = SE3(0, 0, 1)."""
    P = targets.mkgrid(2, 0.5) if P is None else P
    pose0 = se3.trans(1, 1, -3) @ se3.rz(0.6) if pose0 is None else pose0
    return build("pbvs", cam, P, pose0, posef=posef, **options)


def IBVSLines(cam: CentralCamera, P: ArrayLike | None = None, pose0: ArrayLike | None = None,
              posef: ArrayLike | None = None, **options) -> Servo:
    """IBVS on the lines through consecutive target points (the `IBVS_l` example: three points
    of a circle of radius 0.5 in the plane Z = 3, so three lines)."""
    P = targets.circle([0, 0, 0], 0.5, 3) if P is None else P
    options.setdefault("target_pose", se3.trans(0, 0, 3))
    pose0 = se3.trans(0.5, 0.4, -1) @ se3.rz(0.4) if pose0 is None else pose0
    return build("ibvs_lines", cam, P, pose0, posef=posef, **options)


def IBVSEllipse(cam: CentralCamera, P: ArrayLike | None = None, pose0: ArrayLike | None = None,
                posef: ArrayLike | None = None, **options) -> Servo:
    """IBVS on the ellipse fitted to the image of a circle, stacked with its first point (the
    `IBVS_e` example: 10 points on a circle of radius 0.5 in the plane Z = 3)."""
    P = targets.circle([0, 0, 0], 0.5, 10) if P is None else P
    options.setdefault("target_pose", se3.trans(0, 0, 3))
    pose0 = se3.trans(0.5, 0.4, -1) @ se3.rz(0.4) if pose0 is None else pose0
    return build("ibvs_ellipse", cam, P, pose0, posef=posef, **options)


def IBVSPhotometric(cam: CentralCamera, P: ArrayLike | None = None,
                    pose0: ArrayLike | None = None, posef: ArrayLike | None = None, *,
                    grid: int = 24, region: float = 0.5, sigma: float = 1.0, texture: int = 0,
                    **options) -> Servo:
    """Photometric IBVS (Sect. 15.3.3): the intensities of a textured plane at a grid of
    pixels. The plane is the target's (default the 0.5 m square at Z = 0, whose corners serve
    the summary metrics); the desired view is from posef (default SE3(0, 0, 1)). `noise` is
    the standard deviation of the intensities' noise in grey levels of an 8-bit image (the
    intensities span [0, 1], so σ = 1 is 1/255)."""
    P = targets.mkgrid(2, 0.5) if P is None else P
    pose0 = se3.trans(0.05, -0.05, -1.1) @ se3.rz(0.1) if pose0 is None else pose0
    return build("ibvs_photometric", cam, P, pose0, posef=posef,
                 photometric={"n": grid, "region": region, "sigma": sigma, "texture": texture},
                 **options)


__all__ = ["IBVS", "PBVS", "STATUSES", "ArgumentError", "IBVSEllipse", "IBVSLines",
           "IBVSPhotometric", "Result", "Servo", "build"]
