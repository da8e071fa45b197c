"""The one assembly: a table of resolved settings -> the control law, `Episodes` and `Options`.

Both the runner's worker (`batch.run_chunk`) and the notebook API (`servo.build`, behind
`IBVS(...)`, `PBVS(...)`, ...) make a table (a `pandas.DataFrame`, one row per episode, one
column per `vsexp.config.params` key, defaults filled, the structural keys shared by every row) and
call `assemble`. Values are as the spec resolves them; poses are pose strings or 4 × 4 arrays,
point lists are lists or arrays, per row; an unset optional value is None (or NaN). The law
comes from the law registry (`vsexp.control.registry`) and its features from the feature
registry (`vsexp.features.registry`); the compiled steps registered for that (law, feature)
pair, if any, are bound to the law here. Nothing here names a law or a feature type.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from vsexp.common.values import unset
from vsexp.config import subsets
from vsexp.config.laws import depth_mode
from vsexp.config.params import default_eterm, default_gain, reads
from vsexp.config.poses import parse_poses
from vsexp.control import diagram
from vsexp.control.arm_law import NO_ARM, arm_params, with_arm
from vsexp.control.engine import EngineResult, Episodes, Options, observe, simulate
from vsexp.control.goal_motion import GoalParams, goal_params
from vsexp.control.law import LawType
from vsexp.control.loop import LoopParams, is_ideal, loop_params
from vsexp.control.pbvs import solvepnp
from vsexp.control.registry import resolve
from vsexp.features.base import FeatureType, Setup
from vsexp.geometry import se3, targets
from vsexp.geometry.arm_models import ARMS
from vsexp.geometry.camera import CentralCamera

Array = NDArray[np.float64]


@dataclass
class Assembly:
    """What the engine runs: `engine.simulate(law, episodes, options)`, or, where
    `loop.simulator` is "bdsim", the block diagram's (`control.diagram.simulate`)."""

    law: Any
    episodes: Episodes
    options: Options
    simulator: str = "engine"

    def run(self) -> EngineResult:
        """The episodes' results from the simulator `loop.simulator` names."""
        run = diagram.simulate if self.simulator == "bdsim" else simulate
        return run(self.law, self.episodes, self.options)


def _floats(table: pd.DataFrame, key: str, fallback: Any = np.nan) -> Array:
    """A number column (B,) as floats, an unset cell (None or NaN) as `fallback`: one array
    conversion (numpy reads None as NaN), not a test per cell."""
    x = np.array(table[key].to_numpy(), dtype=float)
    if not unset(fallback):
        x[np.isnan(x)] = fallback
    return x


def _one_object(cells: Any) -> bool:
    """Whether every cell is the first cell's object: a column a constant or a default fills,
    whose value is then converted once for every row."""
    from vsexp.run.batch import _one_object as same_object  # addresses compared by numpy

    if isinstance(cells, np.ndarray) and cells.dtype == object:
        return same_object(cells)
    return all(c is cells[0] for c in cells)


