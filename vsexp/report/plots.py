"""Drawing one `vsexp.config.plotspec.Plot` from any experiment's runs (and traces) as a figure.

Run kinds (line, band, bars, heatmap, scatter) aggregate the runs table; episode kinds (paths,
pose, velocity, condition, view3d) draw the chapter's panels (`vsexp.plot.draw`) for chosen
episodes. A figure holds one panel per (x, y) pair and facet value. A hue value keeps its colour
in every panel of the figure, and the legend sits outside the axes, so it hides no data.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.collections import PathCollection
from matplotlib.figure import Figure
from matplotlib.transforms import Bbox

from vsexp.common.errors import VsexpError
from vsexp.common.metrics import LOG_METRICS, STATUSES
from vsexp.config.plotspec import EPISODE_KINDS, Plot
from vsexp.plot import draw, episode
from vsexp.report.data import EpisodeId, Experiment
from vsexp.report.frame import (
    STATUS_COLORS,
    chosen_episodes,
    in_mm,
    is_numeric,
    label,
    order,
    select,
)
from vsexp.report.groups import Groups, groups
from vsexp.report.titles import TITLE_SIZE, wrap
from vsexp.report.titles import short_id as _short

PANEL_W, PANEL_H = 3.6, 2.9  # inches: readable at print size
PALETTE = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
           "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
EPISODE_TITLES = {"paths": "Image-plane feature paths", "pose": "Camera pose",
                  "velocity": "Camera velocity", "condition": "Jacobian condition number",
                  "view3d": "Camera path in 3-D",
                  "image_error": "Largest image-point error",
                  "frames": "The camera's view at the kept steps",
                  "frame_error": "The error image at the kept steps"}
MAX_HUES = 12  # more distinct values than this are coloured on a continuous scale
MAX_PANELS = 24  # a figure draws at most this many panels (facet values times panels)
MAX_HUE_VALUES = 20  # and at most this many colours (numbers beyond: a scatter's colour scale)
FRACTION_CMAP = "RdYlGn"  # a fraction from 0 (red) to 1 (green)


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
        return dict(STATUS_COLORS)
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


def _mark_unconverged(ax: Axes, g: pd.DataFrame, by: Groups, at: list[int], xs: np.ndarray,
                      med: np.ndarray, color: str) -> bool:
    """Hollow markers on the medians (len(at),) of the groups `at` of `by` (g's rows by x)
    whose episodes did not all converge, so that a diverged or singular episode's steps or
    error do not read as a good result; True if any."""
    if "status" not in g:
        return False
    failed = by.sum(~g["status"].eq("converged").to_numpy(dtype=bool, na_value=False))
    some = failed[at] > 0 if at else np.zeros(0, dtype=bool)
    if some.any():
        ax.scatter(xs[some], med[some], s=40, facecolors="white", edgecolors=color,
                   linewidths=1.4, zorder=3)
    return bool(some.any())


QUANTILES = (0.1, 0.5, 0.9)  # a band's lower edge, its line (the median) and its upper edge


def lines(ax: Axes, df: pd.DataFrame, frame: pd.DataFrame, x: str, y: str, hue: str | None,
          band: bool, fixed_length: bool = False) -> None:
    """Median of y per x value, one line per hue value; `band` shades the 10-90 % range.
    Medians over episodes that did not all converge are hollow, unless `fixed_length`: runs of
    a fixed number of steps (eterm = 0), which never converge by design."""
    pos, numeric = _positions(frame, x)
    cmap = colors(frame, hue)
    drawn, mixed = [], False
    for v, g in _groups(df, frame, hue):
        by = groups([g[x]])  # pandas' groupby(x) and its quantiles, in a few bytes a row
        number = by.lookup()
        keys = [k for k in pos if k in number]
        at = [number[k] for k in keys]
        xs = np.array([pos[k] for k in keys])
        q = by.quantiles(g[y].to_numpy(dtype=float, na_value=np.nan), QUANTILES)[at]
        color = cmap.get(v, "tab:blue")
        ax.plot(xs, q[:, 1], "-o", ms=3.5, color=color, label=None if v is None else text(v))
        if band:
            ax.fill_between(xs, q[:, 0], q[:, 2], color=color, alpha=0.18, lw=0)
        if not fixed_length:
            mixed |= _mark_unconverged(ax, g, by, at, xs, q[:, 1], color)
        drawn.append(q)
    if mixed:  # one legend entry says what the hollow markers mean
        ax.scatter([], [], s=40, facecolors="white", edgecolors="0.3", linewidths=1.4,
                   label=UNCONVERGED)
    _categories(ax, pos, numeric)
    ax.set_xlabel(label(x))
    ax.set_ylabel(_ylabel(label(y), "median, 10–90 %" if band else "median"))
    if drawn:
        _log_if_wide(ax, y, np.concatenate([d.ravel() for d in drawn]))


YLABEL_CHARS = 34
"""The most characters a y label takes on one line: a rotated label longer than its panel is
tall runs above it, into the figure's title."""


def _ylabel(name: str, statistic: str) -> str:
    """A y label naming the statistic drawn, on a line of its own where the whole would be
    longer than `YLABEL_CHARS`."""
    whole = f"{name} ({statistic})"
    return whole if len(whole) <= YLABEL_CHARS else f"{name}\n({statistic})"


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
        heights = []
        for i, (v, g) in enumerate(groups):
            med = g.groupby(x, sort=False)[y].median()
            h = np.array([med.get(k, np.nan) for k in values], dtype=float)
            ax.bar(at - 0.4 + width * (i + 0.5), h, width, color=cmap.get(v, "tab:blue"),
                   label=None if v is None else text(v))
            heights.append(h)
        ax.set_ylabel(_ylabel(label(y), "median"))
        if heights:  # medians over decades (a pose error of micrometres beside one of metres)
            _log_if_wide(ax, y, np.concatenate(heights))
    _ticks(ax, at, values)
    ax.set_xlabel(label(x))


def cell_value(df: pd.DataFrame, z: str) -> float:
    """A heatmap cell: the fraction of a status, or the median of a metric (NaN if empty)."""
    if df.empty:
        return float("nan")
    if z in STATUSES:
        return float((df["status"] == z).mean())
    return float(df[z].median())


def heatmap_grid(df: pd.DataFrame, frame: pd.DataFrame, x: str, y: str, z: str) -> np.ndarray:
    """The cells (len(y values), len(x values)) of z over x and y."""
    return np.array([[cell_value(df[(df[x] == a) & (df[y] == b)], z) for a in order(frame, x)]
                     for b in order(frame, y)])


def heatmap(ax: Axes, df: pd.DataFrame, frame: pd.DataFrame, x: str, y: str, z: str,
            scale: tuple[float, float] | None = None) -> None:
    """z over the grid of x (columns) and y (rows) values, each cell written in it; `scale`
    the colour range, shared by the facets of a figure (a fraction: 0 to 1)."""
    xs, ys = order(frame, x), order(frame, y)
    grid = heatmap_grid(df, frame, x, y, z)
    fraction = z in STATUSES
    lo, hi = (0.0, 1.0) if fraction else scale if scale is not None else (None, None)
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=lo, vmax=hi)
    _ticks(ax, range(len(xs)), xs)
    _ticks(ax, range(len(ys)), ys, axis="y")
    ax.set_xlabel(label(x))
    ax.set_ylabel(label(y))
    ax.grid(False)
    finite = grid[np.isfinite(grid)]
    mid = (lo + hi) / 2 if lo is not None and hi is not None else \
        (finite.min() + finite.max()) / 2 if len(finite) else 0
    size = 7 if len(xs) <= 6 else 6
    for (r, c), v in np.ndenumerate(grid):
        cell = ("–" if not np.isfinite(v) else "0" if abs(v) < 1e-9
                else f"{v:.0f}" if 10 <= abs(v) < 1e5 else f"{v:.2g}")  # 145, not 1.4e+02
        ax.text(c, r, cell, ha="center", va="center", fontsize=size,
                color="white" if np.isfinite(v) and v < mid else "black")
    ax.figure.colorbar(im, ax=ax, label=f"fraction {z}" if fraction else f"{label(z)} (median)")


