"""Drawing one `vsexp.config.plotspec.Plot` from any experiment's runs (and traces) as a figure.

Run kinds (line, band, bars, heatmap, scatter) aggregate the runs table; episode kinds (paths,
pose, velocity, condition, view3d) draw the chapter's panels (`vsexp.plot.draw`) for chosen
episodes. A figure holds one panel per (x, y) pair and facet value. A hue value keeps its colour
in every panel of the figure, and the legend sits outside the axes, so it hides no data.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from vsexp.common.errors import VsexpError
from vsexp.common.metrics import LOG_METRICS, STATUSES
from vsexp.config.plotspec import EPISODE_KINDS, MAX_EPISODES, Plot
from vsexp.plot import draw
from vsexp.report.data import EpisodeId, Experiment
from vsexp.report.frame import STATUS_COLORS, is_numeric, label, order, select

PANEL_W, PANEL_H = 3.6, 2.9  # inches: readable at print size
PALETTE = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
           "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
EPISODE_TITLES = {"paths": "Image-plane feature paths", "pose": "Camera pose",
                  "velocity": "Camera velocity", "condition": "Jacobian condition number",
                  "view3d": "Camera path in 3-D"}
MAX_HUES = 12  # more distinct values than this are coloured on a continuous scale


def text(v: Any) -> str:
    """A value as a legend or tick label: floats short, the rest as written."""
    if isinstance(v, float | np.floating):
        return f"{v:.3g}"
    return str(v)


def colors(frame: pd.DataFrame, hue: str | None) -> dict[Any, str]:
    """One colour per value of `hue` over the whole frame, so every panel agrees."""
    if hue is None:
        return {}
    if hue == "status":
        return {s: STATUS_COLORS[s] for s in STATUSES}
    return {v: PALETTE[i % len(PALETTE)] for i, v in enumerate(order(frame, hue))}


def _groups(df: pd.DataFrame, frame: pd.DataFrame, hue: str | None) -> list[tuple[Any, Any]]:
    if hue is None:
        return [(None, df)]
    return [(v, df[df[hue] == v]) for v in order(frame, hue) if (df[hue] == v).any()]


def _positions(frame: pd.DataFrame, x: str) -> tuple[dict[Any, float], bool]:
    """x value -> plotted position: the number itself, or the index of a category."""
    values = order(frame, x)
    if is_numeric(frame, x):
        return {v: float(v) for v in values}, True
    return {v: float(i) for i, v in enumerate(values)}, False


def _ticks(ax: Axes, at: Any, values: list[Any], axis: str = "x") -> None:
    """Category tick labels; x labels turn 35 degrees when they would run into each other."""
    labels = [text(v) for v in values]
    if axis == "y":
        ax.set_yticks(list(at), labels)
        return
    crowded = len(labels) * max((len(s) for s in labels), default=0) > 30
    ax.set_xticks(list(at), labels, rotation=35 if crowded else 0,
                  ha="right" if crowded else "center", rotation_mode="anchor")


def _categories(ax: Axes, pos: dict[Any, float], numeric: bool) -> None:
    if not numeric:
        _ticks(ax, pos.values(), list(pos))


def _log_if_wide(ax: Axes, y: str, values: np.ndarray) -> None:
    v = values[np.isfinite(values)]
    if y in LOG_METRICS and len(v) and v.min() > 0 and v.max() / v.min() > 100:
        ax.set_yscale("log")


UNCONVERGED = "not all converged"


def _mark_unconverged(ax: Axes, g: pd.DataFrame, x: str, keys: list[Any], xs: np.ndarray,
                      med: np.ndarray, color: str) -> bool:
    """Hollow markers on the medians (len(keys),) whose episodes did not all converge, so that a
    diverged or singular episode's steps or error do not read as a good result; True if any."""
    if "status" not in g:
        return False
    done = g["status"].eq("converged").groupby(g[x], sort=False).mean()
    some = np.array([done.get(k, 1.0) < 1.0 for k in keys], dtype=bool)
    if some.any():
        ax.scatter(xs[some], med[some], s=40, facecolors="white", edgecolors=color,
                   linewidths=1.4, zorder=3)
    return bool(some.any())


