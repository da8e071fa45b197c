"""The vectorised servo loop: B episodes step in lock-step on arrays with the episode axis first.

Each step observes the target through the true camera (plus each episode's own noise), asks
the control law (`vsexp.control.law`: IBVS on any registered features, PBVS) for its error and
commanded velocity, applies the speed limit, moves the camera (the law's own motion or the
exponential of the velocity; where the sampled loop is not ideal, the exponential of the
robot's response to the command of `loop.latency` steps ago: `vsexp.control.loop`), lets the
law learn from the step, updates the metrics and the statuses, and compacts: episodes that
finish leave the working set (their final state is
written out), so the cost of a step follows the episodes still running. The loop never names a
law or a feature type; nothing branches on one episode's values, and no failure raises: it ends
that episode with a status.

Where the goal moves (`Episodes.goal`, `vsexp.control.goal_motion`), the world frame rides with
the target: each step the camera's pose in it changes by the inverse of the target's motion
after its own (T ← Δ⁻¹ T D), the feedforward of the goal's motion (`controller.feedforward`)
is added to the law's command before the speed limit, the camera then moves by the exponential
of the command (a law's own motion is the static goal's), and the tracking metrics sum the
errors of the last `goal.window` steps. The camera's path length is its own motion's.

Where compiled steps are registered for the law's (law, feature) pair (`Law.compiled`, bound
by the assembly from `LawType.compiled`: point IBVS) and no history is kept, every step after
the first (and the first too, where the stepper computes its exact condition number: its
`step0`) runs there instead, each episode to its end in one compiled call: the same step,
fused while the episode's numbers are in cache (equal to the generic step to the law's
`compiled_tolerance`, `tests/test_fused.py`; `Options.fused = False` keeps the generic). They
know neither a sampled loop nor a moving goal: those run on the generic step.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from vsexp.common.metrics import CODES, ENGINE_STATUSES, METRICS, NAMES, fill_values
from vsexp.control import goal_motion, metric_kernels
from vsexp.control import loop as sampled
from vsexp.control.frames import FrameKeeper, image_of
from vsexp.control.law import Law, compiled_stepper
from vsexp.features.base import Observation
from vsexp.features.depth import Batch
from vsexp.geometry import kernels, rng, se3
from vsexp.geometry.camera import CentralCamera
from vsexp.geometry.linalg import norm, rowsum
from vsexp.geometry.targets import transform_plane

Array = NDArray[np.float64]

STATUSES = ENGINE_STATUSES
RUNNING, CONVERGED, MAX_ITER, DIVERGED, BEHIND, LEFT, SINGULAR = (CODES[s] for s in (
    "running", "converged", "max_iter", "diverged", "behind_camera", "left_image", "singular"))
LOST_FEATURE = CODES["lost_feature"]
_TRACKED = tuple(m.name for m in METRICS if m.tracked)
"""The metrics whose accumulators `Tracks` keeps under their names, copied out as episodes end."""

_NOISE_STREAM = 1  # pixel noise on the target points
_IMAGE_NOISE_STREAM = 2  # noise on what rendering features measure (grey levels)


@dataclass(frozen=True)
class Options:
    """How a batch moves and what it keeps, whatever its law.

    motion: "exp" or "delta"; fov: "ignore" or "fail"; record_every: 0 for no history, k to keep
    every k-th step (and each episode's last); fused: see below.
    """

    motion: str = "exp"
    fov: str = "ignore"
    record_every: int = 0
    fused: bool = True
    """Run the compiled steps registered for the law (`Law.compiled`); False: the generic
    step always (the tests compare the two)."""
    frames: int = 0
    """Rendered frames kept per episode with the history (`control.frames`); 0: none."""


@dataclass
class Episodes:
    """Per-episode numbers, all with the episode axis first (B, ...): what every episode has,
    and the parameters its law type and feature type build (`Batch`es the engine compacts
    without naming their fields).

    P_w: target points in the world (B, N, 3); plane_w: their plane (B, 4) or None;
    T0: initial camera poses T_w_c; cam / cam_model: the true and the controller's cameras;
    gain (B, 6); T_w_goal: the desired camera pose in the world, NaN where unknown; uv_star:
    desired target projections (B, N, 2); seeds: uint64 (B,); T_w_g: the target's pose in the
    world (B, 4, 4) (what a rendering feature's observation needs); law_params: the law
    type's (`LawType.params`: PBVS's desired pose and target model, ...), feature_params: the
    feature type's (`FeatureType.params`: the desired measurement, the depth settings), or
    None; loop: the sampled loop's latency and robot (`control.loop`), None for the ideal loop;
    goal: the goal's motion and its feedforward (`control.goal_motion`), None for a static goal.
    """

    P_w: Array
    T0: Array
    cam: CentralCamera
    cam_model: CentralCamera
    gain: Array
    vmax: Array
    eterm: Array
    niter: NDArray[np.int64]
    sigma: Array
    seeds: NDArray[np.uint64]
    cond_limit: Array
    diverge_limit: Array
    uv_star: Array
    T_w_goal: Array
    plane_w: Array | None = None
    T_w_g: Array | None = None
    law_params: Batch | None = None
    feature_params: Batch | None = None
    loop: sampled.LoopParams | None = None
    goal: goal_motion.GoalParams | None = None

    @property
    def size(self) -> int:
        return len(self.T0)


HISTORY_BLOCK_ROWS = 4096
"""Rows a `History` gathers step by step before joining them into one block of arrays: a long
history then holds its values once, in few arrays, not a dozen small arrays (and their
headers) a step."""


@dataclass
class History:
    """Recorded steps in long form: row r belongs to episode `episode[r]` at step `step[r]`.

    Each step's rows are kept as given until HISTORY_BLOCK_ROWS are pending, then joined into a
    block (one array per column), so memory follows the values recorded."""

    columns: dict = field(default_factory=dict)
    pending: int = 0
    blocks: list = field(default_factory=list)

    def add(self, idx: NDArray, k: int, **values: Array) -> None:
        for name, value in (("episode", idx), ("step", np.full(len(idx), k)), *values.items()):
            self.columns.setdefault(name, []).append(value)
        self.pending += len(idx)
        if self.pending >= HISTORY_BLOCK_ROWS:
            self._join()

    def _join(self) -> None:
        if self.pending:
            self.blocks.append({name: np.concatenate(v) for name, v in self.columns.items()})
        self.columns, self.pending = {}, 0

    def arrays(self) -> dict[str, NDArray]:
        """Rows sorted by (episode, step); the blocks are released column by column, each row
        copied once, straight to its sorted place (a whole image a row is a large history)."""
        parts: dict[str, list] = {}
        for block in [*self.blocks, {n: v for n, v in self.columns.items()}]:
            for name, v in block.items():
                parts.setdefault(name, []).extend(v if isinstance(v, list) else [v])
        self.columns, self.pending, self.blocks = {}, 0, []
        if not parts:
            return {}
        ep, st = (np.concatenate(parts.pop(name)) for name in ("episode", "step"))
        order = np.lexsort((st, ep))
        where = np.empty_like(order)
        where[order] = np.arange(len(order))
        out = {"episode": ep[order], "step": st[order]}
        for name in list(parts):
            chunks = parts.pop(name)
            column = np.empty((len(order), *chunks[0].shape[1:]), np.result_type(*chunks))
            r = 0
            while chunks:
                chunk = chunks.pop(0)
                column[where[r:r + len(chunk)]] = chunk
                r += len(chunk)
            out[name] = column
        return out


@dataclass
class EngineResult:
    """The status and every metric of `vsexp.common.metrics.METRICS` per episode (arrays of shape
    (B,)), the final camera poses (B, 4, 4), the recorded history, and the goal: the desired
    camera poses (B, 4, 4) and desired image points of the target points (B, N, 2).

    `metrics` holds one array per metric name, in the declared order; each is also an attribute
    (`result.steps`, `result.final_err_px`). final_enorm is the law's own error norm as the
    stopping rule saw it at the last step: the measured features (noise included) for IBVS, the
    estimated remaining motion for PBVS. final_err_px is noise-free, from the true projection of
    the target points at the final pose (after the last step's motion): the largest distance (px)
    of a point from its desired image position, so episodes with and without noise compare on
    the same footing. The image-path metrics (path_ratio, overshoot, max_excursion) use the
    same true projection at the start of every step.
    """

    status: NDArray[np.int64]
    metrics: dict[str, NDArray]
    pose: Array
    history: dict[str, NDArray]
    goal_pose: Array | None = None
    uv_star: Array | None = None

    def __getattr__(self, name: str) -> NDArray:
        metrics = self.__dict__.get("metrics") or {}
        if name in metrics:
            return metrics[name]
        raise AttributeError(name)

    @property
    def status_names(self) -> list[str]:
        return [STATUSES[s] for s in self.status]


def _subset(ep: Episodes, keep: NDArray) -> Episodes:
    """The episodes selected by `keep`, every per-episode array indexed once."""
    values = {}
    for f in fields(ep):
        v = getattr(ep, f.name)
        if isinstance(v, CentralCamera | Batch):
            v = v.take(keep)
        elif v is not None:
            v = v[keep]
        values[f.name] = v
    return Episodes(**values)


class View(NamedTuple):
    """What the true camera sees of the target points, noise-free: pixels (B, N, 2), and per
    episode the smallest depth and whether every point is visible (in front, inside the image)."""

    uv: Array
    zmin: Array
    all_visible: NDArray


def _view(cam: CentralCamera, T_w_c: Array, X_w: Array) -> tuple[Array, View]:
    """World points (B, N, 3) seen by batched cameras at poses (B, 4, 4): the camera-frame
    points and the `View` (`CentralCamera.project`'s arithmetic, in one compiled pass)."""
    B, N = X_w.shape[:2]
    P_c, uv = np.empty((B, N, 3)), np.empty((B, N, 2))
    zmin, all_visible = np.empty(B), np.empty(B, dtype=bool)
    c = kernels.c_array
    kernels.view_points(c(T_w_c), c(X_w), c(cam.fpix), c(cam.u0), c(cam.v0), c(cam.width),
                        c(cam.height), P_c, uv, zmin, all_visible)
    return P_c, View(uv, zmin, all_visible)


def _depth_along_axis(T_w_c: Array, X_w: Array) -> Array:
    """Z in the camera frame (B,) of one world point per episode (B, 3)."""
    return np.einsum("bi,bi->b", X_w - T_w_c[:, :3, 3], T_w_c[:, :3, 2])


def observe(ep: Episodes, T_w_c: Array, k: int, noisy: bool, with_plane: bool = True,
            with_image: bool = True) -> tuple[Observation, View]:
    """What the true camera sees of the target at step k, for every episode of `ep`.

    Returns the observation and the noise-free `View`. With `noisy`, each episode's noise
    (σ = `ep.sigma`, its own seeded stream) goes on what the features measure: the target
    points' pixels, or, for a feature that renders the image (`with_image`), its grey levels
    (`Observation.noise`).
    """
    P_c, view = _view(ep.cam, T_w_c, ep.P_w)
    uv = view.uv
    with_image &= ep.T_w_g is not None
    if noisy and not with_image:
        noise = rng.normal(ep.seeds, k, uv.shape[1:], stream=_NOISE_STREAM)
        uv = uv + ep.sigma[:, None, None] * noise
    obs = Observation(uv, P_c, None)
    with_plane &= ep.plane_w is not None
    if with_plane or with_image:
        T_c_w = se3.inv(T_w_c)
        if with_plane:
            obs.plane_c = transform_plane(ep.plane_w, T_c_w)
        if with_image:
            obs.T_c_g, obs.cam = T_c_w @ ep.T_w_g, ep.cam
            if noisy:
                def draw(shape, seeds=ep.seeds, sigma=ep.sigma):
                    scale = sigma.reshape(-1, *([1] * len(shape)))
                    return scale * rng.normal(seeds, k, shape, stream=_IMAGE_NOISE_STREAM)
                obs.noise = draw
    return obs, view


_norm = norm


@dataclass
class Tracks(Batch):
    """The engine's running numbers per episode (B, ...), compacted with the episodes: the
    camera pose T (B, 4, 4), the target centroid (B, 3) and its initial depth z0 along the
    optical axis, and the metrics' accumulators (`vsexp.common.metrics`): path_length, retreat,
    min_depth, max_jcond, first_left_image, depth_err, path_deviation (with `segment`
    (B, 2, 3), the camera's initial and desired positions: `_deviation`); the image path's
    (`image`, see `_ImagePath`) and the velocity jitter's (`jitter`, see `_Jitter`); the
    sampled loop's delay line and robot (`loop`, None for the ideal loop); a moving goal's
    filter and tracking window (`goal`, None for a static goal). A fused stepper
    (`Law.compiled`) updates them in place."""

    T: Array
    centroid: Array
    z0: Array
    path_length: Array
    retreat: Array
    min_depth: Array
    max_jcond: Array
    first_left_image: NDArray[np.int64]
    depth_err: Array
    path_deviation: Array
    segment: Array
    image: ImageTracks
    jitter: JitterTracks
    loop: sampled.LoopState | None = None
    goal: goal_motion.GoalTracks | None = None
    final_err_px: Array | None = None
    """The final pixel error (B,) where a fused stepper computed it as its episodes ended (the
    same arithmetic as the engine's last view), else None."""

    @classmethod
    def start(cls, ep: Episodes) -> Tracks:
        B, centroid = ep.size, ep.P_w.mean(axis=1)
        return cls(T=ep.T0.copy(), centroid=centroid, z0=_depth_along_axis(ep.T0, centroid),
                   path_length=np.zeros(B), retreat=np.zeros(B), min_depth=np.full(B, np.inf),
                   max_jcond=np.full(B, np.nan), first_left_image=np.full(B, -1),
                   depth_err=np.full(B, np.nan), path_deviation=np.zeros(B),
                   segment=np.stack([ep.T0[:, :3, 3], ep.T_w_goal[:, :3, 3]], axis=1),
                   image=_ImagePath.start(B),
                   jitter=_Jitter.start(B),
                   loop=None if ep.loop is None else sampled.LoopState.start(ep.loop),
                   goal=None if ep.goal is None else goal_motion.GoalTracks.start(B))


def simulate(law: Law, ep: Episodes, options: Options = Options()) -> EngineResult:
    """Run every episode to its end under the control law `law` (`vsexp.control.law`); see the
    module docstring.

    Floating-point overflow and invalid operations are silenced here, for the run alone: an
    episode driven to extreme numbers (a gain of 1e300, noise of 1e300 px) gets non-finite
    values, and those end it with a status (`diverged`, `singular`, `behind_camera`) rather
    than printing numpy's warnings.
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _simulate(law, ep, options)


class _Loop(NamedTuple):
    """What every step of one batch shares: the law, the options and the batch's flags."""

    law: Law
    opt: Options
    noisy: bool
    limit_speed: bool
    history: History
    frames: FrameKeeper | None = None


def _simulate(law: Law, ep: Episodes, opt: Options) -> EngineResult:
    B = ep.size
    ep = replace(ep, cam=ep.cam.batch(B), cam_model=ep.cam_model.batch(B))
    loop = _Loop(law, opt, bool(np.any(ep.sigma > 0)), bool(np.any(np.isfinite(ep.vmax))),
                 History(), FrameKeeper(opt.frames, opt.record_every)
                 if opt.frames > 0 and opt.record_every > 0 else None)
    out = {"status": np.zeros(B, dtype=np.int64),
           **{name: np.full(B, fill, dtype=type(fill)) for name, fill in fill_values().items()}}
    pose_out = ep.T0.copy()
    final_err, known = np.full(B, np.nan), np.zeros(B, dtype=bool)  # a stepper's final_err_px
    # compiled steps where they are registered for the law: every step after the first (which
    # computes the exact condition number; the first too where the stepper's `step0` says it
    # computes it, the same number) when no history is kept, and the loop is ideal
    # (they apply the command itself: a latency or a robot runs on the generic step), and the
    # goal is static (they know no goal motion)
    stepper = compiled_stepper(law, ep, opt) if opt.fused and opt.record_every == 0 \
        and ep.loop is None and ep.goal is None else None

    # the running episodes: their numbers `w`, the engine's tracks `tr` and the law's state,
    # all indexed afresh only when some episodes finish
    idx, w, tr = np.arange(B), ep, Tracks.start(ep)
    state = law.start(ep, lambda T: observe(ep, T, 0, False)[0])
    k, k_end = 0, int(ep.niter.max()) + 1
    while k < k_end and len(idx):
        if stepper is not None and (k > 0 or getattr(stepper, "step0", False)):
            end, steps, enorm = stepper(k, k_end, w, tr, state, loop.noisy, loop.limit_speed)
            k = k_end
        else:
            end, enorm = _step(loop, state, w, tr, idx, k)
            steps, k = np.full(len(idx), k), k + 1
        done = end != RUNNING
        if np.any(done):
            d = idx[done]
            out["status"][d], out["steps"][d], out["final_enorm"][d] = end[done], steps[done], \
                enorm[done]
            for name in _TRACKED:
                out[name][d] = getattr(tr, name)[done]
            out["path_ratio"][d], out["overshoot"][d], out["max_excursion"][d] = \
                _ImagePath.result(tr.image, done)
            out["vel_jitter_t"][d], out["vel_jitter_r"][d] = _Jitter.result(tr.jitter, done)
            if tr.goal is not None:
                out["track_err_t"][d], out["track_err_r"][d], out["track_err_px"][d] = \
                    tr.goal.window.result(done)
            if (own := getattr(law, "own_metrics", None)) is not None:  # a law's own (the arm)
                for name, values in own(state).items():
                    out[name][d] = values[done]
            pose_out[d] = tr.T[done]
            if tr.final_err_px is not None:
                final_err[d], known[d] = tr.final_err_px[done], True
            keep = ~done
            idx, w, state, tr = idx[keep], _subset(w, keep), state.take(keep), tr.take(keep)

    # the true, noise-free projection at the final pose (after the last step's motion), unless
    # the compiled steps computed it for every episode
    if not known.all():
        final_uv = _view(ep.cam, pose_out, ep.P_w)[1].uv
        final_err = np.max(_norm(final_uv - ep.uv_star), axis=-1)
    out["final_err_px"] = final_err
    # the controlled frame's error: the camera's, or a law's own (`LawType.frame`: the
    # end-effector a fixed camera sees)
    controlled = getattr(law, "controlled_pose", None)
    final, goal = (pose_out, ep.T_w_goal) if controlled is None else \
        (controlled(ep, pose_out), controlled(ep, ep.T_w_goal))
    out["pose_err_t"], out["pose_err_r"] = _pose_error(final, goal)
    out["camera_path_ratio"] = _camera_path_ratio(out["path_length"], ep.T0, ep.T_w_goal)
    history = loop.history.arrays()
    if loop.frames is not None and history:
        history["frame"], history["frame_goal"] = loop.frames.columns(history["episode"],
                                                                      history["step"])
    return EngineResult(out.pop("status"), {name: out[name] for name in NAMES}, pose_out,
                        history, ep.T_w_goal, ep.uv_star)


def _step(loop: _Loop, state, w: Episodes, tr: Tracks, idx: NDArray, k: int
          ) -> tuple[NDArray, Array]:
    """The generic step k of the running episodes, in place on `tr` and the law's state:
    returns each episode's status after it (RUNNING where it goes on) and its error norm."""
    law, opt = loop.law, loop.opt
    T = tr.T
    obs, view = observe(w, T, k, loop.noisy, law.uses_plane, law.uses_image)
    Z = obs.P_c[..., 2]
    np.minimum(tr.min_depth, view.zmin, out=tr.min_depth)
    left = ~view.all_visible
    tr.first_left_image[left & (tr.first_left_image < 0)] = k
    np.maximum(tr.retreat, _depth_along_axis(T, tr.centroid) - tr.z0, out=tr.retreat)
    _ImagePath.step(tr.image, view.uv, w, k)
    if tr.goal is not None:  # the target's motion over this step, and the tracking window
        xi = goal_motion.step_twist(w.goal, k)
        tr.goal.window.step(k, w.niter, w.goal.window, T, w.T_w_goal, view.uv, w.uv_star)

    # the law's error, and which episodes end before moving
    enorm = law.error(state, w, obs, k)
    end = np.where(k >= w.niter, MAX_ITER, RUNNING)
    below = enorm < w.eterm  # (in a sampled loop, for as many steps as commands are in flight)
    end[below if tr.loop is None else sampled.settled(w.loop, tr.loop, below)] = CONVERGED
    if opt.fov == "fail":
        end[left] = LEFT
    end[~np.isfinite(enorm)] = DIVERGED
    end[view.zmin <= 0] = BEHIND  # (a NaN depth is no evidence: that episode diverged)
    lost = getattr(law, "lost", None)  # a feature lost in the image
    if lost is not None and (gone := lost(state, w)) is not None:
        end[gone] = LOST_FEATURE

    # the commanded velocity, within the speed limit; the exact condition number (max_jcond,
    # and the cond_limit test besides the solve's own) at step 0 alone, as the compiled steps
    v, singular, jcond = law.command(state, w, obs, exact=k == 0)
    np.fmax(tr.max_jcond, jcond, out=tr.max_jcond)
    if tr.goal is not None and w.goal.feedforward != "none":
        v = v + _feedforward(law, state, w, tr.goal, T, xi, k)
    singular |= ~np.isfinite(v).all(axis=1)
    clipped = None
    if loop.limit_speed:
        speed = _norm(v)
        scale = np.minimum(1.0, w.vmax / np.where(speed > 0, speed, 1.0))
        v *= scale[:, None]
        clipped = scale < 1.0
    end[(end == RUNNING) & singular] = SINGULAR
    if (halted := getattr(law, "halted", None)) is not None:  # a law's own end (joint limit)
        own = (end == RUNNING) & ((code := halted(state, v)) != RUNNING)
        end[own] = code[own]
    moving = end == RUNNING
    v[~moving] = 0.0
    _Jitter.step(tr.jitter, v, moving)

    # the command becomes motion: the law's own motion, or the exponential (or first-order
    # delta) of v; where the loop is not ideal, of the sampled loop's response u to v (its delay
    # line and robot, `control.loop`; a law's own motion is the ideal loop's), which the law
    # then learns from as the step's motion
    u = v if tr.loop is None else sampled.respond(w.loop, tr.loop, v, moving, k)
    D = law.motion(state, v, moving, clipped) if opt.motion == "exp" else se3.delta(u)
    if D is not None and (tr.loop is not None or (tr.goal is not None
                                                  and w.goal.feedforward != "none")) \
            and opt.motion == "exp":
        D = se3.exp(u)
    if D is None:
        T_next = np.empty(T.shape)
        kernels.compose_exp(kernels.c_array(T), kernels.c_array(u), T_next)
    else:  # a law's own product (the arm's: its fused steps' order of operations), or numpy's
        T_next = T @ D if (compose := getattr(law, "compose", None)) is None else compose(T, D)
    if (depth_err := law.depth_error(state, Z)) is not None:
        tr.depth_err = depth_err
    law.moved(state, obs, u, D, w.cam_model)
    T_own = T_next  # the camera's own motion (its path length)
    if tr.goal is not None:  # the target moves (over the steps the episode runs) relative to it
        xi[~moving] = 0.0
        T_next = goal_motion.relative_pose(T_next, xi)
        tr.goal.u_prev = u
    far = ~(_norm(T_next[:, :3, 3] - tr.centroid) < w.diverge_limit)
    end[moving & far] = DIVERGED
    if opt.record_every > 0:
        _record(loop, state, w, idx, k, end, obs, T_next, v, enorm, jcond, Z)
    tr.path_length += _norm(T_own[:, :3, 3] - T[:, :3, 3])
    np.maximum(tr.path_deviation, _deviation(T_next[:, :3, 3], tr.segment), out=tr.path_deviation)
    tr.T = T_next
    return end, enorm


def _feedforward(law: Law, state, w: Episodes, gt: goal_motion.GoalTracks, T: Array,
                 xi: Array, k: int) -> Array:
    """The feedforward of the goal's motion over step k (B, 6), in the camera frame, per step:
    the true twist ("known": Ad(T⁻¹) ξ_k), or the α–β filter's prediction from the law's
    measurements of the goal's motion over the last step ("estimated": `Law.goal_twist`)."""
    if w.goal.feedforward == "known":
        return goal_motion.in_camera(T, xi)
    gt.filt.update(law.goal_twist(state, gt.u_prev, k), w.goal.ff_gain)
    return gt.filt.predict()


def _record(loop: _Loop, state, w: Episodes, idx: NDArray, k: int, end: NDArray, obs: Observation,
            T_next: Array, v: Array, enorm: Array, jcond: Array, Z: Array) -> None:
    """Step k's history rows: of each episode at every `record_every`-th step and at its own
    last one (`end` after every test), decided per episode. The trace's jcond is exact (the
    law's `condition`, or step 0's), and feeds no metric or status."""
    rows = (end != RUNNING) | (k % loop.opt.record_every == 0)
    if not np.any(rows):
        return
    if k > 0:
        jcond = np.full(len(rows), np.nan)
        jcond[rows] = loop.law.condition(state, rows)
    values = dict(uv=obs.uv, pose=T_next, vel=v, enorm=enorm, jcond=jcond, z_true=Z,
                  **loop.law.trace(state, w, Z, T_next))
    loop.history.add(idx[rows], k, **{name: x[rows] for name, x in values.items()})
    if loop.frames is not None and (image := image_of(getattr(state, "meas", None))) is not None:
        goal = image_of(getattr(getattr(w, "feature_params", None), "s_star", None))
        loop.frames.add(idx[rows], k, end[rows] != RUNNING, image[rows],
                        None if goal is None else goal[rows])


@dataclass
class ImageTracks(Batch):
    """The image path's accumulators (B, ...): uv0 and uv, the first and latest positions
    (N, 2); length, the summed path length; e0 and e00, the initial pixel error (N, 2) and its
    squared norm; u0 and v0, the principal point; over, the largest negative projection so far;
    exc, the largest excursion so far (the first-step fields are set at step 0)."""

    length: Array
    over: Array
    exc: Array
    uv0: Array | None = None
    uv: Array | None = None
    e0: Array | None = None
    e00: Array | None = None
    u0: Array | None = None
    v0: Array | None = None


@dataclass
class JitterTracks(Batch):
    """The velocity jitter's sums (B,) of squared changes, translational and angular, the
    moves counted, and the previous velocity v_prev (B, 6)."""

    sum_t: Array
    sum_r: Array
    moves: Array
    v_prev: Array


class _ImagePath:
    """Running accumulators over the target points' true, noise-free image positions uv (B, N, 2)
    at the start of every step: their path length, their error's overshoot and their largest
    distance from the principal point (`vsexp.common.metrics` defines the three metrics; the step is
    `metric_kernels.image_path_step`).

    The state is an `ImageTracks`.
    """

    @staticmethod
    def start(B: int) -> ImageTracks:
        return ImageTracks(np.zeros(B), np.zeros(B), np.zeros(B))

    @staticmethod
    def step(st: ImageTracks, uv: Array, w: Episodes, k: int) -> None:
        c = kernels.c_array
        uv = c(uv)
        if k == 0:
            e0 = uv - w.uv_star
            st.uv0, st.uv, st.e0 = uv, uv, c(e0)
            st.e00 = _dot(e0.reshape(len(uv), -1), e0.reshape(len(uv), -1))
            st.u0, st.v0 = c(w.cam.u0), c(w.cam.v0)
        metric_kernels.image_path_step(uv, st.uv, c(w.uv_star), st.e0, st.e00, st.u0, st.v0,
                                       st.length, st.over, st.exc)
        st.uv = uv

    @staticmethod
    def result(st: ImageTracks, rows: NDArray) -> tuple[Array, Array, Array]:
        """path_ratio, overshoot and max_excursion of the episodes `rows` selects."""
        chord = rowsum(np.moveaxis(_norm(st.uv[rows] - st.uv0[rows]), -1, 0))
        ratio = np.where(chord > 0, st.length[rows] / np.where(chord > 0, chord, 1.0), np.nan)
        return ratio, st.over[rows], st.exc[rows]


class _Jitter:
    """Running sums of the squared step-to-step change of the commanded velocity (B, 6), split
    into translation and rotation, over the steps the camera moves (`common.metrics`; the step is
    `metric_kernels.jitter_step`)."""

    @staticmethod
    def start(B: int) -> JitterTracks:
        return JitterTracks(np.zeros(B), np.zeros(B), np.zeros(B), np.zeros((B, 6)))

    @staticmethod
    def step(st: JitterTracks, v: Array, moving: NDArray) -> None:
        metric_kernels.jitter_step(kernels.c_array(v), st.v_prev,
                                   np.ascontiguousarray(moving, dtype=bool), st.moves, st.sum_t,
                                   st.sum_r)

    @staticmethod
    def result(st: JitterTracks, rows: NDArray) -> tuple[Array, Array]:
        """RMS translational and angular jitter of the episodes `rows` selects (NaN for fewer
        than two moving steps)."""
        n = st.moves[rows] - 1
        safe = np.where(n > 0, n, 1.0)
        return (np.where(n > 0, np.sqrt(st.sum_t[rows] / safe), np.nan),
                np.where(n > 0, np.sqrt(st.sum_r[rows] / safe), np.nan))


def _deviation(p: Array, segment: Array) -> Array:
    """The distance (B,) of positions p (B, 3) from the segments (B, 2, 3) from a to b: the
    camera's from the straight line between its initial and desired positions (the metric
    path_deviation; the compiled steps do the same arithmetic in the same order). NaN where b is
    unknown; the distance from a where a = b."""
    a, b = segment[:, 0], segment[:, 1]
    d, w = b - a, p - a
    dd = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2]
    wd = w[:, 0] * d[:, 0] + w[:, 1] * d[:, 1] + w[:, 2] * d[:, 2]
    t = np.minimum(np.maximum(wd / np.where(dd > 0, dd, 1.0), 0.0), 1.0)
    t = np.where(dd > 0, t, 0.0)
    r = w - t[:, None] * d
    return np.sqrt(r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1] + r[:, 2] * r[:, 2])


def _camera_path_ratio(length: Array, T0: Array, T_goal: Array) -> Array:
    """The camera path's length (B,) over the distance from the initial camera positions T0
    (B, 4, 4) to the desired ones T_goal (the metric camera_path_ratio): NaN where they
    coincide to `SAME_PLACE` (a goal solved from its image points is rounded) or the goal is
    unknown."""
    d = _norm(T_goal[:, :3, 3] - T0[:, :3, 3])
    apart = d > SAME_PLACE
    return np.where(apart, length / np.where(apart, d, 1.0), np.nan)


SAME_PLACE = 1e-9
"""m: initial and desired camera positions closer than this are one (camera_path_ratio)."""


def _dot(a: Array, b: Array) -> Array:
    """Row-wise dot product of (B, m) arrays, summed in a fixed order (see `solve.rowsum`)."""
    return rowsum(np.moveaxis(a * b, -1, 0))


def _pose_error(T: Array, T_goal: Array) -> tuple[Array, Array]:
    """Translation (m) and rotation (rad) distance between final and desired camera poses."""
    dt = np.linalg.norm(T[:, :3, 3] - T_goal[:, :3, 3], axis=1)
    return dt, se3.rotation_angle(se3.inv(T_goal) @ T)
