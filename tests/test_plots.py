"""Plots of any experiment: real sweeps run through the CLI, then `vsexp report` and `vsexp plot`.

The figures' content is checked through matplotlib's artists (lines, labels, axis ranges,
heatmap cells) against numbers computed here from the stored runs.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.collections import PolyCollection

from vsexp.cli import main
from vsexp.common.errors import VsexpError
from vsexp.config import plotspec
from vsexp.report import data, page, plots
from vsexp.report.frame import plot_frame, schema_frame, select
from vsexp.report.plots import ChunkedDots, draw_plot, episode_figure
from vsexp.report.render import experiment_plots
from vsexp.store import store

ROOT = Path(__file__).resolve().parent.parent
CHAUMETTE = ROOT / "experiments" / "exercises" / "chaumette_rotation.toml"

GRID = """
name = "plots_grid"
description = "Gain (in unsorted order) against Jacobian, noisy repeats."
seed = 7

[controller]
type = "ibvs"
niter = 120

[initial]
pose = "SE3(0.3,0.2,-2.5)*SE3.Rz(0.4)"

[noise]
sigma = 0.5

[record]
history = "full"

[sweep.grid]
"controller.gain" = [0.16, 0.04, 0.08]
"controller.jacobian" = ["current", "desired"]

[sweep]
repeats = 3
"""

RANDOM = """
name = "plots_random"
description = "Random starts around a pose."
seed = 8

[controller]
type = "ibvs"
niter = 60

[sweep.random]
count = 24
"initial.pose" = { perturb = "SE3(0.2,0.2,-2)*SE3.Rz(0.3)", translation = 0.4, rotation = 0.5 }
"""


DOMAIN = """
name = "plots_domain"
description = "Random starts, each run at two gains: the domain colours a start by its fraction."
seed = 9

[controller]
type = "ibvs"
niter = 40

[sweep.grid]
"controller.gain" = [0.02, 0.3]

[sweep.random]
count = 30
"initial.pose" = { perturb = "SE3(0.2,0.2,-2)*SE3.Rz(0.3)", translation = 0.3, rotation = 0.3 }
"""

ZIPPED = """
name = "plots_zip"
description = "Two tasks by name; a law and its gain zipped into one axis; fixed length."
seed = 10

[controller]
type = "ibvs"
niter = 30
eterm = 0.0

[record]
history = "full"

[sweep.grid]
"initial.pose" = ["SE3(0.3,0.2,-2.5)*SE3.Rz(0.4)", "SE3(0,0,-2)"]
"noise.sigma" = [0.0, 1.0]

[sweep.zip]
"controller.jacobian" = ["current", "desired", "current"]
"controller.gain" = [0.05, 0.05, 0.2]

[report]
auto = true

[report.labels."initial.pose"]
"SE3(0.3,0.2,-2.5)*SE3.Rz(0.4)" = "general motion"
"SE3(0,0,-2)*SE3.Rz(0)" = "retreat"

[[report.plot]]
name = "steps"
kind = "bars"
x = "initial.pose"
y = "final_err_px"
hue = "controller.jacobian & controller.gain"
"""

PBVS_ONE = """
name = "plots_pbvs"
description = "One PBVS episode with its history."
seed = 11

[controller]
type = "pbvs"

[initial]
pose = "SE3(0.3,0.2,-2.5)*SE3.Rz(0.4)"