def lines(ax: Axes, df: pd.DataFrame, frame: pd.DataFrame, x: str, y: str, hue: str | None,
          band: bool) -> None:
    """Median of y per x value, one line per hue value; `band` shades the 10-90 % range."""
    pos, numeric = _positions(frame, x)
    cmap = colors(frame, hue)
    drawn, mixed = [], False
    for v, g in _groups(df, frame, hue):
        stats = g.groupby(x, sort=False)[y].quantile([0.1, 0.5, 0.9]).unstack()
        keys = [k for k in pos if k in stats.index]
        xs = np.array([pos[k] for k in keys])
        q = stats.loc[keys].to_numpy(dtype=float)
        color = cmap.get(v, "tab:blue")
        ax.plot(xs, q[:, 1], "-o", ms=3.5, color=color, label=None if v is None else text(v))
        if band:
            ax.fill_between(xs, q[:, 0], q[:, 2], color=color, alpha=0.18, lw=0)
        mixed |= _mark_unconverged(ax, g, x, keys, xs, q[:, 1], color)
        drawn.append(q)
    if mixed:  # one legend entry says what the hollow markers mean
        ax.scatter([], [], s=40, facecolors="white", edgecolors="0.3", linewidths=1.4,
                   label=UNCONVERGED)
    _categories(ax, pos, numeric)
    ax.set_xlabel(label(x))
    ax.set_ylabel(label(y) + (" (median, 10–90 %)" if band else " (median)"))
    if drawn:
        _log_if_wide(ax, y, np.concatenate([d.ravel() for d in drawn]))


def bars(ax: Axes, df: pd.DataFrame, frame: pd.DataFrame, x: str, y: str,
         hue: str | None) -> None:
    """y = "status": the fraction of each status per x value, stacked; else median bars of y,
    side by side per hue value."""
    values = order(frame, x)
    at = np.arange(len(values), dtype=float)
    ax.set_axisbelow(True)  # the grid behind the bars, not across them
    if y == "status":
        present = [s for s in STATUSES if (frame["status"] == s).any()]
        bottom = np.zeros(len(values))
        for s in present:
            frac = np.array([(df.loc[df[x] == v, "status"] == s).mean()
                             if (df[x] == v).any() else 0.0 for v in values])
            ax.bar(at, frac, 0.7, bottom=bottom, color=STATUS_COLORS[s], label=s)
            bottom += frac
        ax.set_ylim(0, 1.0)
        ax.set_ylabel(label("status"))
    else:
        cmap = colors(frame, hue)
        groups = _groups(df, frame, hue)
        width = 0.8 / max(1, len(groups))
        for i, (v, g) in enumerate(groups):
            med = g.groupby(x, sort=False)[y].median()
            h = np.array([med.get(k, np.nan) for k in values], dtype=float)
            ax.bar(at - 0.4 + width * (i + 0.5), h, width, color=cmap.get(v, "tab:blue"),
                   label=None if v is None else text(v))
        ax.set_ylabel(label(y) + " (median)")
    _ticks(ax, at, values)
    ax.set_xlabel(label(x))


def cell_value(df: pd.DataFrame, z: str) -> float:
    """A heatmap cell: the fraction of a status, or the median of a metric (NaN if empty)."""
    if df.empty:
        return float("nan")
    if z in STATUSES:
        return float((df["status"] == z).mean())
    return float(df[z].median())


def heatmap(ax: Axes, df: pd.DataFrame, frame: pd.DataFrame, x: str, y: str, z: str) -> None:
    """z over the grid of x (columns) and y (rows) values, each cell written in it."""
    xs, ys = order(frame, x), order(frame, y)
    grid = np.array([[cell_value(df[(df[x] == a) & (df[y] == b)], z) for a in xs] for b in ys])
    fraction = z in STATUSES
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis",
                   vmin=0 if fraction else None, vmax=1 if fraction else None)
    _ticks(ax, range(len(xs)), xs)
    _ticks(ax, range(len(ys)), ys, axis="y")
    ax.set_xlabel(label(x))
    ax.set_ylabel(label(y))
    ax.grid(False)
    finite = grid[np.isfinite(grid)]
    mid = (finite.min() + finite.max()) / 2 if len(finite) else 0
    size = 7 if len(xs) <= 6 else 6
    for (r, c), v in np.ndenumerate(grid):
        cell = ("–" if not np.isfinite(v) else "0" if abs(v) < 1e-9
                else f"{v:.0f}" if 10 <= abs(v) < 1e5 else f"{v:.2g}")  # 145, not 1.4e+02
        ax.text(c, r, cell, ha="center", va="center", fontsize=size,
                color="white" if np.isfinite(v) and v < mid else "black")
    ax.figure.colorbar(im, ax=ax, label=f"fraction {z}" if fraction else f"{label(z)} (median)")


