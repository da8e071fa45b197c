"""The chapter's figures read at print size: coinciding traces apart, the depth estimator's first
steps visible, 3-D views large with z up, and legends whose colours are the lines' own.

Runs the five chapter experiments these figures need through the CLI (one episode each) and
inspects the matplotlib artists each generator returns.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner
from matplotlib.colors import to_rgba

from vsexp.cli import main
from vsexp.report import REGISTRY, data

CHAPTER = Path(__file__).resolve().parent.parent / "experiments" / "chapter"
FILES = {"ch15_pbvs": "pbvs", "ch15_ibvs": "ibvs", "ch15_ibvs_depthest": "ibvs_depthest",
         "ch15_ibvs_rotation": "ibvs_rotation", "ch15_ibvs_lines": "ibvs_lines",
         "ch15_ibvs_ellipse": "ibvs_ellipse"}


@pytest.fixture(scope="module")
def loaded(tmp_path_factory) -> dict[str, data.Experiment]:
    root = tmp_path_factory.mktemp("chapter")
    for stem in FILES.values():
        r = CliRunner().invoke(main, ["run", str(CHAPTER / f"{stem}.toml"), "--results",
                                      str(root), "--workers", "1", "--quiet"],
                               catch_exceptions=False)
        assert r.exit_code == 0, r.output
    return {name: data.load(name, root) for name in FILES}


def _draw(name: str, loaded):
    spec = REGISTRY[name]
    return spec.draw(*(loaded[n] for n in spec.needs))


def _pose_axes(fig):
    return [ax for ax in fig.get_axes() if ax.get_ylabel() in ("position (m)",
                                                               "orientation (rad)")]


@pytest.mark.parametrize(("figure", "panels"), [("fig15_5", 2), ("fig15_8", 2),
                                                ("fig15_13", 4)])
def test_coinciding_pose_traces_have_distinct_styles(loaded, figure, panels):
    """x and y of the camera (and roll and pitch) coincide in 15.5(c), 15.8(c), 15.13(b, d):
    in style and width each line differs from the others, the widest drawn first, so one
    hidden under another still shows at its edges; the legend shows the same styles."""
    axes = _pose_axes(_draw(figure, loaded))
    assert len(axes) == panels
    for ax in axes:
        lines = [ln for ln in ax.lines if len(ln.get_xdata())]
        assert len(lines) == 3
        looks = [(ln.get_linestyle(), ln.get_linewidth()) for ln in lines]
        assert len(set(looks)) == 3 and len({s for s, _ in looks}) == 3
        widths = [w for _, w in looks]
        assert widths == sorted(widths, reverse=True)
        legend = ax.get_legend()
        for handle, ln in zip(legend.legend_handles, lines, strict=True):
            assert handle.get_linestyle() == ln.get_linestyle()
            assert to_rgba(handle.get_color()) == to_rgba(ln.get_color())
    if figure == "fig15_13":  # at 1 rad x and y are both zero: the two really coincide
        x, y = (ln.get_ydata() for ln in axes[0].lines[:2])
        assert abs(x - y).max() < 1e-12


def test_fig15_11_truth_on_top_and_the_first_steps_on_a_log_time_axis(loaded):
    fig = _draw("fig15_11", loaded)
    ax = next(a for a in fig.get_axes() if a.get_ylabel() == "depth (m)")
    assert ax.get_xscale() == "symlog" and "logarithmic" in ax.get_xlabel()
    truth = [ln for ln in ax.lines if to_rgba(ln.get_color()) == to_rgba("black")]
    estimates = [ln for ln in ax.lines if ln not in truth and len(ln.get_xdata())]
    assert len(truth) == 4 and len(estimates) == 4
    assert min(t.get_zorder() for t in truth) > max(e.get_zorder() for e in estimates)
    # steps 1-3, where the estimate climbs from 0.1 m past the truth, take a good part of the
    # axis: on the symlog scale, positions 0..3 span over a quarter of the drawn time range
    lo, hi = ax.get_xlim()
    tr = ax.transData.transform
    span = tr((3, 0))[0] - tr((0, 0))[0]
    assert span > 0.25 * (tr((hi, 0))[0] - tr((lo, 0))[0])


@pytest.mark.parametrize("figure", ["fig15_4", "fig15_15"])
def test_3d_views_are_the_larger_panel_with_z_up(loaded, figure):
    fig = _draw(figure, loaded)
    fig.canvas.draw()
    (view,) = [ax for ax in fig.get_axes() if ax.name == "3d"]
    (image,) = [ax for ax in fig.get_axes() if ax.name != "3d"]
    lo, hi = view.get_zlim()
    assert lo < hi  # z increases upward

    def area(ax):
        box = ax.get_position()
        return box.width * box.height

    assert area(view) > 1.5 * area(image)


def test_fig15_14_legend_colours_match_the_lines(loaded):
    fig = _draw("fig15_14", loaded)
    (ax,) = fig.get_axes()
    legend = ax.get_legend()
    entries = dict(zip([t.get_text() for t in legend.get_texts()], legend.legend_handles,
                       strict=True))
    drawn = [ln for ln in ax.lines if len(ln.get_xdata())]
    current = [ln for ln in drawn if ln.get_linestyle() == "-" and ln.get_color() != "0.7"]
    desired = [ln for ln in drawn if ln.get_linestyle() == "--"]
    assert len(current) == 3 and len(desired) == 3
    for j, (c, d) in enumerate(zip(current, desired, strict=True)):
        handle = entries[f"line {j + 1}"]  # one entry per line, in that line's colour
        assert to_rgba(handle.get_color()) == to_rgba(c.get_color()) == to_rgba(d.get_color())
    # the style entries claim no line's colour: black, or the initial lines' grey
    assert to_rgba(entries["current lines"].get_color()) == to_rgba("black")
    assert entries["desired lines"].get_linestyle() == "--"
    assert to_rgba(entries["initial lines"].get_color()) == to_rgba("0.7")