[record]
history = "full"
"""


def _cli(*args: object):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Path:
    """The grid, the random starts (alone and at two gains), a zipped sweep, one PBVS episode
    and the Chaumette study, run into one result database."""
    root = tmp_path_factory.mktemp("plots")
    for text in (GRID, RANDOM, DOMAIN, ZIPPED, PBVS_ONE):
        name = text.split('"')[1]
        toml = root / f"{name}.toml"
        toml.write_text(text)
        r = _cli("run", toml, "--results", root / "res", "--workers", "1", "--quiet")
        assert r.exit_code == 0, r.output
    r = _cli("run", CHAUMETTE, "--results", root / "res", "--workers", "1", "--quiet")
    assert r.exit_code == 0, r.output  # and the study's [expect] table holds
    return root / "res"


def _loaded(results: Path, name: str):
    exp = data.load(name, results)
    return exp, plot_frame(exp.runs, exp.manifest)


def _plots(results: Path, name: str) -> dict:
    exp, frame = _loaded(results, name)
    return {p.name: (p, draw_plot(p, frame, exp)) for p in experiment_plots(exp, frame)}


def _centred(runs):
    """The Chaumette study's runs with the centred goal (its figures draw these; the goal moved
    off the axis is its other half)."""
    return runs[runs["target.pose.x"] == 0]


def _visible(fig):
    return [ax for ax in fig.get_axes() if ax.get_visible() and ax.get_label() != "<colorbar>"]


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for leg in fig.legends for t in leg.get_texts()]


# --- vsexp report NAME: figures from the sweep's shape -----------------------------------------

def test_report_draws_any_experiment_from_its_sweeps_shape(results, tmp_path):
    r = _cli("report", "plots_grid", "--results", results, "--out", tmp_path)
    assert r.exit_code == 0, r.output
    folder = tmp_path / "plots_grid"
    names = [stem for stem, _ in json.loads((folder / "figures.json").read_text())]
    assert names == ["status_by_controller_gain", "status_by_controller_jacobian",
                     "metrics_by_controller_gain",
                     "heatmap_controller_gain_controller_jacobian"]
    for n in names:
        assert (folder / f"{n}.png").read_bytes()[:4] == b"\x89PNG"
        assert f"wrote {folder / n}.png" in r.output


def test_band_plot_draws_the_stored_medians_one_line_per_hue(results):
    p, fig = _plots(results, "plots_grid")["metrics_by_controller_gain"]
    runs = store.load("plots_grid", results=results)[0]
    axes = _visible(fig)
    assert runs["retreat"].nunique() == 1  # no episode retreats: a flat panel would say nothing
    assert [ax.get_ylabel() for ax in axes] == [
        "steps (median, 10–90 %)", "final feature error (px)\n(median, 10–90 %)",
        "final position error (m)\n(median, 10–90 %)"]  # long ones on two lines (the title's)
    unconverged = runs.groupby(["controller.jacobian", "controller.gain"])["status"].apply(
        lambda s: (s != "converged").any())
    assert unconverged.any()  # some medians include episodes that did not converge ...
    assert _legend_texts(fig) == ["current", "desired", plots.UNCONVERGED]  # ... and say so
    colours = None
    for ax, metric in zip(axes, p.y, strict=True):
        hollow = np.concatenate([c.get_offsets() for c in ax.collections
                                 if not isinstance(c, PolyCollection)
                                 and len(c.get_offsets())])
        want_hollow = [(g, runs[(runs["controller.jacobian"] == j)
                                & (runs["controller.gain"] == g)][metric].median())
                       for (j, g), bad in unconverged.items() if bad]
        np.testing.assert_allclose(sorted(map(tuple, hollow)), sorted(want_hollow))
        assert ax.get_xlabel() == "controller.gain"
        assert len(ax.lines) == 2  # one per Jacobian
        assert len([c for c in ax.collections if isinstance(c, PolyCollection)]) == 2  # bands
        mine = [ln.get_color() for ln in ax.lines]
        colours = colours or mine
        assert mine == colours  # the same Jacobian keeps its colour in every panel
        for ln, jac in zip(ax.lines, ["current", "desired"], strict=True):
            want = runs[runs["controller.jacobian"] == jac].groupby("controller.gain")[metric]
            assert list(ln.get_xdata()) == [0.04, 0.08, 0.16]  # numeric axis, ascending
            np.testing.assert_allclose(ln.get_ydata(), want.median().sort_index().to_numpy())
        lo, hi = ax.get_xlim()
        assert lo < 0.04 and hi > 0.16


def test_heatmap_cells_equal_the_stored_numbers(results):
    p, fig = _plots(results, "plots_grid")["heatmap_controller_gain_controller_jacobian"]
    runs = store.load("plots_grid", results=results)[0]
    axes = [ax for ax in _visible(fig) if ax.images]
    assert len(axes) == 2 and p.z == ("converged", "steps")
    for ax, z in zip(axes, p.z, strict=True):
        cells = np.asarray(ax.images[0].get_array())
        for i, jac in enumerate(["current", "desired"]):
            for j, gain in enumerate([0.04, 0.08, 0.16]):
                sub = runs[(runs["controller.jacobian"] == jac) & (runs["controller.gain"] == gain)]
                want = (sub["status"] == "converged").mean() if z == "converged" else \
                    sub["steps"].median()
                assert cells[i, j] == pytest.approx(want)
                if z == "steps" and want >= 10:  # written as the number of steps it is
                    assert f"{want:.0f}" in [t.get_text() for t in ax.texts]
        assert [t.get_text() for t in ax.get_xticklabels()] == ["0.04", "0.08", "0.16"]
        assert [t.get_text() for t in ax.get_yticklabels()] == ["current", "desired"]
    bars = [a.get_ylabel() for a in fig.get_axes() if a.get_label() == "<colorbar>"]
    assert bars == ["fraction converged", "steps (median)"]  # the cells are medians


def test_status_bars_stack_to_one_per_value(results):
    _, fig = _plots(results, "plots_grid")["status_by_controller_jacobian"]
    (ax,) = _visible(fig)
    heights = np.zeros(2)
    for bar in ax.patches:
        heights[round(bar.get_x() + bar.get_width() / 2)] += bar.get_height()
    np.testing.assert_allclose(heights, 1.0)
    assert ax.get_ylim() == (0.0, 1.0) and ax.get_ylabel() == "fraction of episodes"
    # one legend entry per status the episodes ended with, in the statuses' order
    runs = store.load("plots_grid", results=results)[0]
    present = set(runs["status"])
    assert len(present) >= 2, present  # else the stacking shows nothing
    assert _legend_texts(fig) == [s for s in plotspec.STATUSES if s in present]


def test_random_starts_give_a_convergence_domain(results, tmp_path):
    plots = _plots(results, "plots_random")
    assert "domain_initial_pose" in plots
    p, fig = plots["domain_initial_pose"]
    runs = store.load("plots_random", results=results)[0]
    # translations against translations, angles against angles: no panel mixes m and rad
    assert p.x == ("initial.pose.x", "initial.pose.y", "initial.pose.roll", "initial.pose.pitch")
    assert p.y == ("initial.pose.y", "initial.pose.z", "initial.pose.pitch", "initial.pose.yaw")
    axes = _visible(fig)
    assert [(ax.get_xlabel(), ax.get_ylabel()) for ax in axes] == [
        ("initial.pose.x (m)", "initial.pose.y (m)"), ("initial.pose.y (m)", "initial.pose.z (m)"),
        ("initial.pose.roll (rad)", "initial.pose.pitch (rad)"),
        ("initial.pose.pitch (rad)", "initial.pose.yaw (rad)")]
    dots = sum(len(c.dots()[0]) if isinstance(c, ChunkedDots)
               else len(c.get_offsets()) for c in axes[0].collections)
    assert dots == len(runs)  # each start run once: one dot each
    bar = [a for a in fig.get_axes() if a.get_label() == "<colorbar>"]
    assert [a.get_ylabel() for a in bar] == ["fraction converged per start"]
    # the parts come from the stored canonical pose strings
    from vsexp.config.poses import parse_pose, pose_to_xyzrpy

    _, frame = _loaded(results, "plots_random")
    row = frame.iloc[5]
    np.testing.assert_allclose(pose_to_xyzrpy(parse_pose(row["initial.pose"]))[:3],
                               [row["initial.pose.x"], row["initial.pose.y"],
                                row["initial.pose.z"]])


# --- the [report] table ------------------------------------------------------------------------

def test_report_table_of_the_chaumette_study(results, tmp_path):
    r = _cli("report", "chaumette_rotation", "--results", results, "--out", tmp_path,
             "--format", "svg")
    assert r.exit_code == 0, r.output
    listing = json.loads((tmp_path / "chaumette_rotation" / "figures.json").read_text())
    assert [n for n, _ in listing] == ["outcome", "metrics", "min_depth", "heatmap", "paths_pi",
                                       "view3d_3pi4", "condition"]
    assert (tmp_path / "chaumette_rotation" / "heatmap.svg").read_text().lstrip()\
        .startswith("<?xml")
    plots = _plots(results, "chaumette_rotation")
    runs = _centred(_loaded(results, "chaumette_rotation")[1])
    yaws = sorted(runs["initial.pose.yaw"].round(12).unique())
    np.testing.assert_allclose(yaws, np.linspace(0, np.pi, 9), atol=1e-9)  # pi stays +pi
    _, fig = plots["paths_pi"]
    assert len(fig.subfigs) == 3  # the three Jacobians at a rotation of pi
    for sub in fig.subfigs:
        (ax,) = sub.get_axes()
        assert ax.get_xlabel() == "u (pixels)" and len(ax.lines) >= 4
    _, fig = plots["heatmap"]
    ax = next(a for a in fig.get_axes() if a.images)
    cells = np.asarray(ax.images[0].get_array())
    for i, jac in enumerate(["current", "desired", "mean"]):
        sub = runs[runs["controller.jacobian"] == jac].sort_values("initial.pose.yaw")
        np.testing.assert_allclose(cells[i], (sub["status"] == "converged").to_numpy(float))


def _experiment(tmp_path: Path, report: str) -> Path:
    toml = tmp_path / "bad.toml"
    toml.write_text(GRID.replace('name = "plots_grid"', 'name = "bad"') + textwrap.dedent(report))
    return toml


@pytest.mark.parametrize(("report", "message"), [
    ('[[report.plot]]\nkind = "band"\nx = "controller.gain"\ny = "stesp"\n',
     "report.plot[0].y: no column 'stesp' (did you mean 'steps'?)"),
    ('[[report.plot]]\nkind = "line"\nx = "initial.pose.yew"\ny = "steps"\n',
     "report.plot[0].x: no column 'initial.pose.yew' (did you mean 'initial.pose.yaw'?)"),
    ('[[report.plot]]\nkind = "bar"\nx = "controller.gain"\n',
     "report.plot[0].kind: got 'bar' (did you mean 'bars'?)"),
    ('[[report.plot]]\nkind = "band"\nx = "controller.gain"\ny = "steps"\ncolour = "x"\n',
     "report.plot[0].colour: unknown field"),
    ('[[report.plot]]\nkind = "band"\nx = "controller.gain"\ny = "steps"\nhue = "noise.sigma"\n',
     "report.plot[0].hue: no column 'noise.sigma'"),
    ('[[report.plot]]\nkind = "band"\nx = "controller.gain"\ny = "steps"\n'
     'where = "gain > 0.1"\n', "report.plot[0].where: Binder Error"),
    ('[[report.plot]]\nkind = "heatmap"\nx = "controller.gain"\n', "a heatmap plot needs y"),
    ("[report]\nplots = []\n", "report.plots: unknown key (did you mean 'plot'?)"),
    ('[[report.plot]]\nkind = "line"\nx = "controller.gain"\ny = "steps"\nname = "a"\n'
     '[[report.plot]]\nkind = "bars"\nx = "controller.gain"\nname = "a"\n',
     "report.plot[1].name: got 'a', the name of report.plot[0]; expected a name of its own"),
    ('[[report.plot]]\nkind = "band"\nx = "controller.gain"\ny = "controller.jacobian"\n',
     "report.plot[0].y: got 'controller.jacobian'; a band plot draws medians of a number"),
    ('[[report.plot]]\nkind = "line"\nx = "controller.gain"\ny = "desired.pose.z"\n',
     "report.plot[0].y: no column 'desired.pose.z': desired.pose is not set in this "
     "experiment"),
])
def test_a_plot_naming_a_missing_column_is_a_spec_error_before_anything_runs(
        tmp_path, report, message):
    toml = _experiment(tmp_path, report)
    for args in (["plan"], ["run", "--quiet"]):
        r = _cli(*args, toml, "--results", tmp_path / "res")
        assert r.exit_code == 2, r.output
        assert message in r.output and str(toml) in r.output
        assert len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output
    assert not (tmp_path / "res").exists()


def test_report_table_is_stored_in_the_manifest(results):
    m = json.loads((results / "chaumette_rotation" / "manifest.json").read_text())
    stored = m["resolved"]["report"]
    assert stored["auto"] is False
    assert stored["plot"][3] == {"kind": "heatmap", "x": ["initial.pose.yaw"],
                                 "y": ["controller.jacobian"], "z": ["converged", "retreat"],
                                 "where": '"target.pose.x" = 0',
                                 "title": "Converged fraction and retreat (m) over rotation "
                                          "and Jacobian", "name": "heatmap"}
    assert plotspec.from_resolved(m["resolved"]).plots[3].z == ("converged", "retreat")


# --- vsexp plot ----------------------------------------------------------------------------------

def test_plot_command_draws_one_figure_and_says_where(results, tmp_path):
    r = _cli("plot", "plots_grid", "--x", "controller.gain", "--y", "steps", "--hue",
             "controller.jacobian", "--results", results)
    assert r.exit_code == 0, r.output
    path = results / "plots" / "plots_grid" / "band_steps_by_controller-gain.png"
    assert r.output.strip() == f"wrote {path}" and path.read_bytes()[:4] == b"\x89PNG"
    out = tmp_path / "one.pdf"
    r = _cli("plot", "plots_grid", "--x", "controller.jacobian", "--y", "status", "--results",
             results, "--out", out)
    assert r.exit_code == 0 and out.read_bytes()[:5] == b"%PDF-"
    r = _cli("plot", "plots_grid", "--x", "controller.gain", "--y", "steps", "--format", "svg",
             "--where", '"controller.jacobian" = \'desired\'', "--results", results,
             "--out", tmp_path / "d.svg")
    assert r.exit_code == 0 and (tmp_path / "d.svg").read_text().lstrip().startswith("<?xml")


@pytest.mark.parametrize(("args", "message"), [
    (["--x", "controller.gian", "--y", "steps"], "--x: no column 'controller.gian' (did you "
                                                  "mean 'controller.gain'?)"),
    (["--x", "controller.gain", "--y", "steps", "--where", "nope = 1"], "--where: Binder Error"),
    (["--x", "controller.gain", "--kind", "heatmap"], "--y: a heatmap plot needs y"),
    (["--x", "controller.gain", "--y", "steps", "--out", "a.jpg"],
     "--out: got 'a.jpg'; expected a file name ending in .png, .svg, .pdf or .gif"),
    (["--x", "controller.gain", "--y", "steps", "--out", "a.png", "--format", "pdf"],
     "--out: got 'a.png'; expected a file name ending in .pdf (--format pdf)"),
    (["nope"], "no stored results for experiment 'nope' in"),
    (["--x", "controller.gain", "--y", "status", "--kind", "line"],
     "--y: got 'status'; a line plot draws medians of a number: a metric, a pose part or a "
     "numeric swept key (the status fractions: kind = 'bars', y = 'status')"),
    (["--x", "controller.gain", "--y", "controller.jacobian"],
     "--y: got 'controller.jacobian'; a band plot draws medians of a number"),
    (["--x", "controller.gain", "--y", "controller.jacobian", "--kind", "heatmap", "--z",
      "status"], "--z: got 'status'; a heatmap's cells are a status (its fraction) or the "
                 "median of a number"),
])
def test_plot_command_refuses_bad_columns_in_one_line(results, args, message, tmp_path,
                                                     monkeypatch):
    monkeypatch.chdir(tmp_path)
    name = ["plots_grid"] if args[0].startswith("--") else []
    r = _cli("plot", *name, *args, "--results", results)
    assert r.exit_code == 2, r.output
    assert message in r.output and len(r.output.strip().splitlines()) == 1
    assert not list(Path.cwd().glob("a.*")), "nothing written"
    assert "experiments/chapter/nope.toml" not in r.output  # no path that does not exist


def test_where_filters_the_plotted_runs(results):
    exp, frame = _loaded(results, "plots_grid")
    p = plotspec.parse_plot({"kind": "line", "x": "controller.gain", "y": "steps",
                             "hue": "controller.jacobian",
                             "where": '"controller.jacobian" = \'desired\' AND '
                                      '"controller.gain" > 0.05'}, "plot")
    (ax,) = _visible(draw_plot(p, frame, exp))
    (ln,) = ax.lines
    assert list(ln.get_xdata()) == [0.08, 0.16]


def test_where_cannot_reach_files(results):
    _, frame = _loaded(results, "plots_grid")
    with pytest.raises(VsexpError, match="disabled"):
        select(frame, "EXISTS (SELECT * FROM read_csv('/etc/hostname'))")


# --- chosen episodes -----------------------------------------------------------------------------

def test_report_episode_draws_the_chapters_panels(results, tmp_path):
    exp, frame = _loaded(results, "plots_grid")
    ep = frame["episode_id"].iloc[4]
    r = _cli("report", "plots_grid", "--episode", ep, "--results", results, "--out", tmp_path)
    assert r.exit_code == 0, r.output
    (png,) = (tmp_path / "plots_grid").glob("episode_*.png")
    assert f"wrote {png}" in r.output
    fig = episode_figure(exp, ep)
    labels = [ax.get_ylabel() for ax in fig.get_axes()]
    assert labels == ["v (pixels)", "velocity (m/step, rad/step)", "position (m)",
                      "orientation (rad)", "Jacobian condition number", "y (m)",
                      "error norm (px)"]
    assert any(ax.name == "3d" for ax in fig.get_axes())
    tr = exp.trace(ep)
    vel_ax = fig.get_axes()[1]
    assert len(vel_ax.lines) == 6 and len(vel_ax.lines[0].get_xdata()) == int(
        exp.run(ep)["steps"])
    np.testing.assert_allclose(fig.get_axes()[4].lines[0].get_ydata(), tr.jcond)
    r = _cli("report", "plots_grid", "--where", "status = 'converged' AND steps < 40",
             "--results", results, "--out", tmp_path / "w")
    n = int(((frame["status"] == "converged") & (frame["steps"] < 40)).sum())
    assert r.exit_code == (0 if n else 2), r.output
    assert len(list((tmp_path / "w" / "plots_grid").glob("episode_*.png"))) == min(n, 6)
    r = _cli("report", "plots_grid", "--episode", "nope", "--results", results)
    assert r.exit_code == 2 and "has no episode 'nope'" in r.output
    # drawing the experiment's plots again replaces those, and keeps the episode's figure
    stale = tmp_path / "plots_grid" / "status_by_controller_gain.svg"
    assert _cli("report", "plots_grid", "--format", "svg", "--results", results, "--out",
                tmp_path).exit_code == 0 and stale.exists()
    assert _cli("report", "plots_grid", "--results", results, "--out", tmp_path).exit_code == 0
    assert not stale.exists() and png.exists()


# --- show and the page ---------------------------------------------------------------------------

def test_show_has_status_fractions_retreat_and_depth(results):
    r = _cli("show", "plots_random", "--results", results)
    header = next(ln for ln in r.output.splitlines() if "steps_med" in ln).split()
    runs = store.load("plots_random", results=results)[0]
    for s in set(runs["status"]):
        assert s in header
    assert {"retreat_max", "min_depth", "n_left_image"} <= set(header)
    r = _cli("show", "plots_grid", "--by", "controller.jacobian", "--results", results)
    rows = r.output.splitlines()[-2:]
    assert [ln.split()[0] for ln in rows] == ["current", "desired"]


def test_page_has_a_section_per_experiment_in_order(results, tmp_path):
    figs = tmp_path / "figs"
    for name in ("plots_grid", "plots_random", "chaumette_rotation"):
        assert _cli("report", name, "--results", results, "--out", figs).exit_code == 0
    html = page.build(results, figs)
    at = {n: html.index(f'<h2 id="{n}">') for n in ("chaumette_rotation", "plots_grid",
                                                    "plots_random")}
    assert at["chaumette_rotation"] < at["plots_grid"] < at["plots_random"]
    assert html.index('id="part-exercises"') < at["chaumette_rotation"]
    assert html.index('id="part-own"') < at["plots_grid"]
    grid = html[at["plots_grid"]:html.index('<h2 id="', at["plots_grid"] + 1)]
    assert "Gain (in unsorted order)" in grid and "<h3>Expectations</h3>" in grid
    assert grid.count('<img alt="') == 4  # figures are files beside the page
    assert grid.count('<div class="tbl"><table>') == 1
    assert 'id="plots_grid-heatmap_controller_gain_controller_jacobian"' in grid


def test_a_study_section_answers_in_sentences_from_its_stored_numbers(results, tmp_path):
    """The Chaumette study's claims come back on the page as sentences whose numbers are the
    stored runs' (`expect.sentences` of the outcomes re-checked there); an experiment without
    claims has no such answer."""
    from vsexp.config import expect
    from vsexp.store import store

    html = page.build(results, tmp_path / "figs")
    at = html.index('<h2 id="chaumette_rotation">')
    section = html[at:html.index("<h2 ", at + 1)]
    stored = store.Store(results, "chaumette_rotation")
    manifest, runs = stored.read_manifest(), stored.load_runs()
    said = expect.sentences(expect.check(page.stored_expect(manifest), runs))
    # the study's 14 expectations (the centred square and the goal moved off the axis)
    assert len(said) == 14 and all(s.endswith("— holds.") for s in said)
    assert "<h3>What the stored numbers show</h3>" in section
    for sentence in said:
        assert page.html.escape(sentence) in section
    assert said[0].startswith("The current Jacobian fails at a half turn, for either goal: ")
    grid = html[html.index('<h2 id="plots_grid">'):]
    assert "What the stored numbers show" not in grid.split("<h2 ", 2)[1]


def test_readme_report_table_fits_the_readme_experiment(tmp_path):
    import re

    from vsexp.config.spec import load_experiment

    blocks = re.findall(r"```toml\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    report = next(b for b in blocks if "[[report.plot]]" in b)
    toml = tmp_path / "gain_noise.toml"
    toml.write_text(blocks[0] + "\n" + report)
    exp = load_experiment(toml)
    assert [p.kind for p in exp.report.plots] == ["band", "heatmap"]
    assert exp.resolved()["report"]["plot"][0]["hue"] == "noise.sigma"


def test_loading_an_experiment_with_a_report_table_imports_no_matplotlib():
    import subprocess
    import sys

    code = ("import sys; from vsexp.config.spec import load_experiment; "
            f"e = load_experiment({str(CHAUMETTE)!r}); "
            "assert len(e.report.plots) == 7; print('matplotlib' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert done.stdout.strip() == "False"


def test_episode_panels_of_a_chapter_experiment(tmp_path):
    res = tmp_path / "res"
    r = _cli("run", ROOT / "experiments" / "chapter" / "ibvs_rotation.toml", "--results", res,
             "--workers", "1", "--quiet")
    assert r.exit_code == 0, r.output
    r = _cli("report", "ch15_ibvs_rotation", "--where", "status = 'max_iter'", "--results", res)
    assert r.exit_code == 0, r.output
    assert len(list((res / "figures" / "ch15_ibvs_rotation").glob("episode_*.png"))) == 1
    r = _cli("report", "ch15_ibvs_rotation", "ch15_ibvs", "--where", "true", "--results", res)
    assert r.exit_code == 2 and "exactly one experiment" in r.output


@pytest.mark.parametrize("args", [["--help"], ["report", "--help"], ["plot", "--help"]])
def test_help_imports_no_plotting_or_data_library(args):
    """`vsexp --help` lists the plugin commands (report, plot) without loading what they draw
    with: the package `vsexp.report` registers the chapter's figures only when asked."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from vsexp.cli import main\n"  # args given: main returns instead of os._exit
            f"try:\n    main({args!r}, prog_name='vsexp')\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('matplotlib', 'pandas', 'duckdb') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert "Usage:" in done.stdout
    assert done.stdout.strip().splitlines()[-1] == "[]"


