"""From resolved parameter dicts to one engine batch, and back to tables.

`run_chunk` is what a worker process runs: the runner hands it episodes (each a full dict of
`vsexp.params` keys) and their seeds; it builds per-episode arrays, runs the engine once per
distinct structure (depth mode, feature layout), and returns one summary row per episode, in
input order, plus the recorded history in long form.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from vsexp import subsets, targets
from vsexp.camera import CentralCamera
from vsexp.metrics import INT_METRICS, RUN_COLUMNS
from vsexp.params import DEFAULT_ETERM, DEFAULT_GAIN, defaults
from vsexp.poses import parse_poses
from vsexp.servo import build, history_frame


@dataclass
class ChunkResult:
    """runs: one row per episode (input order); traces: the history, `episode` = input position."""

    runs: pd.DataFrame
    traces: pd.DataFrame


def _column(eps: list[dict], key: str, fallback: Any = None) -> np.ndarray:
    return np.array([fallback if e[key] is None else e[key] for e in eps], dtype=float)


def _structure(e: dict) -> tuple:
    d = e["controller.depth"]
    mode = d if isinstance(d, str) else "constant"
    return (e["controller.type"], e["target.type"], e["target.n"], e["target.subset"],
            e["target.subset_size"], mode, e["controller.jacobian"],
            e["controller.motion"], e["controller.fov"], str(e["record.history"]),
            e["desired.pstar"] is None,
            *(e[k] for k in ("photometric.grid", "photometric.region", "photometric.sigma",
                             "photometric.texture")))


def _cameras(eps: list[dict]) -> tuple[CentralCamera, CentralCamera]:
    f = _column(eps, "camera.f")
    rho = _column(eps, "camera.rho")
    w, h = _column(eps, "camera.width"), _column(eps, "camera.height")
    u0, v0 = _column(eps, "camera.u0", np.nan), _column(eps, "camera.v0", np.nan)
    u0, v0 = np.where(np.isnan(u0), w / 2, u0), np.where(np.isnan(v0), h / 2, v0)
    cam = CentralCamera(f, rho, (w, h), (u0, v0))
    mf, mu, mv = (_column(eps, k, np.nan) for k in ("model.f", "model.u0", "model.v0"))
    model = CentralCamera(np.where(np.isnan(mf), f, mf), rho, (w, h),
                          (np.where(np.isnan(mu), u0, mu), np.where(np.isnan(mv), v0, mv)))
    return cam, model


def _target_points(eps: list[dict], seeds: np.ndarray, cam: CentralCamera,
                   model: CentralCamera) -> np.ndarray:
    """The target points the controller uses, in the goal frame, (B, N, 3): the target's, or
    the `target.subset` of them (`vsexp.subsets`)."""
    e0 = eps[0]
    kind, n = e0["target.type"], e0["target.n"]
    if kind == "grid":
        P = targets.mkgrid(n, 1.0)[None] * _column(eps, "target.side")[:, None, None]
    elif kind == "circle":
        P = targets.circle([0, 0, 0], 1.0, n)[None] * _column(eps, "target.radius")[:, None, None]
    else:
        P = np.broadcast_to(np.asarray(e0["target.points"], float),
                            (len(eps), len(e0["target.points"]), 3)).copy()
    return subsets.of_episodes(eps, P, seeds, cam, model)


def _depth(eps: list[dict], n_points: int):
    d = eps[0]["controller.depth"]
    if isinstance(d, str):
        return d
    return np.array([np.broadcast_to(np.asarray(e["controller.depth"], float), (n_points,))
                     for e in eps])


def _gain(eps: list[dict], law: str) -> np.ndarray:
    g = [DEFAULT_GAIN[law] if e["controller.gain"] is None else e["controller.gain"] for e in eps]
    return np.array([np.broadcast_to(np.asarray(x, float), (6,)) for x in g])


def _photometric(eps: list[dict]) -> dict | None:
    """The photometric feature's settings: all structural, so one batch shares them."""
    e0 = eps[0]
    if e0["controller.type"] != "ibvs_photometric":
        return None
    return {"n": e0["photometric.grid"], "region": e0["photometric.region"],
            "sigma": e0["photometric.sigma"], "texture": e0["photometric.texture"]}


def _run_structure(eps: list[dict], seeds: np.ndarray) -> tuple[pd.DataFrame, pd.DataFrame]:
    e0 = eps[0]
    law = e0["controller.type"]
    cam, model = _cameras(eps)
    P_g = _target_points(eps, seeds, cam, model)
    eterm = np.array([DEFAULT_ETERM[law] if e["controller.eterm"] is None else
                      e["controller.eterm"] for e in eps], dtype=float)
    posef = None
    if e0["desired.pstar"] is None:
        posef = parse_poses(["SE3(0,0,1)" if e["desired.pose"] is None else e["desired.pose"]
                             for e in eps], key="desired.pose")
    history = e0["record.history"]
    servo = build(
        law, cam, P_g, parse_poses([e["initial.pose"] for e in eps], key="initial.pose"),
        target_pose=parse_poses([e["target.pose"] for e in eps], key="target.pose"), posef=posef,
        pstar=e0["desired.pstar"], gain=_gain(eps, law), depth=_depth(eps, P_g.shape[1]),
        depth0=_column(eps, "controller.depth0"), eterm=eterm,
        niter=np.array([e["controller.niter"] for e in eps]),
        jacobian=e0["controller.jacobian"], vmax=_column(eps, "controller.vmax"),
        motion=e0["controller.motion"], fov=e0["controller.fov"], noise=_column(eps, "noise.sigma"),
        model=model, seed=seeds, record=history, cond_limit=_column(eps, "controller.cond_limit"),
        diverge_limit=_column(eps, "controller.diverge_limit"), photometric=_photometric(eps))
    servo.batched = True
    result = servo.run()
    return result.summary, history_frame(result.engine.history)


def run_chunk(episodes: pd.DataFrame | list[dict[str, Any]],
              seeds: Sequence[int]) -> ChunkResult:
    """Simulate a chunk of episodes; see the module docstring."""
    if isinstance(episodes, pd.DataFrame):  # the runner's columns (poses as 4x4 matrices)
        episodes = episodes.to_dict("records")
    full = [{**defaults(), **e} for e in episodes]
    seeds = np.asarray(seeds, dtype=np.uint64)
    groups: dict[tuple, list[int]] = {}
    for i, e in enumerate(full):
        groups.setdefault(_structure(e), []).append(i)
    runs, order, traces = [], [], []
    for members in groups.values():
        r, t = _run_structure([full[i] for i in members], seeds[members])
        runs.append(r[list(RUN_COLUMNS)].reset_index(drop=True))
        order.extend(members)
        if len(t):
            t["episode"] = np.asarray(members)[t["episode"].to_numpy()]
            traces.append(t)
    # back to input order: row j of the concatenation is episode order[j]
    runs_df = pd.concat(runs, ignore_index=True).iloc[np.argsort(order, kind="stable")]
    runs_df = runs_df.reset_index(drop=True)
    for name in INT_METRICS:
        runs_df[name] = runs_df[name].astype(np.int64)
    if traces:
        traces_df = pd.concat(traces).sort_values(["episode", "step"], kind="stable")
    else:
        traces_df = history_frame({})
    return ChunkResult(runs_df, traces_df.reset_index(drop=True))