def scatter(ax: Axes, df: pd.DataFrame, frame: pd.DataFrame, x: str, y: str,
            hue: str | None) -> None:
    """One dot per episode; coloured by category, or on a colour scale for many numbers."""
    if hue is not None and is_numeric(frame, hue) and frame[hue].nunique() > MAX_HUES:
        sc = ax.scatter(df[x], df[y], c=df[hue], s=10, cmap="viridis")
        ax.figure.colorbar(sc, ax=ax, label=label(hue))
    else:
        cmap = colors(frame, hue)
        for v, g in _groups(df, frame, hue):
            ax.scatter(g[x], g[y], s=10, color=cmap.get(v, "tab:blue"),
                       label=None if v is None else text(v))
    ax.set_xlabel(label(x))
    ax.set_ylabel(label(y))


# --- episodes --------------------------------------------------------------------------------

def episode_panel(sub: Any, kind: str, exp: Experiment, ep: EpisodeId) -> list[Axes]:
    """Draw one chapter panel of an episode on a (sub)figure; return its axes."""
    tr = exp.trace(ep)
    moved = exp.moved(ep, tr)
    if kind == "paths":
        ax = sub.add_subplot()
        w, h = exp.image_size(ep)
        pstar = exp.pstar(ep)
        draw.image_plane(ax, w, h, extent=np.vstack([tr.uv.reshape(-1, 2), pstar]))
        draw.feature_paths(ax, tr.uv, pstar)
        draw.image_legend(ax)
        return [ax]
    if kind == "velocity":
        ax = sub.add_subplot()
        draw.velocity(ax, tr.step[moved], tr.vel[moved])
        return [ax]
    if kind == "condition":
        ax = sub.add_subplot()
        draw.condition(ax, tr.step, tr.jcond)
        return [ax]
    t, xyz, rpy = exp.pose_series(ep, tr)
    if kind == "pose":
        a, b = sub.subplots(2, 1, sharex=True)
        draw.camera_pose(a, b, t, xyz, rpy)
        return [a, b]
    if kind == "view3d":
        ax = sub.add_subplot(projection="3d")
        draw.world_view(ax, exp.target_points(ep), xyz, rpy, len(t) - 1, exp.half_fov(ep))
        return [ax]
    if kind == "error":
        ax = sub.add_subplot()
        ax.plot(tr.step, tr.enorm, color="tab:blue", label="feature error norm")
        ax.set_xlabel(draw.STEP_LABEL)
        ax.set_ylabel("feature error norm (law units)")
        if np.nanmin(tr.enorm) > 0:
            ax.set_yscale("log")
        return [ax]
    raise VsexpError(f"unknown episode panel {kind!r}")


def chosen_episodes(frame: pd.DataFrame, where: str | None, cap: int = MAX_EPISODES) -> list[str]:
    """The ids of the first `cap` episodes (in sweep order) that satisfy `where`."""
    ids = select(frame, where)["episode_id"].tolist()
    if not ids:
        raise VsexpError(f"no episode satisfies {where!r}" if where else "no episodes stored")
    return ids[:cap]


def _short(ep: str, n: int = 44) -> str:
    """An episode id as a panel title: the last part of each key, wrapped onto lines of n."""
    import textwrap

    items = []
    for item in ep.split(","):
        key, eq, value = item.partition("=")
        items.append(f"{key.rsplit('.', 1)[-1]}={value}" if eq else item)
    return "\n".join(textwrap.wrap(", ".join(items), n, break_on_hyphens=False)[:3])


# --- figures ---------------------------------------------------------------------------------

def _grid(n: int) -> tuple[int, int]:
    """(rows, columns) for n panels: up to three a row, four as two by two (no empty cells)."""
    cols = 2 if n == 4 else min(3, n)
    return math.ceil(n / cols), cols