def test_the_light_column_lists_agree_with_the_runs_table():
    """plotspec takes its metric and status lists from `common.metrics` (light: no pandas); they
    are the ones `vsexp.config.expect` checks, the batch writes and `vsexp show` reports."""
    from vsexp.config import expect
    from vsexp.control import engine
    from vsexp.run import batch
    from vsexp.store import summary

    assert plotspec.METRICS == expect.METRIC_COLUMNS == batch.RUN_COLUMNS[1:]
    assert plotspec.STATUSES == expect.STATUSES == summary.metrics.stored_statuses()
    assert (*engine.STATUSES[1:], "error") == plotspec.STATUSES


def test_report_of_an_experiment_with_nothing_swept_says_why_it_drew_nothing(tmp_path):
    toml = tmp_path / "single.toml"
    toml.write_text('name = "single"\ndescription = "One episode."\nseed = 1\n'
                    '[controller]\ntype = "ibvs"\nniter = 40\n')
    res = tmp_path / "res"
    assert _cli("run", toml, "--results", res, "--workers", "1", "--quiet").exit_code == 0
    r = _cli("report", "single", "--results", res)
    assert r.exit_code == 0, r.output
    assert r.output.strip() == ("single: no figures: nothing varies in its sweep; list the "
                                "plots it needs in [[report.plot]], or draw its episodes with "
                                "--episode ID or --where SQL")
    html = page.build(res, res / "figures")
    section = html[html.index('<h2 id="single">'):]
    assert "nothing varies in its sweep" in section and "not drawn yet" not in section


