"""`vsexp report` on real stored results: the chapter's experiments, their figures and the page.

The chapter experiments are small (one to six episodes each), so the session fixture runs every
one of them through the CLI into a temporary result database, exactly as `make figures` does, and
each run's exit code checks its [expect] table. The figure tests then inspect the matplotlib
objects each generator returns (panels, artists, labels), and the CLI tests the files and the
errors a user sees when results are missing, partial or lack a history.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from vsexp.cli import main
from vsexp.common.errors import VsexpError
from vsexp.geometry import se3
from vsexp.report import REGISTRY, data, names, page, resolve
from vsexp.store import store

CHAPTER = Path(__file__).resolve().parent.parent / "experiments" / "chapter"
TOMLS = sorted(CHAPTER.glob("*.toml"))
NEEDED = sorted({n for f in REGISTRY.values() for n in f.needs})


def _cli(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


@pytest.fixture(scope="session")
def chapter_runs(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """Every chapter experiment run into one result database: (folder, {file: failure})."""
    root = tmp_path_factory.mktemp("results")
    failures = {}
    for toml in TOMLS:
        r = _cli("run", str(toml), "--results", str(root), "--workers", "1", "--quiet")
        if r.exit_code != 0:
            failures[toml.name] = f"exit {r.exit_code}:\n{r.output}"
    return root, failures


@pytest.fixture(scope="session")
def results(chapter_runs) -> Path:
    return chapter_runs[0]


@pytest.fixture(scope="session")
def loaded(results) -> dict[str, data.Experiment | VsexpError]:
    out: dict[str, data.Experiment | VsexpError] = {}
    for n in NEEDED:
        try:
            out[n] = data.load(n, results)
        except VsexpError as e:
            out[n] = e
    return out


def _draw(name: str, loaded: dict[str, data.Experiment | VsexpError]):
    spec = REGISTRY[name]
    exps = [loaded[n] for n in spec.needs]
    for e in exps:
        if isinstance(e, VsexpError):
            pytest.fail(f"{name}: {e}")
    return spec.draw(*exps)


def _axes2d(fig):
    return [ax for ax in fig.get_axes() if ax.name != "3d"]


def _image_axes(fig):
    return [ax for ax in _axes2d(fig) if ax.get_xlabel() == "u (pixels)"]


def _has_bounds(ax, width=1024, height=1024) -> bool:
    return any(isinstance(p, Rectangle) and p.get_width() == width and p.get_height() == height
               for p in ax.patches)


def _markers(ax, marker: str) -> int:
    """Number of points drawn with `marker` and no connecting line."""
    return sum(len(ln.get_xdata()) for ln in ax.lines
               if ln.get_marker() == marker and ln.get_linestyle() in ("None", "none", ""))


def _legend(ax) -> list[str]:
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg else []


def _panel_letters(fig) -> list[str]:
    return sorted(ax.get_title(loc="left") for ax in fig.get_axes() if ax.get_title(loc="left"))


# --- the experiments ---------------------------------------------------------------------------

def test_every_needed_experiment_has_a_file_named_after_it():
    stems = {p.stem for p in TOMLS}
    assert {n.removeprefix("ch15_") for n in NEEDED} <= stems
    for p in TOMLS:
        text = p.read_text()
        assert re.search(r'^name = "ch15_', text, re.M), p.name
        assert "[expect]" in text, f"{p.name} has no expectations"
        assert "Fig. 15." in text, f"{p.name} does not say which figure it rebuilds"


def test_chapter_experiments_meet_their_expectations(chapter_runs):
    _, failures = chapter_runs
    assert not failures, "\n".join(f"{k} {v}" for k, v in failures.items())


def test_chapter_experiments_ran_complete(results):
    for name in NEEDED:
        m = json.loads((results / name / "manifest.json").read_text())
        assert m["state"] == "complete", name


def test_chapter_claims_hold_in_the_stored_runs(loaded):
    """The claims the figures illustrate, read back from the stored runs."""
    pbvs_wide = loaded["ch15_pbvs_wide"].runs.iloc[0]
    ibvs_wide = loaded["ch15_ibvs_wide"].runs.iloc[0]
    assert pbvs_wide.first_left_image >= 0 and ibvs_wide.first_left_image == -1
    depth = loaded["ch15_ibvs_depth"]
    z1, z10 = (depth.run(depth.episode(controller__depth=z)) for z in (1.0, 10.0))
    assert z1.final_enorm > 5 * z10.final_enorm  # Z = 1 "much slower" than Z = 10
    rot = loaded["ch15_ibvs_rotation"].runs.sort_values("retreat")
    assert list(rot.status) == ["converged", "max_iter"]
    assert 0.05 < rot.retreat.iloc[0] < 1.0 and rot.retreat.iloc[1] > 5.0


def _bend(exp: data.Experiment, ep: str) -> np.ndarray:
    """Per point: largest distance of its image path from the straight chord, over the chord."""
    uv = exp.trace(ep).uv
    a, d = uv[0], uv[-1] - uv[0]
    length = np.linalg.norm(d, axis=1)
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / length[:, None]
    return np.abs(np.einsum("kni,ni->kn", uv - a, normal)).max(axis=0) / length


def test_ibvs_paths_are_nearly_straight_pbvs_and_wrong_depths_curve(loaded):
    """Figs. 15.5, 15.8, 15.10, 15.12: "an almost straight-line path in the image" for IBVS,
    "a curved path" for PBVS, and "no longer straight" with a wrong constant depth."""
    ibvs, pbvs, depth = loaded["ch15_ibvs"], loaded["ch15_pbvs"], loaded["ch15_ibvs_depth"]
    straight = _bend(ibvs, ibvs.only_episode())
    assert straight.max() < 0.1
    assert _bend(pbvs, pbvs.only_episode()).min() > straight.max()
    for z in (1.0, 10.0):
        assert _bend(depth, depth.episode(controller__depth=z)).max() > 2 * straight.max()
    wide = loaded["ch15_ibvs_wide"]
    assert _bend(wide, wide.only_episode()).max() < 0.02  # tiny gain: straight lines


def _heading(exp: data.Experiment, k: int) -> np.ndarray:
    """Per point: cosine between step k's image motion and the direction to its goal."""
    ep = exp.only_episode()
    uv, goal = exp.trace(ep).uv, exp.pstar(ep)
    d, g = uv[k + 1] - uv[k], goal - uv[k]
    return (d * g).sum(axis=1) / np.linalg.norm(d, axis=1) / np.linalg.norm(g, axis=1)