def scatter(ax: Axes, df: pd.DataFrame, frame: pd.DataFrame, x: str, y: str,
            hue: str | None, scale: tuple[float, float] | None = None) -> Any:
    """One dot per episode; coloured by category, or on a colour scale `scale` (shared by every
    panel of the figure) for many numbers. A status as hue (`converged`) colours each distinct
    start, the (x, y) point, by the fraction of its episodes that ended so: no start's other
    settings hide it under one another's dot. Returns the colour-scale artist, if any."""
    sc = None
    if hue in STATUSES and hue != "status":
        def dots() -> tuple[np.ndarray, np.ndarray]:  # when the panel is drawn, then dropped
            return start_fractions(df, x, y, hue, shuffled=True)

        sc = ChunkedDots.scatter(ax, dots, (df[x].round(12), df[y].round(12)), s=12,
                                 alpha=0.75, cmap=FRACTION_CMAP, vmin=0, vmax=1, linewidths=0)
    elif hue is not None and is_numeric(frame, hue) and frame[hue].nunique() > MAX_HUES:
        lo, hi = scale if scale is not None else (None, None)
        sc = ax.scatter(df[x], df[y], c=df[hue], s=10, cmap="viridis", vmin=lo, vmax=hi)
    else:
        cmap = colors(frame, hue)
        for v, g in _groups(df, frame, hue):
            ax.scatter(g[x], g[y], s=10, alpha=0.6, color=cmap.get(v, "tab:blue"),
                       label=None if v is None else text(v))
    ax.set_xlabel(label(x))
    ax.set_ylabel(label(y))
    ax.locator_params(nbins=5)  # small angles' tick labels (-0.015) would run together
    return sc