@pytest.mark.parametrize(("name", "file", "part"), [
    ("ex_chaumette_rotation", None, "exercises"), ("ex10_photometric", None, "exercises"),
    ("my_study", "/home/u/vsexp/experiments/exercises/my_study.toml", "exercises"),
    ("explore_gains", "explore.toml", "own"), ("example", None, "own"),
    ("ch15_ibvs", None, "chapter")])
def test_page_parts_by_file_or_exercise_name(name, file, part):
    from vsexp.store.manifest import Layout, Manifest, RunState

    manifest = Manifest(name, "h", RunState.COMPLETE, 0, Layout(1), {}, experiment_file=file)
    assert page.part_of(name, manifest) == part


def test_report_of_a_sweep_whose_metrics_never_change_draws_its_outcomes(tmp_path):
    """Every episode starts at the goal: steps = 0 and no errors or retreat to plot."""
    toml = tmp_path / "ff.toml"
    toml.write_text('name = "ff"\ndescription = "Starts at the goal."\nseed = 1\n'
                    '[initial]\npose = "SE3(0,0,-1)"\n'
                    '[sweep.grid]\n"controller.gain" = [0.05, 0.1]\n')
    res = tmp_path / "res"
    assert _cli("run", toml, "--results", res, "--workers", "1", "--quiet").exit_code == 0
    r = _cli("report", "ff", "--results", res)
    assert r.exit_code == 0, r.output
    assert r.output.strip() == f"wrote {res / 'figures' / 'ff' / 'status_by_controller_gain.png'}"


