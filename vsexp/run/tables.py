"""The result tables of an engine run: one summary row per episode, and the recorded history
in long form (one row per episode and recorded step), as pandas for the notebook API
(`run.servo.Result`) and as Arrow columns for a worker's stored traces (`run.batch`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
import pyarrow as pa
from numpy.typing import NDArray

from vsexp.common.metrics import NAMES
from vsexp.geometry import se3

if TYPE_CHECKING:
    from vsexp.control.engine import EngineResult


def summary_frame(e: EngineResult) -> pd.DataFrame:
    """One row per episode: the status, every metric of `common.metrics`, in order, and the
    goal columns (`metrics.GOAL`)."""
    from vsexp.run.assembly import distinct

    first, again = distinct(e.goal_pose)  # each distinct goal converted once (mostly one)
    goal = se3.to_xyzrpy(e.goal_pose[first])[again]
    return pd.DataFrame({"status": e.status_names, **{n: e.metrics[n] for n in NAMES},
                         **{f"goal_{p}": goal[:, i] for i, p in enumerate(POSE_COLUMNS)},
                         "star_u": list(e.uv_star[..., 0]),
                         "star_v": list(e.uv_star[..., 1])})


POSE_COLUMNS = ("x", "y", "z", "roll", "pitch", "yaw")
ESTIMATE_COLUMNS = tuple(f"est_{c}" for c in POSE_COLUMNS)
_HISTORY_COLUMNS = ("episode", "step", "enorm", "jcond", "vx", "vy", "vz", "wx", "wy", "wz",
                    *POSE_COLUMNS, *ESTIMATE_COLUMNS, "u", "v", "z_true", "z_est", "s", "frame",
                    "frame_goal")
"""The history's columns, in order (`history_frame`, `history_table`)."""


def history_frame(h: dict[str, NDArray]) -> pd.DataFrame:
    """Long-form table of a history: scalars as columns, per-point values as lists.

    x … yaw are the camera pose after the step's motion (world-from-camera, `se3.to_xyzrpy`);
    est_x … est_yaw, PBVS only (NaN otherwise), are the camera pose that the step's estimate of
    the goal's pose implies after the same motion, T_w_g · (ᶜT̂_G)⁻¹ · D: in one row,
    est_x − x … is the pose estimation error of that step.
    """
    if not h:
        return pd.DataFrame({c: [] for c in _HISTORY_COLUMNS})
    xyzrpy = se3.to_xyzrpy(h["pose"])
    data = {"episode": h["episode"], "step": h["step"], "enorm": h["enorm"],
            "jcond": h["jcond"]}
    for i, name in enumerate(["vx", "vy", "vz", "wx", "wy", "wz"]):
        data[name] = h["vel"][:, i]
    estimate = se3.to_xyzrpy(h["pose_est"])
    for i, name in enumerate(POSE_COLUMNS):
        data[name] = xyzrpy[:, i]
    for i, name in enumerate(ESTIMATE_COLUMNS):
        data[name] = estimate[:, i]
    data["u"] = list(h["uv"][..., 0])
    data["v"] = list(h["uv"][..., 1])
    for name in ("z_true", "z_est", "s"):
        data[name] = list(h[name])
    for name in ("frame", "frame_goal"):
        data[name] = h[name] if name in h else np.full(len(h["step"]), None, dtype=object)
    return pd.DataFrame(data)



def history_table(h: dict[str, np.ndarray]) -> pa.Table:
    """An engine history (`EngineResult.history`, long form) as the columns of
    `history_frame`, built as Arrow arrays: a list column is one values buffer and its
    offsets, not an object per row (a long history's rows would cost more than its values).
    Consumes h: each of its arrays is released once converted, so the two are never whole at
    once."""
    names = _HISTORY_COLUMNS
    if not h:
        return pa.table({n: pa.array([], pa.list_(pa.float64()) if n in _LISTS else
                                     pa.binary() if n in ("frame", "frame_goal") else
                                     pa.int64() if n in ("episode", "step") else pa.float64())
                         for n in names})
    # NaN (a value that does not exist: jcond of PBVS, z_est without an estimate) is null, as
    # `pa.Table.from_pandas` stores it, in the lists' values too
    def scalars(x: np.ndarray) -> pa.Array:
        return pa.array(np.ascontiguousarray(x), from_pandas=True)

    out = {n: scalars(h.pop(n).astype(np.int64)) for n in ("episode", "step")}
    out.update({n: scalars(h.pop(n)) for n in ("enorm", "jcond")})
    vel = h.pop("vel")
    out.update({n: scalars(vel[:, i]) for i, n in enumerate(["vx", "vy", "vz", "wx", "wy", "wz"])})
    for key, columns in (("pose", POSE_COLUMNS), ("pose_est", ESTIMATE_COLUMNS)):
        xyzrpy = se3.to_xyzrpy(h.pop(key))
        out.update({n: scalars(xyzrpy[:, i]) for i, n in enumerate(columns)})
    uv = h.pop("uv")
    out.update(u=_list_array(uv[..., 0]), v=_list_array(uv[..., 1]))
    del uv
    out.update({n: _list_array(h.pop(n)) for n in ("z_true", "z_est", "s")})
    # the kept frames and desired images (`control.frames`): PNG bytes, null where none
    for name in ("frame", "frame_goal"):
        x = h.pop(name, None)
        out[name] = pa.nulls(len(out["step"]), pa.binary()) if x is None else \
            pa.array(list(x), pa.binary())
    return pa.Table.from_arrays([out[n] for n in names], names=list(names))


_LISTS = ("u", "v", "z_true", "z_est", "s")


def _list_array(x: np.ndarray) -> pa.Array:
    """Rows of x (R, m) as an Arrow list<double> column of R lists of m values (NaN null)."""
    rows, m = x.shape[0], int(np.prod(x.shape[1:], dtype=np.int64))
    offsets = pa.array(np.arange(rows + 1, dtype=np.int64) * m, pa.int64())
    values = pa.array(np.ascontiguousarray(x, dtype=np.float64).reshape(-1), from_pandas=True)
    return pa.LargeListArray.from_arrays(offsets, values).cast(pa.list_(pa.float64()))
