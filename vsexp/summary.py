"""Summary tables of stored runs: how each setting of the swept parameters fared.

Used by `vsexp show`; plain pandas on the runs table, one row per combination of the grouping
columns.
"""

from __future__ import annotations

import pandas as pd


def group_columns(runs: pd.DataFrame, keys: list[str]) -> list[str]:
    """The columns of `keys` (swept over finite sets of values) that vary in `runs`."""
    return [c for c in keys if c in runs.columns and runs[c].nunique(dropna=False) > 1]


def summarize(runs: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Per group: episodes, converged fraction, median and p90 steps, median final errors, errors.

    `by` empty gives one row for the whole table.
    """
    df = runs.copy()
    if "episode_index" in df.columns:  # groups in the sweep's own order, not as sorted text
        df = df.sort_values("episode_index", kind="stable")
    df["_converged"] = (df["status"] == "converged").astype(float)
    df["_error"] = (df["status"] == "error").astype(int)
    keys = by if by else [pd.Series("all", index=df.index, name="episodes")]
    grouped = df.groupby(keys, sort=False, dropna=False)
    out = pd.DataFrame({
        "n": grouped.size(),
        "converged": grouped["_converged"].mean().round(3),
        "steps_med": grouped["steps"].median(),
        "steps_p90": grouped["steps"].quantile(0.9),
        "err_px_med": grouped["final_err_px"].median(),
        "pose_t_med": grouped["pose_err_t"].median(),
        "pose_r_med": grouped["pose_err_r"].median(),
        "errors": grouped["_error"].sum(),
    })
    return out.reset_index()