def test_axis_labels_carry_the_parameters_units():
    """Units come from the parameter docs, also where the doc says more after the unit."""
    from vsexp.report.frame import label

    assert label("noise.sigma") == "noise.sigma (px)"  # "(px; for photometric features, ...)"
    assert label("camera.f") == "camera.f (mm)"  # stored in metres, drawn in millimetres
    assert label("initial.pose.yaw") == "initial.pose.yaw (rad)"
    assert label("controller.gain") == "controller.gain"  # no unit


# --- what every figure says about its runs (issues 20 and 21) ------------------------------------

def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def test_domain_colours_each_start_by_its_converged_fraction(results):
    """Random starts each run at two gains: one dot per start, coloured by the fraction of its
    two episodes that converged, on one 0-1 scale for every panel, not two dots on top of
    each other whose last drawn hides the first."""
    p, fig = _plots(results, "plots_domain")["domain_initial_pose"]
    _, frame = _loaded(results, "plots_domain")
    assert len(frame) == 60 and frame["status"].nunique() > 1
    axes = _visible(fig)
    assert len(axes) == len(p.panels()) == 4
    for ax, (x, y) in zip(axes, p.panels(), strict=True):
        (dots,) = ax.collections
        xy, fraction = dots.dots()  # made when drawn (plots.ChunkedDots)
        assert len(xy) == 30  # the starts, not the episodes
        assert dots.get_clim() == (0.0, 1.0)
        want = (frame.assign(c=frame["status"] == "converged")
                .groupby([frame[x].round(12), frame[y].round(12)])["c"].mean())
        got = dict(zip(map(tuple, np.round(xy, 12)), fraction, strict=True))
        assert got == pytest.approx({k: float(v) for k, v in want.items()})
    bars = [a for a in fig.get_axes() if a.get_label() == "<colorbar>"]
    assert len(bars) == 1 and bars[0].get_ylabel() == "fraction converged per start"
    assert "a start's fraction is over every controller.gain" in fig._suptitle.get_text()