def test_desired_points_are_the_ones_the_engine_stored(tmp_path):
    """The report draws the desired image points the engine computed (the runs' star_u,
    star_v), not a projection of its own: with target.subset the law servoes on 4 of the 9
    grid points, and the report's desired points are those 4, where their paths end."""
    path = tmp_path / "subset.toml"
    path.write_text('name = "subset"\n[target]\nn = 3\nsubset = "first"\nsubset_size = 4\n'
                    '[record]\nhistory = "full"\n')
    r = _cli("run", str(path), "--results", str(tmp_path / "res"), "--workers", "1", "--quiet")
    assert r.exit_code == 0, r.output
    exp = data.load("subset", tmp_path / "res")
    ep = exp.only_episode()
    uv, pstar, row = exp.trace(ep).uv, exp.pstar(ep), exp.run(ep)
    assert pstar.shape == uv.shape[1:] == (4, 2)
    np.testing.assert_array_equal(pstar, np.column_stack([row["star_u"], row["star_v"]]))
    assert row["status"] == "converged" and np.abs(uv[-1] - pstar).max() < 1.0
    assert exp.target_points(ep).shape == (9, 3)  # the world view draws the whole target


def test_desired_points_of_a_table_without_them_say_so(loaded):
    exp = loaded["ch15_ibvs"]
    bare = data.Experiment(exp.name, exp.manifest, exp.runs.drop(columns=["star_v"]),
                           exp.traces)
    with pytest.raises(VsexpError, match="stores no desired image points \\(star_v\\)"):
        bare.pstar()


def test_depth_estimate_rises_fast_and_features_first_go_astray(loaded):
    """Fig. 15.11: the estimate "was initially zero ... but it has risen rapidly and then
    tracked the actual goal depth", and "the features initially move in the wrong direction";
    with the true depth they do not."""
    est = loaded["ch15_ibvs_depthest"]
    tr = est.trace(est.only_episode())
    depth0 = est.value("controller.depth0")
    assert np.all(tr.z_est[0] == depth0)  # starts where configured ...
    assert np.all(tr.z_est[0] < 0.05 * tr.z_true[0])  # ... which is near the text's zero
    assert np.all(tr.z_est[8] > 0.8 * tr.z_true[8])  # risen within a few steps
    rel = np.abs(tr.z_est[15:] / tr.z_true[15:] - 1)
    assert rel.max() < 0.03  # and tracks the true depth from then on
    assert _heading(est, 0).min() < 0  # a feature first moves away from its goal
    assert _heading(loaded["ch15_ibvs"], 0).min() > 0.8


@pytest.mark.parametrize("depth0", [0.1, 0.3, 1.0, 10.0])
def test_depth_estimator_starts_where_configured_and_tracks(depth0):
    """From any positive start, small or large, the estimate is the configured depth at step 0,
    within 20% of the truth by step 10 and within 3% from step 20 to convergence."""
    from vsexp import IBVS, CentralCamera
    from vsexp.geometry.targets import mkgrid

    r = IBVS(CentralCamera(), pose0=se3.trans(1, 1, -3) @ se3.rz(0.6), P=mkgrid(2, 0.5),
             pstar=[[312, 312], [312, 712], [712, 712], [712, 312]], depth="estimate",
             depth0=depth0, motion="delta").run()
    z_est, z_true = r.history["z_est"], r.history["z_true"]
    assert r.status == "converged"
    assert np.all(z_est[0] == depth0)
    assert np.all(np.abs(z_est[10] / z_true[10] - 1) < 0.2)
    assert np.abs(z_est[20:] / z_true[20:] - 1).max() < 0.03


@pytest.mark.parametrize("value", ["0", "inf"])
def test_depth_zero_or_infinite_start_is_refused(tmp_path, value):
    """Neither form of the text's zero can start the estimator (docs/errata.md): depth 0 and
    inverse depth 0 are refused in one line naming the key, and nothing is stored."""
    r = _cli("run", str(CHAPTER / "ibvs_depthest.toml"), "--results", str(tmp_path),
             "--quiet", "--set", f"controller.depth0={value}")
    assert r.exit_code == 2 and "controller.depth0" in r.output, r.output
    assert "Traceback" not in r.output and not (tmp_path / "ch15_ibvs_depthest").exists()


