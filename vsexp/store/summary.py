"""Summary tables of stored runs: how each setting of the swept parameters fared.

Used by `vsexp show` and the HTML page; plain pandas on the runs table, one row per combination
of the grouping columns, in the sweep's own order. Every column comes from one group-by, so a
row's numbers always belong to that row's group.
"""

from __future__ import annotations

import pandas as pd

from vsexp.common.metrics import STATUSES

# the path and smoothness metrics, each (column, metric, aggregate): shown where any episode of
# the table defines it (depth_err only with the depth estimator)
MOTION_COLUMNS = (("path_ratio_med", "path_ratio", "median"),
                  ("overshoot_med", "overshoot", "median"),
                  ("jitter_t_med", "vel_jitter_t", "median"),
                  ("jitter_r_med", "vel_jitter_r", "median"),
                  ("excursion_max", "max_excursion", "max"),
                  ("depth_err_med", "depth_err", "median"))


def group_columns(runs: pd.DataFrame, keys: list[str]) -> list[str]:
    """The columns of `keys` (swept over finite sets of values) that vary in `runs`."""
    return [c for c in keys if c in runs.columns and runs[c].nunique(dropna=False) > 1]


def summarize(runs: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Per group: episodes, the fraction of each status that occurs, median and p90 steps,
    median final errors, the largest retreat (m), the smallest depth (m), how many episodes had
    a feature leave the image, the median image path ratio, overshoot and velocity jitters,
    the largest feature excursion (px), the median depth-estimate error, and the episodes that
    failed with an error.

    A status column, named after the status, holds its fraction; there is one for each status
    present anywhere in `runs` (converged always). `n_left_image` counts the episodes in which a
    feature left the image (whatever their status). A motion column (`MOTION_COLUMNS`) is
    there only where some episode defines its metric. `by` empty gives one row for the table.
    """
    df = runs.copy()
    if "episode_index" in df.columns:  # groups in the sweep's own order, not as sorted text
        df = df.sort_values("episode_index", kind="stable")
    present = set(df["status"]) if "status" in df.columns else set()
    statuses = [s for s in STATUSES if s == "converged" or s in present]
    for s in statuses:
        df[f"_frac_{s}"] = (df["status"] == s).astype(float)
    df["_error"] = (df["status"] == "error").astype(int)
    df["_left"] = (df["first_left_image"] >= 0).astype(int) if "first_left_image" in df else 0
    keys = by if by else [pd.Series("all", index=df.index, name="episodes")]
    grouped = df.groupby(keys, sort=False, dropna=False)
    columns: dict[str, pd.Series] = {"n": grouped.size()}
    for s in statuses:
        columns[s] = grouped[f"_frac_{s}"].mean().round(3)
    columns["steps_med"] = grouped["steps"].median()
    columns["steps_p90"] = grouped["steps"].quantile(0.9)
    for name, col in (("err_px_med", "final_err_px"), ("pose_t_med", "pose_err_t"),
                      ("pose_r_med", "pose_err_r")):
        columns[name] = grouped[col].median()
    if "retreat" in df.columns:
        columns["retreat_max"] = grouped["retreat"].max()
    if "min_depth" in df.columns:
        columns["min_depth"] = grouped["min_depth"].min()
    columns["n_left_image"] = grouped["_left"].sum()
    for name, col, how in MOTION_COLUMNS:
        if col in df.columns and df[col].notna().any():
            columns[name] = getattr(grouped[col], how)()
    columns["errors"] = grouped["_error"].sum()
    return pd.DataFrame(columns).reset_index()