def test_a_facet_or_hue_of_too_many_values_is_refused_in_one_line(results, tmp_path):
    """`--facet initial.pose` over thousands of random poses took 4.4 GB and crashed; now any
    facet over more than MAX_PANELS panels, and any hue over MAX_HUE_VALUES colours, is one
    line, exit 2, before drawing, naming --where and binning."""
    out = tmp_path / "f.png"
    r = _cli("plot", "plots_domain", "--x", "controller.gain", "--y", "steps", "--facet",
             "initial.pose", "--results", results, "--out", out)
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert ("--facet: 'initial.pose' has 30 values, 30 panels; expected at most "
            f"{plots.MAX_PANELS}: choose some with --where") in r.output
    assert "bin the column" in r.output and not out.exists()
    r = _cli("plot", "plots_domain", "--x", "controller.gain", "--y", "steps", "--kind", "bars",
             "--hue", "initial.pose", "--results", results, "--out", out)
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert f"--hue: 'initial.pose' has 30 values; expected at most {plots.MAX_HUE_VALUES}" \
        in r.output and not out.exists()
    # many numbers as a scatter's hue are a colour scale, not colours: drawn
    r = _cli("plot", "plots_domain", "--x", "initial.pose.x", "--y", "initial.pose.y", "--kind",
             "scatter", "--hue", "initial.pose.yaw", "--results", results, "--out", out)
    assert r.exit_code == 0 and out.exists(), r.output
    exp, frame = _loaded(results, "plots_domain")
    p = plotspec.parse_plot({"kind": "band", "x": "controller.gain", "y": "steps",
                             "facet": "initial.pose"}, "report.plot[0]")
    with pytest.raises(VsexpError, match=r"facet 'initial\.pose' has 30 values"):
        draw_plot(p, frame, exp)