def test_target_at_z3_would_not_reproduce_the_chapter(tmp_path):
    """Why the experiments put the target at Z = 0 (docs/errata.md): at the text's Z = 3 no PBVS
    feature leaves the image in Fig. 15.12a and the 1 rad run of Fig. 15.13 does not retreat."""
    res = tmp_path / "z3"
    for toml in ("pbvs_wide.toml", "ibvs_rotation.toml"):
        r = _cli("run", str(CHAPTER / toml), "--results", str(res), "--workers", "1", "--quiet",
                 "--set", "target.pose=SE3(0,0,3)")
        assert r.exit_code == 1 and "FAIL" in r.output, r.output  # the chapter's claims fail
    pbvs = data.load("ch15_pbvs_wide", res).runs.iloc[0]
    assert pbvs.first_left_image == -1
    rot = data.load("ch15_ibvs_rotation", res)
    one_rad = next(ep for ep in rot.runs.episode_id
                   if abs(float(se3.rotation_angle(rot.pose("initial.pose", ep))) - 1) < 1e-9)
    assert rot.run(one_rad).retreat == 0.0


# --- registry ------------------------------------------------------------------------------

def test_registry_names_every_chapter_figure_in_order():
    assert names() == ["fig15_4", "fig15_5", "fig15_6", "fig15_7a", "fig15_7b", "fig15_7c",
                       "fig15_7d", "fig15_7e", "fig15_7f", "fig15_8", "fig15_10", "fig15_11",
                       "fig15_12", "fig15_13", "fig15_14", "fig15_15"]
    for spec in REGISTRY.values():
        assert spec.caption and spec.needs


def test_resolve_accepts_book_numbers_and_figure_groups():
    assert resolve(["15.5"]) == ["fig15_5"]
    assert resolve(["fig15_8.png", "15.5"]) == ["fig15_8", "fig15_5"]
    assert resolve(["15.7"]) == [f"fig15_7{c}" for c in "abcdef"]
    with pytest.raises(VsexpError, match=r"unknown figure '15\.9'"):
        resolve(["15.9"])


# --- each generator --------------------------------------------------------------------------

def test_fig15_4_world_view_and_camera_view(loaded):
    fig = _draw("fig15_4", loaded)
    ax3 = [ax for ax in fig.get_axes() if ax.name == "3d"]
    assert len(ax3) == 1 and ax3[0].get_zlabel() == "z (m)"
    assert {"target points", "initial camera", "camera path"} <= set(_legend(ax3[0]))
    (img,) = _image_axes(fig)
    assert _has_bounds(img) and _markers(img, "*") == 4
    assert img.get_ylim()[0] > img.get_ylim()[1]  # v grows downward, as the camera sees it
    assert _panel_letters(fig) == ["(a)", "(b)"]


def test_fig15_5_pbvs_paths_velocity_pose(loaded):
    fig = _draw("fig15_5", loaded)
    (img,) = _image_axes(fig)
    assert _has_bounds(img)
    assert _markers(img, "o") == 4 and _markers(img, "*") == 4
    assert {"initial", "desired", "image bounds"} <= set(_legend(img))
    ylabels = [ax.get_ylabel() for ax in _axes2d(fig)]
    assert ylabels == ["v (pixels)", "velocity (m/step, rad/step)", "position (m)",
                       "orientation (rad)"]
    vel = _axes2d(fig)[1]
    assert len(vel.lines) == 6 and _legend(vel)[0] == "$v_x$"
    assert _panel_letters(fig) == ["(a)", "(b)", "(c)"]
    # The paths end at the desired positions: PBVS converged onto them.
    paths = [ln for ln in img.lines if len(ln.get_xdata()) > 10]
    assert len(paths) == 4
    ends = np.array([[ln.get_xdata()[-1], ln.get_ydata()[-1]] for ln in paths])
    pstar = loaded["ch15_pbvs"].pstar()
    assert np.abs(np.sort(ends, axis=0) - np.sort(pstar, axis=0)).max() < 2.0


def test_fig15_6_initial_red_desired_blue_with_arrows(loaded):
    fig = _draw("fig15_6", loaded)
    (ax,) = _image_axes(fig)
    colours = {ln.get_label(): ln.get_color() for ln in ax.lines}
    assert colours["initial view"] == "tab:red" and colours["desired view"] == "tab:blue"
    assert len([t for t in ax.texts if t.arrow_patch is not None]) == 4
    assert _markers(ax, "o") == 4 and _markers(ax, "*") == 4 and _has_bounds(ax)


@pytest.mark.parametrize("letter", list("abcdef"))
def test_fig15_7_flow_fields(loaded, letter):
    fig = _draw(f"fig15_7{letter}", loaded)
    (ax,) = _image_axes(fig)
    assert _has_bounds(ax) and ax.get_title(loc="left") == f"({letter})"
    (quiver,) = ax.collections
    U, V = quiver.U, quiver.V
    assert len(U) == 81  # a 9 x 9 grid
    if letter == "a":  # moving the camera right moves every point left
        assert np.all(U < 0) and np.allclose(V, 0)
    if letter == "e":  # z translation radiates from the principal point
        uv = quiver.get_offsets()
        radial = (uv[:, 0] - 512) * U + (uv[:, 1] - 512) * V
        assert np.all(radial >= -1e-9)