def distinct(*arrays: NDArray) -> tuple[NDArray, NDArray]:
    """(first, inverse): the row positions of the distinct rows of `arrays` (each (B, ...),
    compared bit for bit, together) and each row's index into them, so that a per-episode
    computation made once per distinct row, `f(x[first])[inverse]`, is `f(x)`, bit for bit
    where f treats each row alone (a batch's episodes mostly share their target, camera and
    goal: one plane fit or PnP solve instead of B)."""
    B = len(arrays[0])
    if all_same(*arrays):
        return np.zeros(min(B, 1), dtype=np.intp), np.zeros(B, dtype=np.intp)
    rows = np.concatenate([_bytes(a) for a in arrays], axis=1)
    _, first, inverse = np.unique(np.ascontiguousarray(rows).view(
        np.dtype((np.void, rows.shape[1]))).reshape(-1), return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


def all_same(*arrays: NDArray) -> bool:
    """Whether every row of `arrays` (each (B, ...)) is the first, bit for bit (B = 0: yes)."""
    return all(len(a) == 0 or a.strides[0] == 0 or bool((_bytes(a) == _bytes(a[:1])).all())
               for a in arrays)  # (a zero stride: every row is the same memory)


def _bytes(a: NDArray) -> NDArray:
    """Each row of a (B, ...) as its bytes (B, k)."""
    return np.ascontiguousarray(a).reshape(len(a), -1).view(np.uint8).reshape(len(a), -1)


def poses(values, key: str, default: str | None = None) -> Array:
    """(B, 4, 4) from per-row poses: 4 × 4 arrays as they are, strings through `parse_poses`,
    an unset cell as the pose `default` (when given); a column of one object converted once."""
    cells = values.to_numpy() if isinstance(values, pd.Series) else list(values)
    if len(cells) and _one_object(cells):
        one = _poses([cells[0]], key, default)
        return np.broadcast_to(one, (len(cells), 4, 4)).copy()
    return _poses(list(cells), key, default)


def _poses(values: list[Any], key: str, default: str | None) -> Array:
    if values and isinstance(values[0], np.ndarray):  # matrices (the notebook's): one copy
        try:
            out = np.array(values, dtype=float)
        except (TypeError, ValueError):  # a text or an unset cell among them
            out = None
        if out is not None and out.shape == (len(values), 4, 4):
            return out
    if default is not None:
        values = [default if unset(v) else v for v in values]
    out = np.empty((len(values), 4, 4))
    text = [i for i, v in enumerate(values) if isinstance(v, str)]
    if len(text) < len(values):
        matrices = [i for i, v in enumerate(values) if not isinstance(v, str)]
        out[matrices] = np.array([values[i] for i in matrices], dtype=float)
    if text:
        out[text] = parse_poses([values[i] for i in text], key=key)
    return out


def cameras(table: pd.DataFrame) -> tuple[CentralCamera, CentralCamera]:
    """The true camera and the controller's model of it, batched (B,); unset model values are
    the true camera's, an unset principal point the image centre."""
    f, rho = _floats(table, "camera.f"), _floats(table, "camera.rho")
    w, h = _floats(table, "camera.width"), _floats(table, "camera.height")
    u0, v0 = _floats(table, "camera.u0"), _floats(table, "camera.v0")
    u0, v0 = np.where(np.isnan(u0), w / 2, u0), np.where(np.isnan(v0), h / 2, v0)
    cam = CentralCamera(f, rho, (w, h), (u0, v0))
    mf, mu, mv = (_floats(table, k) for k in ("model.f", "model.u0", "model.v0"))
    model = CentralCamera(np.where(np.isnan(mf), f, mf), rho, (w, h),
                          (np.where(np.isnan(mu), u0, mu), np.where(np.isnan(mv), v0, mv)))
    return cam, model


def target_points(table: pd.DataFrame, seeds: NDArray, cam: CentralCamera,
                  model: CentralCamera) -> Array:
    """The target points the controller uses, in the goal frame, (B, N, 3): the target's, or
    the `target.subset` of them (`vsexp.config.subsets`)."""
    first = table.iloc[0]
    kind = first["target.type"]
    if kind == "points":  # each episode's own list: its rows as goal_points makes them
        cells = table["target.points"].to_numpy()
        if _one_object(cells):
            one = targets.goal_points(kind, points=cells[0])
            P = np.broadcast_to(one, (len(cells), *one.shape)).copy()
        else:
            P = _stacked(cells, 3)
            if P is None:
                P = np.stack([targets.goal_points(kind, points=p) for p in cells])
    else:  # (B,) sizes times the unit shape
        P = targets.goal_points(kind, first["target.n"], _floats(table, "target.side"),
                                _floats(table, "target.radius"))
    mode = first["target.subset"]
    if mode == "all" or not reads("target.subset", first.to_dict()):
        return P
    T_cd_g = None if mode != "best" else poses(table["desired.pose"], "desired.pose",
                                               targets.DESIRED_POSE)
    index = subsets.choose(mode, first["target.subset_size"], P, seeds=seeds, cam=cam,
                           model=model, T_cd_g=T_cd_g)
    return subsets.take(P, index)


def _gain(table: pd.DataFrame, fallback: float) -> Array:
    """(B, 6): each row's gain, a number or one per velocity component; unset: `fallback`,
    the law's default."""
    cells = table["controller.gain"].to_numpy()
    if cells.dtype != object:  # a number per row
        return np.repeat(_floats(table, "controller.gain", fallback)[:, None], 6, axis=1)
    if _one_object(cells):
        return np.array(np.broadcast_to(_gain_of(cells[0], fallback), (len(cells), 6)))
    rows = _stacked(cells, 6)  # every cell six numbers (the notebook's per-episode gains)
    return rows.reshape(len(cells), 6) if rows is not None and rows.shape[1] == 1 else \
        np.array([_gain_of(g, fallback) for g in cells])


def _stacked(cells: NDArray, width: int) -> Array | None:
    """Object cells (B,) each an array or list of rows of `width` numbers, all of one shape, as
    one float array (B, n, width) in one conversion; None where they are not (an unset cell,
    a scalar, shapes that differ): the caller converts them one by one."""
    try:
        x = np.array(cells.tolist(), dtype=float)
    except (TypeError, ValueError):
        return None
    if x.ndim == 2 and x.shape[1] == width:
        return x[:, None, :]
    return x if x.ndim == 3 and x.shape[2] == width else None


def _gain_of(g: Any, fallback: float) -> Array:
    return np.broadcast_to(np.asarray(fallback if unset(g) else g, float), (6,))


def _record_every(record: Any) -> int:
    return {"none": 0, "full": 1}[record] if isinstance(record, str) else int(record)


def assemble(table: pd.DataFrame, seeds) -> Assembly:
    """The law, episodes and options of a batch of episodes of one structure (see the module
    docstring); seeds: each episode's random seed (B,)."""
    first = table.iloc[0]
    settings, B = first.to_dict(), len(table)
    ctype, choice = settings["controller.type"], settings.get("controller.law")
    seeds = np.broadcast_to(np.asarray(seeds, dtype=np.uint64), (B,)).copy()
    cam, model = cameras(table)
    P_g = target_points(table, seeds, cam, model)
    N = P_g.shape[1]
    T_w_g = poses(table["target.pose"], "target.pose")
    P_w = P_g @ np.swapaxes(T_w_g[:, :3, :3], -1, -2) + T_w_g[:, None, :3, 3]
    # each episode's own plane: a non-finite target ends only its own episode (NaN plane)
    first_P, again = distinct(P_g)  # one fit per distinct target
    planes = targets.planes_of(P_g[first_P])[again]
    plane_w = None if np.all(np.isnan(planes)) else targets.transform_plane(planes, T_w_g)

    # the goal: the desired camera pose in the world and the desired view of the target
    if not unset(first["desired.pstar"]):
        cells = table["desired.pstar"].to_numpy()
        one = _one_object(cells)  # one object: converted once (broadcast below)
        uv_star = None if one else _stacked(cells, 2)
        if uv_star is None:
            uv_star = np.stack([np.asarray(p, dtype=float) for p in (cells[:1] if one else cells)])
        uv_star = np.broadcast_to(uv_star, (B, N, 2)).copy()
        K = np.broadcast_to(cam.K, (B, 3, 3))
        first_s, again = distinct(P_w, uv_star, K)  # one solve per distinct problem
        T_c_w = solvepnp(P_w[first_s], uv_star[first_s], K[first_s])[again]
        T_w_goal, T_cd_g = se3.inv(T_c_w), T_c_w @ T_w_g
    else:
        T_cd_g = poses(table["desired.pose"], "desired.pose", targets.DESIRED_POSE)
        T_w_goal = T_w_g @ se3.inv(T_cd_g)
        uv_star = cam.project(P_w, pose=T_w_goal)[0]

    mode = depth_mode(first["controller.depth"])
    ep = Episodes(
        P_w=P_w, plane_w=plane_w, T0=poses(table["initial.pose"], "initial.pose"),
        cam=cam.batch(B), cam_model=model.batch(B),
        gain=_gain(table, default_gain(ctype, choice)),
        vmax=_floats(table, "controller.vmax"),
        eterm=_floats(table, "controller.eterm", default_eterm(ctype, choice)),
        niter=table["controller.niter"].to_numpy(dtype=np.int64),
        sigma=_floats(table, "noise.sigma"), seeds=seeds,
        cond_limit=_floats(table, "controller.cond_limit"),
        diverge_limit=_floats(table, "controller.diverge_limit"), uv_star=uv_star,
        T_w_goal=T_w_goal, T_w_g=T_w_g)
    ep.loop = sampled_loop(table)
    ep.goal = moving_goal(table)
    options = Options(motion=first["controller.motion"], fov=first["controller.fov"],
                      record_every=_record_every(first["record.history"]),
                      frames=int(first.get("record.frames") or 0))
    law_kind, kind = resolve(choice, ctype)
    if law_kind.frame is not None:  # the controlled frame is not the camera (`LawType.frame`)
        ep, P_g, T_cd_g = law_kind.frame(table, ep, P_g, T_cd_g, poses)
    law = build_law(law_kind, kind, table, settings, ep, P_g, T_cd_g, mode)
    if reads("robot.arm", settings) and (name := settings["robot.arm"] or NO_ARM) != NO_ARM:
        law = arm_law(law, name, table)
    return Assembly(law, ep, options, settings.get("loop.simulator") or "engine")


def arm_law(law: Any, name: str, table: pd.DataFrame) -> Any:
    """`law` with the arm `name` between it and the camera (`control.arm_law`), its
    parameters from the batch's settings."""
    arm = ARMS[name]
    p = arm_params(arm, list(table["robot.q0"]), poses(table["robot.flange"], "robot.flange",
                                                       "SE3()"),
                   _floats(table, "robot.damping", 0.0), list(table["robot.limits"]),
                   list(table["robot.speed_limits"]), _floats(table, "loop.period", 1.0))
    return with_arm(law, arm, p)


def sampled_loop(table: pd.DataFrame) -> LoopParams | None:
    """The episodes' sampled loop (`control.loop`), or None where every one's is ideal (the
    runner's batches are all one or the other: `config.structure`)."""
    from vsexp.run.batch import _cell_codes

    keys = ("loop.latency", "robot.tau", "robot.wn")
    if all(not _cell_codes(table[k]).any() for k in keys):  # one value each: one row to ask
        rows = [tuple(table[k].iloc[0] for k in keys)]
    else:
        rows = table[list(keys)].drop_duplicates().itertuples(index=False)
    if all(is_ideal(dict(zip(keys, row, strict=True))) for row in rows):
        return None
    return loop_params(table["loop.latency"].to_numpy(dtype=np.int64),
                       *(_floats(table, k) for k in ("loop.period", "robot.tau", "robot.wn",
                                                     "robot.zeta")))


def moving_goal(table: pd.DataFrame) -> GoalParams | None:
    """The episodes' goal motion and its feedforward (`control.goal_motion`), or None for a
    static goal (`goal.motion` is structural: a batch's goals all move or all stand)."""
    first = table.iloc[0]
    motion = first["goal.motion"]
    if motion == "static":
        return None

    def rows(key: str, width: int) -> Array:
        return np.array([np.zeros(width) if unset(c) else np.asarray(c, dtype=float)
                         for c in table[key]]).reshape(len(table), width)

    return goal_params(motion, len(table), twist=rows("goal.twist", 6),
                       amplitude=rows("goal.amplitude", 3), period=_floats(table, "goal.period"),
                       phase=rows("goal.phase", 3),
                       window=table["goal.window"].to_numpy(dtype=np.int64),
                       ff_gain=_floats(table, "controller.ff_gain"),
                       feedforward=first["controller.feedforward"])


def build_law(law_kind: LawType, kind: FeatureType | None, table: pd.DataFrame,
              settings: dict[str, Any], ep: Episodes, P_g: Array, T_cd_g: Array,
              mode: str) -> Any:
    """The law object of `law_kind` on the features of `kind` (None: a law without features)
    for the episodes `ep`, which gain the per-episode parameters of both types
    (`feature_params`, `law_params`), with the compiled steps registered for exactly that pair
    bound to it. The types need not be registered: `vsexp.testing` builds a user's own so.

    table, settings: the batch's settings and its first row's; P_g (B, N, 3), T_cd_g
    (B, 4, 4): the target in the goal's frame and the goal seen from the desired camera;
    mode: `controller.depth`'s mode."""
    features = goal_view = None
    if kind is not None:
        features = kind.build(settings, P_g.shape[1])
        goal_view = observe(ep, ep.T_w_goal, 0, noisy=False)[0]
        goal_view.uv = ep.uv_star  # the desired view is the desired image, given or projected
    setup = Setup(table, settings, ep, P_g, T_cd_g, kind, features, goal_view, mode)
    if kind is not None:
        ep.feature_params = kind.params(setup)
    ep.law_params = law_kind.params(setup)
    law = law_kind.build(setup)
    # the compiled steps registered for exactly this (law, feature) pair, or none
    law.compiled = law_kind.compiled_steps(None if kind is None else kind.name)
    return law