def test_titles_name_the_filter_and_the_pooled_axes_and_clear_the_legend(results):
    plotted = _plots(results, "plots_grid")
    _, fig = plotted["status_by_controller_gain"]
    assert "pooled over controller.jacobian" in fig._suptitle.get_text()
    _, fig = plotted["heatmap_controller_gain_controller_jacobian"]
    assert "pooled" not in fig._suptitle.get_text()  # both axes drawn; repeats are no axis
    exp, frame = _loaded(results, "plots_grid")
    where = "\"controller.gain\" > 0.05"
    p = plotspec.parse_plot({"kind": "band", "x": "controller.gain", "y": "steps",
                             "hue": "controller.jacobian", "where": where,
                             "title": "A title long enough to run across the whole figure and "
                                      "into a legend beside it, were it not wrapped"}, "plot")
    fig = draw_plot(p, frame, exp)
    title = fig._suptitle
    assert f"(where {where})" in title.get_text() and "\n" in title.get_text()
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box = title.get_window_extent(renderer)
    assert box.x0 >= 0 and box.x1 <= fig.bbox.width
    (legend,) = fig.legends
    assert not _overlap(box, legend.get_window_extent(renderer))
    for ax in _visible(fig):
        assert not _overlap(box, ax.get_window_extent(renderer))


def test_a_zip_group_is_one_axis_and_values_have_names(results):
    plotted = _plots(results, "plots_zip")
    group = "controller.jacobian & controller.gain"
    assert "status_by_controller_jacobian___controller_gain" in plotted
    for p, _ in plotted.values():  # no partner of the zip is drawn as an axis of its own
        assert not {"controller.jacobian", "controller.gain"} & {*p.x, *p.y, p.hue, p.facet}
    p, fig = plotted["steps"]
    (ax,) = _visible(fig)
    # [report.labels]: the tasks by name, the second matched though spelt differently
    assert [t.get_text() for t in ax.get_xticklabels()] == ["general motion", "retreat"]
    assert _legend_texts(fig) == ["current, 0.05", "desired, 0.05", "current, 0.2"]
    assert fig.legends[0].get_title().get_text() == group
    assert "pooled over noise.sigma" in fig._suptitle.get_text()
    # fixed-length runs (eterm = 0) never converge: no "not all converged" marker
    p, fig = plotted["metrics_by_noise_sigma"]
    assert p.hue == "initial.pose" and p.facet == group
    assert plots.UNCONVERGED not in _legend_texts(fig)
    assert len(_visible(fig)) == 3 * len(p.y)  # one row of panels per zipped pair


def test_facets_share_one_colour_scale(results):
    exp, frame = _loaded(results, "plots_zip")
    p = plotspec.parse_plot({"kind": "heatmap", "x": "noise.sigma", "y": "initial.pose",
                             "z": "final_err_px", "facet": "controller.jacobian & "
                             "controller.gain"}, "plot")
    fig = draw_plot(p, frame, exp)
    images = [ax.images[0] for ax in _visible(fig)]
    assert len(images) == 3
    cells = np.concatenate([np.asarray(im.get_array()).ravel() for im in images])
    assert {im.get_clim() for im in images} == {(cells.min(), cells.max())}
    p = plotspec.parse_plot({"kind": "scatter", "x": "initial.pose.x", "y": "initial.pose.y",
                             "hue": "initial.pose.yaw", "facet": "controller.gain"}, "plot")
    exp, frame = _loaded(results, "plots_domain")
    fig = draw_plot(p, frame, exp)
    clims = {ax.collections[0].get_clim() for ax in _visible(fig)}
    yaw = frame["initial.pose.yaw"]
    assert clims == {(yaw.min(), yaw.max())}
    assert len([a for a in fig.get_axes() if a.get_label() == "<colorbar>"]) == 1


def test_pbvs_episode_panels_leave_out_the_condition_number(results):
    exp, _ = _loaded(results, "plots_pbvs")
    fig = episode_figure(exp, exp.only_episode())
    labels = [ax.get_ylabel() for ax in fig.get_axes()]
    assert "Jacobian condition number" not in labels
    assert "error norm (twist of the remaining motion, m and rad)" in labels
    titles = [s._suptitle.get_text() for s in fig.subfigs if s._suptitle]
    assert titles == ["image-plane feature paths", "camera velocity", "camera pose",
                      "camera path in 3-D", "error norm"]
    fig.canvas.draw()  # no axes, labels included, runs into another's
    renderer = fig.canvas.get_renderer()
    boxes = [ax.get_tightbbox(renderer) for ax in fig.get_axes()]
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not _overlap(a, b)


def test_image_panels_colour_each_star_like_its_point(results):
    exp, frame = _loaded(results, "plots_grid")
    p = plotspec.parse_plot({"kind": "paths", "where": "episode_index = 0"}, "plot")
    fig = draw_plot(p, frame, exp)
    (ax,) = fig.get_axes()  # one episode: one panel
    pstar = exp.pstar(frame["episode_id"].iloc[0])
    paths = [ln for ln in ax.lines if ln.get_linestyle() == "-" and len(ln.get_xdata()) > 1]
    stars = [ln for ln in ax.lines if ln.get_marker() == "*" and len(ln.get_xdata())]
    assert [s.get_markeredgecolor() for s in stars] == [ln.get_color() for ln in paths]
    (outline,) = [ln for ln in ax.lines if ln.get_label() == "desired, in point order"]
    np.testing.assert_allclose(np.c_[outline.get_xdata(), outline.get_ydata()],
                               pstar[[0, 1, 2, 3, 0]])  # in point order: a swap crosses
    zoomed = draw_plot(plotspec.parse_plot({"kind": "paths", "where": "episode_index = 0",
                                            "zoom": True}, "plot"), frame, exp)
    (zax,) = zoomed.get_axes()
    final = np.array([[ln.get_xdata()[-1], ln.get_ydata()[-1]] for ln in paths])
    pts = np.vstack([final, pstar])
    lo, hi = sorted(zax.get_xlim())
    assert lo <= pts[:, 0].min() and pts[:, 0].max() <= hi and hi - lo < 1024