def draw_plot(plot: Plot, frame: pd.DataFrame, exp: Experiment | None = None) -> Figure:
    """The figure of one plot over `frame` (a `frame.plot_frame`); episode kinds need `exp`."""
    df = select(frame, plot.where)
    if df.empty:
        raise VsexpError(f"plot {plot.name or plot.kind}: no episode satisfies {plot.where!r}")
    if plot.kind in EPISODE_KINDS:
        return _episodes_figure(plot, df, exp)
    facets = order(frame, plot.facet) if plot.facet else [None]
    panels = [(x, y, z, f) for f in facets for (x, y) in plot.panels()
              for z in (plot.z if plot.kind == "heatmap" else (None,))]
    rows, cols = _grid(len(panels))
    wide = max(1.0, len(order(frame, plot.x[0])) / 6) if plot.kind == "heatmap" else 1.0
    fig = draw.new_figure(PANEL_W * wide * cols + (1.3 if plot.hue or plot.y == ("status",) else 0),
                          PANEL_H * rows + 0.5)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    for ax, (x, y, z, f) in zip(axes, panels, strict=False):
        part = df if f is None else df[df[plot.facet] == f]
        if plot.kind in ("line", "band"):
            lines(ax, part, frame, x, y, plot.hue, plot.kind == "band")
        elif plot.kind == "bars":
            bars(ax, part, frame, x, y, plot.hue)
        elif plot.kind == "heatmap":
            heatmap(ax, part, frame, x, y, z)
        else:
            scatter(ax, part, frame, x, y, plot.hue)
        if f is not None:
            ax.set_title(f"{plot.facet} = {text(f)}")
    _legend(fig, axes[: len(panels)], plot)
    fig.suptitle(plot.title or default_title(plot))
    return fig


def _legend(fig: Figure, axes: Any, plot: Plot) -> None:
    """One legend for the figure, outside the panels on the right (hue values agree)."""
    seen: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    if seen:
        title = plot.hue if plot.kind != "bars" or plot.y != ("status",) else "status"
        fig.legend(list(seen.values()), list(seen), loc="outside right upper", title=title,
                   frameon=False)


def default_title(plot: Plot) -> str:
    """A title naming what is plotted against what."""
    if plot.kind == "heatmap":
        return f"{', '.join(plot.z)} over {plot.x[0]} and {plot.y[0]}"
    if plot.kind in EPISODE_KINDS:
        return f"{EPISODE_TITLES[plot.kind]} of the chosen episodes"
    what = "status" if plot.y == ("status",) else ", ".join(plot.y)
    return f"{what} against {', '.join(dict.fromkeys(plot.x))}"


def _episodes_figure(plot: Plot, df: pd.DataFrame, exp: Experiment | None) -> Figure:
    if exp is None:
        raise VsexpError(f"a {plot.kind} plot needs the experiment's traces")
    eps = chosen_episodes(df, None)
    rows, cols = _grid(len(eps))
    tall = 1.6 if plot.kind == "pose" else 1.2 if plot.kind in ("paths", "view3d") else 1.0
    fig = draw.new_figure(PANEL_W * cols, PANEL_H * tall * rows + 0.4)
    subs = np.atleast_1d(fig.subfigures(rows, cols, squeeze=False)).ravel()
    for sub, ep in zip(subs, eps, strict=False):
        episode_panel(sub, plot.kind, exp, ep)
        sub.suptitle(_short(ep), fontsize=8)
    fig.suptitle(plot.title or default_title(plot))
    return fig


EPISODE_PANELS = ("paths", "velocity", "pose", "condition", "view3d", "error")


def episode_figure(exp: Experiment, ep: EpisodeId) -> Figure:
    """The chapter's panels for one episode: feature paths, velocity, camera pose, Jacobian
    condition, a 3-D view of the camera path and the feature error norm."""
    fig = draw.new_figure(3 * PANEL_W, 2 * PANEL_H * 1.35)
    subs = fig.subfigures(2, 3).ravel()
    for sub, kind in zip(subs, EPISODE_PANELS, strict=True):
        episode_panel(sub, kind, exp, ep)
    status = exp.run(ep)["status"]
    fig.suptitle(f"{exp.name}: {_short(ep, 120)} ({status}, {int(exp.run(ep)['steps'])} steps)")
    return fig