def start_fractions(df: pd.DataFrame, x: str, y: str, status: str, shuffled: bool = False
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The distinct starts (x, y), rounded to 12 decimals, (g, 2), and the fraction of each
    one's episodes that ended `status` (g,): pandas' `groupby([x, y], sort=False).mean()` of
    the hits, its groups in the order of their first episode (`groups.groups`), or with
    `shuffled` in the order the domain draws them (a fixed permutation of that order, so no
    value is always drawn on top)."""
    by = groups([df[x].round(12), df[y].round(12)])
    fraction = by.mean(df["status"].eq(status).to_numpy(dtype=bool, na_value=False))
    keys = by.keys
    del by  # its row numbers, before the dots are made
    mix = np.random.default_rng(0).permutation(len(fraction)) if shuffled else slice(None)
    xy = np.empty((len(fraction), 2))
    for j, key in enumerate(keys):
        xy[:, j] = key[mix]
    return xy, fraction[mix]


class ChunkedDots(PathCollection):
    """A scatter's dots with their colour values, made when the figure is drawn and drawn
    `CHUNK` at a time in their order, then dropped: the same pixels as `Axes.scatter` of them
    all, which holds their offsets, masks and (n, 4) colours at once (some 100 bytes a dot:
    a gigabyte for 10^7 starts), and one panel's dots held at a time. Made by `scatter`."""

    CHUNK = 1 << 16
    _dots: Callable[[], tuple[np.ndarray, np.ndarray]]  # () -> (n, 2) dots, (n,) values
    _box: Bbox  # the dots' data limits

    @classmethod
    def scatter(cls, ax: Axes, dots: Callable[[], tuple[np.ndarray, np.ndarray]],
                where: tuple[Any, Any], **kw: Any) -> ChunkedDots:
        """`ax.scatter` of the dots `dots()` gives ((n, 2) positions, (n,) colour values, no
        NaN), with a norm that has vmin and vmax (no dot scales it); `where` (x, y): the
        columns the dots are the distinct pairs of (NaN, where either is, in none), which give
        the data limits without making the dots."""
        empty = np.zeros(0)
        made = ax.scatter(empty, empty, c=empty, **kw)
        made.__class__ = cls  # the same collection, its draw and data limits the dots'
        made._dots, made._box = dots, made._limits(*where, ax.transData)
        ax.relim()
        return made

    def _limits(self, x: Any, y: Any, transData: Any) -> Bbox:
        """The data limits of the points (x, y), as matplotlib's of a scatter of them."""
        box, kept = Bbox.null(), self._offsets
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        try:
            for start in range(0, len(x), self.CHUNK):
                self._offsets = np.column_stack([x[start:start + self.CHUNK],
                                                 y[start:start + self.CHUNK]])
                part = super().get_datalim(transData)
                if np.isfinite(part.get_points()).all():
                    box.update_from_data_xy(np.vstack([part.get_points(), [part.minpos]]),
                                            ignore=False)
        finally:
            self._offsets = kept
        return box

    def dots(self) -> tuple[np.ndarray, np.ndarray]:
        """The (n, 2) dots and their (n,) colour values, made anew (as `draw` makes them)."""
        return self._dots()

    def get_datalim(self, transData: Any) -> Bbox:
        if transData is self.axes.transData:
            return self._box.frozen()
        corners = (self.axes.transData - transData).transform(self._box.get_points())
        return Bbox(corners)

    def draw(self, renderer: Any) -> None:
        xy, values = self.dots()
        kept = self._offsets, self._A
        try:
            for start in range(0, len(xy), self.CHUNK):
                self._offsets = xy[start:start + self.CHUNK]
                self._A = np.ma.masked_invalid(values[start:start + self.CHUNK])
                super().draw(renderer)
        finally:
            self._offsets, self._A = kept


# --- episodes --------------------------------------------------------------------------------

def episode_view(exp: Experiment, ep: EpisodeId) -> episode.EpisodeView:
    """An episode's stored trace and settings as the chapter's panels draw them."""
    from vsexp.control.registry import LAWS, law_name

    tr = exp.trace(ep)
    t, xyz, rpy = exp.pose_series(ep, tr)
    kind = str(exp.value("controller.type", ep))
    law = law_name(exp.value("controller.law", ep), kind)
    return episode.EpisodeView(  # a law on the features is labelled by them (its error's unit)
        law=kind if LAWS[law].features else law, step=tr.step, uv=tr.uv, vel=tr.vel,
        enorm=tr.enorm, jcond=tr.jcond, z_true=tr.z_true, z_est=tr.z_est,
        moved=exp.moved(ep, tr), t=t, xyz=xyz, rpy=rpy, size=exp.image_size(ep),
        pstar=exp.pstar(ep), points=exp.target_points(ep), half_fov=exp.half_fov(ep))


def episode_panel(sub: Any, kind: str, exp: Experiment, ep: EpisodeId) -> list[Axes]:
    """Draw one chapter panel of an episode on a (sub)figure; return its axes."""
    try:
        return episode.panel(sub, kind, episode_view(exp, ep))
    except ValueError as e:
        raise VsexpError(f"{exp.name}: {e}") from None


# --- figures ---------------------------------------------------------------------------------

def _grid(n: int) -> tuple[int, int]:
    """(rows, columns) for n panels: up to three a row, four as two by two (no empty cells)."""
    cols = 2 if n == 4 else min(3, n)
    return math.ceil(n / cols), cols


def size_problem(plot: Plot, frame: pd.DataFrame, where: str = "where") -> tuple[str, str] | None:
    """(field, why) when the plot would draw more than `MAX_PANELS` panels or `MAX_HUE_VALUES`
    colours, else None: counted from the column's distinct values, before anything is drawn
    (3,000 facets of a random pose would take gigabytes). `where`: how the advice names the
    filter (the command's --where)."""
    def advice(c: str) -> str:
        what = "it" if is_numeric(frame, c) else "a number (a pose part such as " \
            "initial.pose.x, a metric)"
        return (f"choose some with {where} (\"{c}\" IN (...)), or bin the column: draw {what} "
                "on an axis or a scatter's colour scale, not a panel or colour per value")

    if plot.facet and plot.kind not in EPISODE_KINDS:
        n = frame[plot.facet].nunique(dropna=False)
        per = len(plot.panels()) * (len(plot.z) if plot.kind == "heatmap" else 1)
        if n * per > MAX_PANELS:
            return "facet", (f"{plot.facet!r} has {n} values, {n * per} panels; expected at "
                             f"most {MAX_PANELS}: " + advice(plot.facet))
    hue = plot.hue
    if hue and hue != "status" and hue not in STATUSES and hue in frame:
        n = frame[hue].nunique(dropna=False)
        scaled = plot.kind == "scatter" and is_numeric(frame, hue)
        if n > MAX_HUE_VALUES and not scaled:
            return "hue", (f"{hue!r} has {n} values; expected at most {MAX_HUE_VALUES} "
                           "colours: " + advice(hue))
    return None


def value_names(exp: Experiment | None) -> dict[str, dict[str, str]]:
    """The `[report.labels]` of an experiment: column -> {stored value: name}."""
    if exp is None:
        return {}
    from vsexp.config.plotspec import from_resolved

    report = from_resolved(exp.spec)
    return dict(report.labels or {}) if report is not None else {}


def named(frame: pd.DataFrame, names: dict[str, dict[str, str]]) -> pd.DataFrame:
    """`frame` with each labelled column's values replaced by their names (sweep order kept);
    a pose matches its name's pose numerically, so any spelling of it does."""
    out = frame
    for column, table in names.items():
        if column not in frame:
            continue
        lookup = {v: _name_of(v, table, column) for v in frame[column].drop_duplicates()}
        out = out.assign(**{column: frame[column].map(lookup)})
    return out


def _name_of(value: Any, table: dict[str, str], column: str) -> Any:
    if str(value) in table:
        return table[str(value)]
    from vsexp.config.plotspec import pose_keys

    if column in pose_keys() and isinstance(value, str):
        from vsexp.config.poses import parse_pose

        try:
            pose = parse_pose(value)
            for text_, name in table.items():
                if np.allclose(parse_pose(text_), pose, atol=1e-9):
                    return name
        except (VsexpError, ValueError):  # an unparsable text keeps its value
            return value
    return value


def pooled(plot: Plot, df: pd.DataFrame, exp: Experiment | None) -> list[str]:
    """The swept axes that vary among the plotted runs but that the plot neither draws (x, y),
    colours (hue) nor facets: its medians and fractions pool over them."""
    if exp is None:
        return []
    from vsexp.report.auto import axes

    drawn = {*plot.x, *plot.y, *plot.z, plot.hue, plot.facet}
    drawn |= {c.rpartition(".")[0] for c in drawn if c}  # a pose part draws its pose
    out = []
    for a in axes(df, exp.manifest):
        members = a.split(" & ")
        if not any(m in drawn or a in drawn for m in members) and df[a].nunique() > 1:
            out.append(a)
    return out


def fixed_length(df: pd.DataFrame, exp: Experiment | None) -> bool:
    """Whether every plotted run has eterm = 0: a fixed number of steps, never `converged`."""
    if "controller.eterm" in df:
        return bool((df["controller.eterm"] == 0).all())
    if exp is None:
        return False
    try:
        return float(exp.value("controller.eterm")) == 0.0
    except (VsexpError, TypeError, ValueError):
        return False


def full_title(plot: Plot, df: pd.DataFrame, exp: Experiment | None) -> str:
    """The plot's title, then what the plotted runs are: the `where` filter, pooled axes."""
    title = plot.title or default_title(plot)
    notes = []
    if plot.where:
        notes.append(f"where {' '.join(plot.where.split())}")
    if plot.kind in ("line", "band", "scatter"):  # a number axis cannot place an infinity
        for x in dict.fromkeys((*plot.x, *plot.y)):
            if x in df and is_numeric(df, x) and np.isinf(df[x].to_numpy(dtype=float)).any():
                n = int(np.isinf(df[x].to_numpy(dtype=float)).sum())
                notes.append(f"{x} = inf ({n} episodes) lies off this axis")
    over = pooled(plot, df, exp)
    if over and plot.kind == "scatter" and plot.hue in STATUSES and plot.hue != "status":
        notes.append(f"a start's fraction is over every {', '.join(over)}")
    elif over and plot.kind == "scatter":
        notes.append(f"dots of every {', '.join(over)} overlaid")
    elif over:
        notes.append(f"pooled over {', '.join(over)}")
    return title + ("\n(" + "; ".join(notes) + ")" if notes else "")


def _shared_scale(plot: Plot, df: pd.DataFrame, frame: pd.DataFrame, z: str | None,
                  facets: list[Any]) -> tuple[float, float] | None:
    """One colour range for every facet of a figure: a heatmap's z cells over all facets, or
    a scatter's numeric hue over all plotted runs."""
    if plot.kind == "heatmap" and z is not None and z not in STATUSES:
        x, y = plot.x[0], plot.y[0]
        cells = np.concatenate([heatmap_grid(df if f is None else df[df[plot.facet] == f],
                                             frame, x, y, z).ravel() for f in facets])
        cells = cells[np.isfinite(cells)]
        return (float(cells.min()), float(cells.max())) if len(cells) else None
    if plot.kind == "scatter" and plot.hue in df and is_numeric(df, plot.hue):
        v = df[plot.hue].to_numpy(dtype=float)
        v = v[np.isfinite(v)]
        return (float(v.min()), float(v.max())) if len(v) else None
    return None


def draw_plot(plot: Plot, frame: pd.DataFrame, exp: Experiment | None = None) -> Figure:
    """The figure of one plot over `frame` (a `frame.plot_frame`); episode kinds need `exp`."""
    problem = size_problem(plot, frame)
    if problem:
        raise VsexpError(f"plot {plot.name or plot.kind}: {problem[0]} {problem[1]}")
    df = select(frame, plot.where)
    if df.empty:
        raise VsexpError(f"plot {plot.name or plot.kind}: no episode satisfies {plot.where!r}")
    if plot.kind in ("frames", "frame_error"):  # the rendered frames the traces kept
        from vsexp.report.film import film_strip

        return film_strip(plot, df, exp)
    if plot.kind in EPISODE_KINDS:
        return _episodes_figure(plot, df, exp)
    names = value_names(exp)
    title = full_title(plot, df, exp)
    # the plotted runs decide the categories (none that `where` removed) and the colours
    frame = df = in_mm(named(df, names))
    facets = order(df, plot.facet) if plot.facet else [None]
    panels = [(x, y, z, f) for f in facets for (x, y) in plot.panels()
              for z in (plot.z if plot.kind == "heatmap" else (None,))]
    rows, cols = _grid(len(panels))
    wide = max(1.0, len(order(frame, plot.x[0])) / 6) if plot.kind == "heatmap" else 1.0
    fraction_dots = plot.kind == "scatter" and plot.hue in STATUSES and plot.hue != "status"
    legend = 0.7 if plot.hue or plot.y == ("status",) else 0  # a legend row below the panels
    colorbar = 0.9 if plot.kind == "scatter" and plot.hue not in (None, "status") else 0
    fig = draw.new_figure(PANEL_W * wide * cols + colorbar, PANEL_H * rows + 0.8 + legend)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    scales = {z: _shared_scale(plot, df, frame, z, facets) for z in (*plot.z, None)}
    flat = fixed_length(df, exp)
    colour_scale = None
    for ax, (x, y, z, f) in zip(axes, panels, strict=False):
        part = df if f is None else df[df[plot.facet] == f]
        if plot.kind in ("line", "band"):
            lines(ax, part, frame, x, y, plot.hue, plot.kind == "band", flat)
        elif plot.kind == "bars":
            bars(ax, part, frame, x, y, plot.hue)
        elif plot.kind == "heatmap":
            heatmap(ax, part, frame, x, y, z, scales.get(z))
        else:
            colour_scale = scatter(ax, part, frame, x, y, plot.hue, scales[None]) or colour_scale
        if f is not None:
            ax.set_title(f"{plot.facet} = {text(f)}")
    if plot.facet and plot.kind != "heatmap":  # facets compare on the same axes
        for pair in plot.panels():
            share_limits([[ax] for ax, (x, y, _, _) in zip(axes, panels, strict=False)
                          if (x, y) == pair])
    if colour_scale is not None:  # one scale for every panel, beside them all
        used = axes[: len(panels)]
        fig.colorbar(colour_scale, ax=list(used),
                     label=(f"fraction {plot.hue} per start" if fraction_dots
                            else label(plot.hue)))
    _legend(fig, axes[: len(panels)], plot)
    fig.suptitle(wrap(title, fig), fontsize=TITLE_SIZE)
    return fig


def _legend(fig: Figure, axes: Any, plot: Plot) -> None:
    """One legend for the figure (hue values agree across panels), below the panels: it never
    meets the title above them nor hides data."""
    seen: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    if seen:
        title = plot.hue if plot.kind != "bars" or plot.y != ("status",) else "status"
        per_row = max(1, int(fig.get_figwidth() * 72 / (7.5 * 0.6 * max(map(len, seen)) + 40)))
        fig.legend(list(seen.values()), list(seen), loc="outside lower center", title=title,
                   ncol=min(len(seen), per_row), frameon=False)


def default_title(plot: Plot) -> str:
    """A title naming what is plotted against what."""
    if plot.kind == "heatmap":
        return f"{', '.join(plot.z)} over {plot.x[0]} and {plot.y[0]}"
    if plot.kind in EPISODE_KINDS:
        return f"{EPISODE_TITLES[plot.kind]} of the chosen episodes"
    what = "status" if plot.y == ("status",) else ", ".join(plot.y)
    return f"{what} against {', '.join(dict.fromkeys(plot.x))}"


def _episodes_figure(plot: Plot, df: pd.DataFrame, exp: Experiment | None) -> Figure:
    """The chapter's panel of kind `plot.kind` for each chosen episode, on shared axes (the
    same limits in every panel, so the episodes compare at a glance); a panel whose law was
    singular from the start says so, as it has nothing to draw."""
    if exp is None:
        raise VsexpError(f"a {plot.kind} plot needs the experiment's traces")
    eps = chosen_episodes(df, None)
    rows, cols = _grid(len(eps))
    tall = 1.6 if plot.kind == "pose" else 1.2 if plot.kind in ("paths", "view3d") else 1.0
    one = 1.45 if len(eps) == 1 else 1.0  # a lone panel drawn larger, its legend fits
    fig = draw.new_figure(PANEL_W * cols * one, PANEL_H * tall * rows * one + 0.6)
    subs = np.atleast_1d(fig.subfigures(rows, cols, squeeze=False)).ravel()
    drawn = []
    for sub, ep in zip(subs, eps, strict=False):
        try:
            axes = episode.panel(sub, plot.kind, episode_view(exp, ep), zoom=plot.zoom)
        except ValueError as e:
            raise VsexpError(f"{exp.name}: {e}") from None
        run = exp.run(ep)
        if run["status"] == "singular" and int(run["steps"]) == 0:
            axes[0].text(0.5, 0.5, "singular at the start:\nthe law commands no motion",
                         transform=axes[0].transAxes, ha="center", va="center", fontsize=8,
                         bbox={"boxstyle": "round", "fc": "white", "ec": "0.6"}, zorder=6)
        sub.suptitle(_short(ep), fontsize=8)
        drawn.append(axes)
    if len(drawn) > 1 and not plot.zoom:
        share_limits(drawn)
    title = plot.title or default_title(plot)
    if plot.where:
        title += f"\n(where {' '.join(plot.where.split())})"
    fig.suptitle(wrap(title, fig), fontsize=TITLE_SIZE)
    return fig


def share_limits(panels: list[list[Axes]]) -> None:
    """Give the i-th axes of every panel one set of limits, the union of theirs (an inverted
    axis, v down in an image, stays inverted; a 3-D view shares z too)."""
    for group in zip(*panels, strict=True):
        for axis in ("x", "y", "z"):
            if axis == "z" and group[0].name != "3d":
                continue
            lims = [getattr(ax, f"get_{axis}lim")() for ax in group]
            lo = min(min(a, b) for a, b in lims)
            hi = max(max(a, b) for a, b in lims)
            for ax, (a, b) in zip(group, lims, strict=True):
                getattr(ax, f"set_{axis}lim")((hi, lo) if a > b else (lo, hi))


def episode_figure(exp: Experiment, ep: EpisodeId) -> Figure:
    """The chapter's panels for one episode: feature paths, velocity, camera pose, Jacobian
    condition (not for PBVS, which inverts no Jacobian), a 3-D view of the camera path and the
    error norm in the law's unit; three panels a row."""
    view = episode_view(exp, ep)
    kinds = episode.panels_of(view)
    rows = math.ceil(len(kinds) / 3)
    fig = draw.new_figure(3 * PANEL_W + 0.3, rows * PANEL_H * 1.5 + 0.8)
    subs = fig.subfigures(rows, 3, wspace=0.04, hspace=0.04).ravel()
    for sub, kind in zip(subs, kinds, strict=False):
        episode.panel(sub, kind, view)
        sub.suptitle(episode.TITLES[kind], fontsize=9)
    run = exp.run(ep)
    fig.suptitle(wrap(f"{exp.name}: {_short(ep, 200)} ({run['status']}, {int(run['steps'])} "
                      "steps)", fig))
    return fig