def test_fig15_7c_long_focal_length_flow_is_nearly_translation(loaded):
    """Column five tends to a multiple of column one as f grows: c is closer to a than d."""
    def direction(letter):
        (ax,) = _image_axes(_draw(f"fig15_7{letter}", loaded))
        q = ax.collections[0]
        d = np.stack([q.U, q.V], axis=1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    a = direction("a")
    assert np.abs(direction("c") - a).max() < np.abs(direction("d") - a).max()


def test_fig15_8_four_panels(loaded):
    fig = _draw("fig15_8", loaded)
    assert _panel_letters(fig) == ["(a)", "(b)", "(c)", "(d)"]
    labels = [ax.get_ylabel() for ax in _axes2d(fig)]
    assert labels == ["v (pixels)", "velocity (m/step, rad/step)", "position (m)",
                      "orientation (rad)", "Jacobian condition number"]
    cond = _axes2d(fig)[-1].lines[0].get_ydata()
    assert cond[-1] < cond[0]  # "decreases over the motion"


def test_fig15_10_depth_1_and_10(loaded):
    fig = _draw("fig15_10", loaded)
    imgs = _image_axes(fig)
    assert [ax.get_title() for ax in imgs] == ["image-plane motion, Z = 1 m",
                                               "image-plane motion, Z = 10 m"]
    assert all(_has_bounds(ax) and _markers(ax, "o") == 4 for ax in imgs)
    assert _panel_letters(fig) == ["(a)", "(b)", "(c)", "(d)"]


def test_fig15_11_estimate_and_truth_apart_at_print_size(loaded):
    """Truth thin black solid on top; estimates thick dashed, one colour per point, the colour
    of that point's path in panel a; a legend names both; the start is marked."""
    from matplotlib.colors import to_rgba

    fig = _draw("fig15_11", loaded)
    paths, ax = _axes2d(fig)
    assert ax.get_ylabel() == "depth (m)"
    drawn = [ln for ln in ax.lines if len(ln.get_xdata())]
    solid = [ln for ln in drawn if ln.get_linestyle() == "-"]
    dashed = [ln for ln in drawn if ln.get_linestyle() == "--"]
    assert len(solid) == 4 and len(dashed) == 4
    assert {to_rgba(ln.get_color()) for ln in solid} == {to_rgba("black")}
    assert min(ln.get_linewidth() for ln in dashed) >= 2.5 * max(ln.get_linewidth()
                                                                   for ln in solid)
    assert min(ln.get_zorder() for ln in solid) > max(ln.get_zorder() for ln in dashed)
    path_colors = [to_rgba(ln.get_color()) for ln in paths.lines
                   if ln.get_linestyle() == "-" and len(ln.get_xdata()) > 10]
    assert [to_rgba(ln.get_color()) for ln in dashed] == path_colors
    assert len(set(path_colors)) == 4
    assert _legend(ax) == ["estimate, point 1", "estimate, point 2", "estimate, point 3",
                           "estimate, point 4", "true depth"]
    assert sorted(t.get_text() for t in paths.texts) == ["1", "2", "3", "4"]
    assert [t.get_text() for t in ax.texts] == ["estimate starts at 0.1 m"]
    true_end = np.array([ln.get_ydata()[-1] for ln in solid])
    est_end = np.array([ln.get_ydata()[-1] for ln in dashed])
    assert np.allclose(est_end, true_end, rtol=0.05)  # the estimate tracks the true depth
    assert "initially zero" in REGISTRY["fig15_11"].caption


def test_fig15_12_pbvs_leaves_the_image_ibvs_does_not(loaded):
    fig = _draw("fig15_12", loaded)
    a, b = _image_axes(fig)
    assert (a.get_title(), b.get_title()) == ("PBVS", "IBVS")

    def outside(ax):
        pts = np.concatenate([np.c_[ln.get_xdata(), ln.get_ydata()] for ln in ax.lines
                              if ln.get_linestyle() == "-" and len(ln.get_xdata()) > 10])
        return np.any((pts < 0) | (pts > 1024))

    assert outside(a) and not outside(b)
    assert a.get_ylim()[0] > 1024  # the view grew to show where the features went


def _distance_to_line(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of point p (2,) from the lines through a and b (N, 2) each."""
    d = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    r = p - a
    return np.abs(r[:, 0] * d[:, 1] - r[:, 1] * d[:, 0])


def test_fig15_13_image_paths_beside_camera_pose(loaded):
    """The book's layout: (a) image-plane paths and (b) camera pose for 1 rad, (c) and (d) for
    π rad. At π rad the paths all pass through the principal point, which is marked; the
    camera retreats at 1 rad and comes back, and at π rad runs away."""
    fig = _draw("fig15_13", loaded)
    assert _panel_letters(fig) == ["(a)", "(b)", "(c)", "(d)"]
    axes = _axes2d(fig)
    assert [ax.get_ylabel() for ax in axes] == ["v (pixels)", "position (m)",
                                                "orientation (rad)"] * 2
    img_1, pos_1, _, img_pi, pos_pi, _ = axes
    assert img_1.get_title() == "image plane, 1 rad"
    assert img_pi.get_title() == "image plane, π rad"
    assert [ax.get_title() for ax in (pos_1, pos_pi)] == ["camera pose, 1 rad",
                                                          "camera pose, π rad"]
    for img in (img_1, img_pi):
        pp = [ln for ln in img.lines if ln.get_label() == "principal point"]
        assert len(pp) == 1 and pp[0].get_marker() == "+"
        assert (pp[0].get_xdata()[0], pp[0].get_ydata()[0]) == (512, 512)
        assert "principal point" in _legend(img) and _has_bounds(img)
        assert _markers(img, "o") == 4 and _markers(img, "*") == 4

    def paths(img):
        return [np.c_[ln.get_xdata(), ln.get_ydata()] for ln in img.lines
                if ln.get_linestyle() == "-" and len(ln.get_xdata()) > 5]

    centre = np.array([512.0, 512.0])
    pi_paths = paths(img_pi)
    assert len(pi_paths) == 4
    start = np.array([p[0] for p in pi_paths])
    end = np.array([p[-1] for p in pi_paths])
    # straight lines through the principal point, travelled towards it
    assert np.all(_distance_to_line(centre, start, end) < 2.0)
    assert np.all(np.linalg.norm(end - centre, axis=1) < np.linalg.norm(start - centre, axis=1))
    one_paths = paths(img_1)
    assert len(one_paths) == 4  # 1 rad: the paths miss the principal point by far
    assert np.all(_distance_to_line(centre, np.array([p[0] for p in one_paths]),
                                    np.array([p[-1] for p in one_paths])) > 50)
    z_1rad = next(ln for ln in pos_1.lines if ln.get_label() == "z").get_ydata()
    z_pi = next(ln for ln in pos_pi.lines if ln.get_label() == "z").get_ydata()
    assert z_1rad.min() < z_1rad[0] - 0.05 and abs(z_1rad[-1] - z_1rad[0]) < 0.01
    assert np.all(np.diff(z_pi) < 0) and z_pi[-1] < -5
    # the orientation panels read as their titles: a yaw of 1 rad, and of +π (not −π)
    rot_1, rot_pi = axes[2], axes[5]
    yaw = {ax: next(ln for ln in ax.lines if ln.get_label() == "yaw").get_ydata()
           for ax in (rot_1, rot_pi)}
    assert yaw[rot_1][0] == pytest.approx(1.0) and yaw[rot_pi][0] == pytest.approx(np.pi)


def test_fig15_14_current_solid_desired_dashed(loaded):
    fig = _draw("fig15_14", loaded)
    (ax,) = _image_axes(fig)
    dashed = [ln for ln in ax.lines if ln.get_linestyle() == "--"]
    current = [ln for ln in ax.lines if ln.get_linestyle() == "-" and ln.get_color() != "0.7"]
    assert len(dashed) == 3 and len(current) == 3
    assert {"current lines", "desired lines"} <= set(_legend(ax)) and _has_bounds(ax)


def test_fig15_15_image_plane_and_world_view(loaded):
    fig = _draw("fig15_15", loaded)
    (img,) = _image_axes(fig)
    assert _markers(img, "*") == 10 and "demanded (*)" in _legend(img)
    ax3 = [ax for ax in fig.get_axes() if ax.name == "3d"]
    assert len(ax3) == 1
    assert _panel_letters(fig) == ["(a)", "(b)"]


def test_line_clipping_stays_inside_the_image():
    from matplotlib.figure import Figure

    from vsexp.plot.draw import image_line

    ax = Figure().add_subplot()
    image_line(ax, np.array([100.0, 100.0]), np.array([200.0, 150.0]), 1024, 1024, "k")
    (ln,) = ax.lines
    xy = np.c_[ln.get_xdata(), ln.get_ydata()]
    assert np.all((xy >= -1e-9) & (xy <= 1024 + 1e-9))
    assert isinstance(ln, Line2D) and np.ptp(xy[:, 0]) > 1000  # spans the image


# --- the command and the page ----------------------------------------------------------------

def test_report_all_writes_every_figure_and_the_page(results, tmp_path):
    out = tmp_path / "figs"
    r = _cli("report", "--all", "--results", str(results), "--out", str(out))
    assert r.exit_code == 0, r.output
    for n in names():
        f = out / f"{n}.png"
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", n
    index = (results / "index.html").read_text()
    assert f"wrote {results / 'index.html'}" in r.output
    for n in NEEDED:
        assert f'<h2 id="{n}">' in index
    srcs = re.findall(r'<img [^>]*src="([^"]+)"', index)  # files beside the page, relative
    assert len(srcs) == len(names()) and "data:" not in index
    assert all((results / s).resolve() == (out / Path(s).name).resolve() for s in srcs)
    assert "FAILED" not in index and "Could not check" not in index
    assert "expectations hold" in index and "Experiment file" in index
    assert "The chapter's 16 figures</summary>" in index and "not drawn" not in index
    assert not re.search(r"(src|href)=[\"']https?:", index)  # no network


def test_report_svg_of_one_figure_group(results, tmp_path):
    r = _cli("report", "15.7", "--format", "svg", "--results", str(results),
             "--out", str(tmp_path))
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"fig15_7{c}.svg" for c in "abcdef"]
    assert (tmp_path / "fig15_7a.svg").read_text().lstrip().startswith("<?xml")


def test_same_results_give_identical_files(results, tmp_path):
    for d in ("one", "two"):
        assert _cli("report", "15.5", "--results", str(results), "--out",
                    str(tmp_path / d)).exit_code == 0
    one, two = (tmp_path / d / "fig15_5.png" for d in ("one", "two"))
    assert one.read_bytes() == two.read_bytes()


def test_missing_results_give_a_clear_error(tmp_path):
    r = _cli("report", "15.5", "--results", str(tmp_path), "--out", str(tmp_path / "f"))
    assert r.exit_code == 2
    assert "no stored results for experiment 'ch15_pbvs'" in r.output
    assert "vsexp run experiments/chapter/pbvs.toml" in r.output
    assert "Traceback" not in r.output
    assert not (tmp_path / "f" / "fig15_5.png").exists()


def test_missing_results_name_a_file_that_exists_from_any_folder(tmp_path, monkeypatch):
    """Run from a folder outside the repository, the suggested command names the shipped
    experiment file by a path that works from there (absolute), not the repository path."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    r = _cli("report", "15.13", "--results", str(tmp_path / "r"), "--out", str(tmp_path / "f"))
    assert r.exit_code == 2
    suggested = re.search(r"`vsexp run (\S+) --results ", r.output).group(1)
    assert Path(suggested).is_absolute() and Path(suggested).is_file()
    assert Path(suggested) == CHAPTER / "ibvs_rotation.toml"
    monkeypatch.chdir(CHAPTER.parent)  # from experiments/: relative to it
    r = _cli("report", "15.13", "--results", str(tmp_path / "r"), "--out", str(tmp_path / "f"))
    assert f"`vsexp run chapter/ibvs_rotation.toml --results {tmp_path / 'r'}`" in r.output


def test_a_suggested_run_keeps_the_results_folder(tmp_path, monkeypatch):
    """`vsexp report 15.10 --results X` without the chapter experiment: the command it suggests
    stores into X (a bare `vsexp run FILE` would store into ./results, and the report would
    still not find it); the default folder is not spelt out."""
    r = _cli("report", "15.10", "--results", str(tmp_path / "X"))
    assert r.exit_code == 2
    assert re.search(rf"`vsexp run \S+ibvs_depth.toml --results {tmp_path / 'X'}`", r.output)
    monkeypatch.chdir(tmp_path)  # the default folder, ./results, holds nothing here
    assert re.search(r"`vsexp run \S+ibvs_depth.toml`", _cli("report", "15.10").output)


def test_incomplete_results_name_a_file_that_exists_from_here(results, tmp_path, monkeypatch):
    """A run started with a relative path, reported on from elsewhere: the message's path
    leads to the file from where the user now stands."""
    copy = tmp_path / "res"
    shutil.copytree(results / "ch15_ibvs", copy / "ch15_ibvs")
    mpath = copy / "ch15_ibvs" / "manifest.json"
    m = json.loads(mpath.read_text())
    m["experiment_file"] = "experiments/chapter/ibvs.toml"
    next(iter(m["chunks"].values()))["state"] = "pending"
    mpath.write_text(json.dumps(m))
    monkeypatch.chdir(tmp_path)
    r = _cli("report", "fig15_8", "--results", str(copy), "--out", str(tmp_path / "f"))
    assert r.exit_code == 2
    suggested = re.search(r"rerun `vsexp run (\S+) --results ", r.output).group(1)
    assert Path(suggested) == CHAPTER / "ibvs.toml"


def test_incomplete_results_give_a_clear_error(results, tmp_path):
    copy = tmp_path / "res"
    shutil.copytree(results / "ch15_ibvs", copy / "ch15_ibvs")
    mpath = copy / "ch15_ibvs" / "manifest.json"
    m = json.loads(mpath.read_text())
    for c in m["chunks"].values():
        c["state"] = "pending"
    m["state"] = "partial"
    mpath.write_text(json.dumps(m))
    r = _cli("report", "fig15_8", "--results", str(copy), "--out", str(tmp_path / "f"))
    assert r.exit_code == 2
    assert "results for experiment 'ch15_ibvs' are incomplete (1 of 1 chunks not done" in r.output
    assert re.search(r"vsexp run \S*experiments/chapter/ibvs.toml", r.output)


def test_results_without_history_say_how_to_record_it(tmp_path):
    res = tmp_path / "res"
    r = _cli("run", str(CHAPTER / "ibvs.toml"), "--results", str(res), "--workers", "1",
             "--quiet", "--set", "record.history=none")
    assert r.exit_code == 0, r.output
    r = _cli("report", "15.6", "--results", str(res), "--out", str(tmp_path / "f"))
    assert r.exit_code == 2
    assert 'history = "full"' in r.output and "ch15_ibvs" in r.output


def test_limited_runs_are_refused(tmp_path):
    res = tmp_path / "res"
    r = _cli("run", str(CHAPTER / "ibvs_depth.toml"), "--results", str(res), "--workers", "1",
             "--quiet", "--limit", "1")
    # --limit 1 keeps episode 0 (depth 1) alone: both comparisons along the depth fail
    assert r.exit_code == 1, r.output
    assert "1 of 3 expectations hold, 2 failed" in r.output
    r = _cli("report", "15.10", "--results", str(res), "--out", str(tmp_path / "f"))
    assert r.exit_code == 2 and "--limit subset" in r.output


def test_report_needs_a_name_or_all(tmp_path):
    r = _cli("report", "--results", str(tmp_path))
    assert r.exit_code == 2 and "--all" in r.output
    r = _cli("report", "--list")
    assert r.exit_code == 0 and "fig15_12   ch15_pbvs_wide, ch15_ibvs_wide" in r.output
    assert "Examples" in _cli("report", "--help").output


def test_page_marks_missing_experiments(tmp_path):
    html = page.build(tmp_path, tmp_path / "figures")
    assert "10 of the chapter's 10 experiments are not stored here" in html
    assert f"<code>vsexp run experiments/chapter/pbvs.toml --results {tmp_path}</code>" in html
    assert "<h2 " not in html  # one line, not a section per missing experiment


DEPTH_SWEEP = """
name = "depth_unsorted"
description = "Depths in an order that is not sorted."
seed = 2

[target]
type = "grid"
n = 2
side = 0.5
pose = "SE3()"

[controller]
type = "ibvs"
niter = 60
motion = "delta"

[initial]
pose = "SE3(0,0,-1)*SE3.Rz(1)"

[desired]
pstar = [[312, 312], [312, 712], [712, 712], [712, 312]]

[sweep.grid]
"controller.depth" = ["true", 1.0, 10.0]
"""


def test_page_summary_rows_hold_their_own_groups_numbers(tmp_path):
    """Each row's numbers come from that row's episodes, whatever the sweep's order."""
    toml = tmp_path / "depth_unsorted.toml"
    toml.write_text(DEPTH_SWEEP)
    res = tmp_path / "res"
    r = _cli("run", str(toml), "--results", str(res), "--workers", "1", "--quiet")
    assert r.exit_code == 0, r.output
    runs, _ = store.load("depth_unsorted", results=res)
    table = page.summary(runs, ["controller.depth"])
    assert list(table["controller.depth"]) == ["true", "1.0", "10.0"]  # the sweep's order
    retreats = runs.groupby("controller.depth")["retreat"].max()
    assert retreats.nunique() == 3  # the test can tell the rows apart
    for _, row in table.iterrows():
        mine = runs[runs["controller.depth"] == row["controller.depth"]]
        assert row["retreat_max"] == mine["retreat"].max(), row["controller.depth"]
        assert row["min_depth"] == mine["min_depth"].min()
        assert row["n_left_image"] == (mine["first_left_image"] >= 0).sum()
        assert row["steps_med"] == mine["steps"].median()


def test_page_links_pdf_figures_relative_to_itself(tmp_path):
    res = tmp_path / "res"
    r = _cli("run", str(CHAPTER / "ibvs_rotation.toml"), "--results", str(res), "--workers", "1",
             "--quiet")
    assert r.exit_code == 0, r.output
    r = _cli("report", "15.13", "--format", "pdf", "--index", "--results", str(res))
    assert r.exit_code == 0, r.output
    html = (res / "index.html").read_text()
    href = re.search(r'<a href="([^"]+\.pdf)">', html).group(1)
    assert (res / href).is_file() and href == "figures/fig15_13.pdf"


DOMAIN = '''
name = "domain_small"
description = """A small convergence domain: rotations about the optical axis,
hard-wrapped as a TOML file is,
and starts off to the side.

- a first point of a list
  that wraps onto a second line
- a second point
"""
[controller]
type = "ibvs"
gain = 0.1
eterm = 0.5
niter = 150
[initial]
pose = "SE3(0,0,-1.5)"
[sweep.grid]
"initial.pose.yaw" = [0.0, 0.5, 1.0, 1.5, 3.1416]
"initial.pose.x" = [0.0, 0.9]
[expect]
"max.steps" = { max = 150 }
[expect.converged_fraction]
min = 0.5
by = ["initial.pose.yaw", "initial.pose.x"]
claim = "Most starts converge at every rotation"
'''


@pytest.fixture(scope="module")
def domain(tmp_path_factory) -> Path:
    """Ten starts (five rotations, centred and 0.9 m aside, where the target's far corners
    start outside the image), run and reported with --index."""
    root = tmp_path_factory.mktemp("domain")
    toml = root / "domain_small.toml"
    toml.write_text(DOMAIN)
    res = root / "results"
    r = _cli("run", str(toml), "--results", str(res), "--workers", "1", "--quiet")
    assert r.exit_code == 1, r.output  # at a half turn IBVS diverges: that bound fails
    r = _cli("report", "domain_small", "--index", "--results", str(res))
    assert r.exit_code == 1, r.output  # the page's expectation fails, and the exit code says so
    assert "9 of 11 expectations on the page hold; failed in domain_small" in r.output
    return res


def test_page_starts_with_the_named_experiment_and_its_answer(domain):
    html = (domain / "index.html").read_text()
    at = {key: html.index(key) for key in (
        '<p class="tally">', "<nav>", '<h2 id="domain_small">',
        "<h3>What the stored numbers show</h3>", "<h3>Summary</h3>", "<h3>Figures</h3>",
        "<summary>Experiment file</summary>")}
    assert list(at.values()) == sorted(at.values()), at  # tally, the section, answer first
    assert re.search(r'<span class="fail">9 of 11 expectations hold</span> over 1 complete '
                     r"experiment; failed in", html)
    assert "The experiments you asked for" in html[:at['<h2 id="domain_small">']]
    assert "The chapter's 16 figures" not in html and html.count("<h2 ") == 1  # no chapter rows
    assert "10 of the chapter's 10 experiments are not stored here" in html
    assert len(html) < 60_000 and "data:" not in html  # figures are files beside it
    for src in re.findall(r'<img [^>]*src="([^"]+)"', html):
        assert (domain / src).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_description_is_reflowed_keeping_paragraphs_and_lists(domain):
    html = (domain / "index.html").read_text()
    assert ('<p class="desc">A small convergence domain: rotations about the optical axis, '
            "hard-wrapped as a TOML file is, and starts off to the side.</p>") in html
    assert ('<ul class="desc"><li>a first point of a list that wraps onto a second line</li>'
            "<li>a second point</li></ul>") in html


def test_an_answer_over_many_groups_states_range_and_exceptions(domain):
    """Ten groups: the sentence gives the smallest and largest value and the two groups where
    the bound fails, not ten values; the ten are folded beneath it."""
    html = (domain / "index.html").read_text()
    runs, _ = store.load("domain_small", results=domain)
    start = html.index('<ul class="answer">')
    said = html[start:html.index("<details>", start)]  # the sentence and notes, not the fold
    half = "initial.pose.yaw=3.1416"
    assert (f"converged fraction from 0.00 at {half},initial.pose.x=0 to 1.00 at "
            "initial.pose.yaw=0,initial.pose.x=0 over 10 groups of initial.pose.yaw, "
            "initial.pose.x (expected ≥ 0.5 in each group) — does not hold at "
            f"{half},initial.pose.x=0, {half},initial.pose.x=0.9.") in said
    assert "<summary>all 10</summary>" in html
    assert said.count(" at initial.pose.yaw=0.5") == 0  # the full list is in the fold only
    assert html.count("at initial.pose.yaw=0.5,initial.pose.x=0.9 (expected ≥ 0.5) — holds") \
        == 1
    assert (runs["status"] != "converged").sum() == 2  # the two half turns, as it says


def test_a_convergence_answer_states_the_image_and_the_retreat(domain):
    """From the stored first_left_image and retreat: how many starts had a point outside the
    image at the start or lost one on the way, the answer with leaving the image counted as
    failure (fov = "ignore" computed on), and the retreats no robot could make."""
    html = (domain / "index.html").read_text()
    runs, _ = store.load("domain_small", results=domain)
    at_start = int((runs["first_left_image"] == 0).sum())
    on_way = int((runs["first_left_image"] > 0).sum())
    far = runs["retreat"] > 3
    assert (at_start, on_way, int(far.sum())) == (5, 0, 2)  # the test tells the cases apart
    assert (f"Of these 10 starts, {at_start} (50%) had a target point outside the image at the "
            f"start, and {on_way} (0%) lost one from the image on the way.") in html
    strict = ("counting a point leaving the image as failure instead: converged fraction from "
              "0.00 at initial.pose.yaw=0,initial.pose.x=0.9 to 1.00 at initial.pose.yaw=0,"
              "initial.pose.x=0 over 10 groups of initial.pose.yaw, initial.pose.x (expected "
              "≥ 0.5 in each group) — does not hold in 6 of 10 groups (at ")
    assert strict in html
    largest = f"{runs['retreat'].max():.3g}"
    assert float(largest) > 10
    assert (f"2 (20%) of them retreat the camera more than 3 m along its axis (the largest "
            f"{largest} m): retreats no robot arm could make") in html
    assert html.count("Of these 10 starts") == 1  # max.steps is no convergence answer


def test_the_page_reads_a_sweeps_runs_a_column_at_a_time(domain, monkeypatch):
    """The page's re-check and summary read the runs as `vsexp check` does: each part a
    column at a time, when a column is first needed (not 17 columns into a DataFrame, which at
    10^7 runs peaked above 2 GB), and give the same section."""
    before = (domain / "index.html").read_text()
    reads: list[tuple[str, tuple[str, ...] | None]] = []
    read_part = store._read_part

    def recording(path, columns=None):
        reads.append((Path(path).parent.name, None if columns is None else tuple(columns)))
        return read_part(path, columns)

    monkeypatch.setattr(store, "_read_part", recording)
    built = page.build(domain, domain / "figures", first=("domain_small",))
    runs = [columns for kind, columns in reads if kind == "runs"]
    assert runs and all(columns is not None and len(columns) == 1 for columns in runs), runs
    assert {c for (c,) in runs} >= {"status", "first_left_image", "retreat", "steps"}
    assert built == before  # the same page as `vsexp report --index` wrote


def test_report_modules_import_no_circle():
    """No module of vsexp.report imports, at the top or inside a function, one that imports it
    back through any chain (analysis, page and render once did, hidden in functions)."""
    import ast

    folder = Path(__file__).resolve().parent.parent / "vsexp" / "report"
    graph: dict[str, set[str]] = {}
    for path in folder.glob("*.py"):
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                if node.module.startswith("vsexp.report."):
                    found.add(node.module.rsplit(".", 1)[1])
                elif node.module == "vsexp.report":
                    found |= {a.name for a in node.names if (folder / f"{a.name}.py").exists()}
        graph[path.stem] = found - {path.stem}

    def reach(start: str) -> set[str]:
        seen, todo = set(), [start]
        while todo:
            for nxt in graph.get(todo.pop(), ()):
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return seen

    assert {"page", "render", "analysis"} <= set(graph)
    circles = sorted(m for m in graph if m != "__init__" and m in reach(m))
    assert circles == [], {m: sorted(graph[m]) for m in circles}