def test_episode_panels_of_a_singular_law_say_why_they_are_empty_and_share_axes(results):
    _, fig = _plots(results, "chaumette_rotation")["paths_pi"]
    axes = [sub.get_axes()[0] for sub in fig.subfigs]
    assert len({ax.get_xlim() for ax in axes}) == 1 and len({ax.get_ylim() for ax in axes}) == 1
    runs = _centred(_loaded(results, "chaumette_rotation")[1])
    pi = runs[runs["initial.pose.yaw"] > 3.1].sort_values("controller.jacobian")
    for ax, (_, run) in zip(axes, pi.iterrows(), strict=True):
        notes = [t.get_text() for t in ax.texts if "singular" in t.get_text()]
        assert bool(notes) == (run["status"] == "singular" and run["steps"] == 0)
    assert any(t.get_text().startswith("singular at the start") for ax in axes for t in ax.texts)
    _, fig = _plots(results, "chaumette_rotation")["min_depth"]
    (ax,) = _visible(fig)
    assert ax.get_ylabel().startswith("smallest point depth (m)")
    desired = next(ln for ln in ax.lines if ln.get_label() == "desired")
    assert desired.get_ydata()[-1] < 0 < desired.get_ydata()[0]  # the dive through the target


def test_focal_lengths_are_drawn_in_millimetres():
    import pandas as pd

    from vsexp.report.frame import in_mm, label

    assert label("camera.f") == "camera.f (mm)" and label("model.f") == "model.f (mm)"
    frame = pd.DataFrame({"model.f": [0.0064, 0.008], "steps": [1, 2]})
    assert in_mm(frame)["model.f"].tolist() == pytest.approx([6.4, 8.0])
    assert frame["model.f"].tolist() == [0.0064, 0.008]  # the stored frame is left as it is


def test_facets_share_their_axes(results):
    exp, frame = _loaded(results, "plots_zip")
    p = plotspec.parse_plot({"kind": "line", "x": "noise.sigma", "y": "final_err_px",
                             "facet": "controller.jacobian & controller.gain"}, "plot")
    axes = _visible(draw_plot(p, frame, exp))
    assert len(axes) == 3
    assert len({ax.get_ylim() for ax in axes}) == 1 and len({ax.get_xlim() for ax in axes}) == 1
    tops = [max(ln.get_ydata().max() for ln in ax.lines) for ax in axes]
    assert all(t <= axes[0].get_ylim()[1] for t in tops)


def test_an_infinite_value_off_a_number_axis_is_named_in_the_title(tmp_path):
    import pandas as pd

    frame = pd.DataFrame({"controller.vmax": [0.1, 0.1, np.inf, np.inf],
                          "steps": [30, 32, 12, 14], "status": ["converged"] * 4,
                          "episode_id": list("abcd")})
    p = plotspec.parse_plot({"kind": "band", "x": "controller.vmax", "y": "steps"}, "plot")
    fig = draw_plot(p, frame)
    title = " ".join(fig._suptitle.get_text().split())  # wrapped to the figure's width
    assert "controller.vmax = inf (2 episodes) lies off this axis" in title
    p = plotspec.parse_plot({"kind": "bars", "x": "controller.vmax", "y": "steps"}, "plot")
    assert "off this axis" not in draw_plot(p, frame)._suptitle.get_text()  # a category


def test_every_episode_panel_keeps_its_labels_to_itself(results):
    exp, frame = _loaded(results, "plots_grid")
    fig = episode_figure(exp, frame["episode_id"].iloc[0])
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [ax.get_tightbbox(renderer) for ax in fig.get_axes()]
    assert len(boxes) == 7  # six panels, the pose panel two axes
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not _overlap(a, b)


@pytest.mark.parametrize("name", ["plots_grid", "plots_domain", "plots_zip", "plots_random"])
def test_figures_from_the_columns_they_need_are_those_from_every_column(results, name, tmp_path,
                                                                         monkeypatch):
    from vsexp.report import render

    lean = render.render_experiment(name, tmp_path / "lean", results=results)
    exp = data.load(name, results, render.figure_columns(
        data.checked_manifest(name, results),
        schema_frame(name, results, data.checked_manifest(name, results))))
    assert exp.traces is None and "episode_id" in exp.runs.attrs["unread"]
    assert "star_u" not in exp.runs and "message" not in exp.runs
    monkeypatch.setattr(render, "figure_columns", lambda *_: None)  # every column, as before
    full = render.render_experiment(name, tmp_path / "full", results=results)
    assert lean.written and not lean.failed and not full.failed
    assert [p.name for p in lean.written] == [p.name for p in full.written]
    for a, b in zip(lean.written, full.written, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


def test_plot_reads_a_where_column_it_does_not_draw(results, tmp_path):
    exp, frame = _loaded(results, "plots_random")
    cut = float(frame["final_enorm"].median())
    p = plotspec.parse_plot({"kind": "scatter", "x": "initial.pose.x", "y": "initial.pose.y",
                             "where": f"final_enorm < {cut!r} AND \"initial.pose.yaw\" > -9"},
                            "plot")
    out = tmp_path / "p.png"
    r = _cli("plot", "plots_random", "--kind", "scatter", "--x", "initial.pose.x", "--y",
             "initial.pose.y", "--where", p.where, "--results", results, "--out", out)
    assert r.exit_code == 0, r.output
    import matplotlib as mpl

    from vsexp.plot import draw
    from vsexp.report.render import save

    with mpl.rc_context(draw.STYLE):
        full = save(draw_plot(p, frame, exp), tmp_path / "full.png", "png")
    assert out.read_bytes() == full.read_bytes()
    lean = data.load("plots_random", results, data.needed(
        exp.manifest, data.plot_columns(p), p.where, plot_frame(exp.runs, exp.manifest).columns))
    assert {"final_enorm", "initial.pose.yaw"} <= set(lean.runs.columns)
    assert "initial.pose" not in lean.runs and "steps" not in lean.runs  # parts only
