"""The Python API's edge cases: it refuses what an experiment file is refused for, with the
spec's own messages, and whatever it accepts, each episode's numbers decide its fate alone."""

from __future__ import annotations

import numpy as np
import pytest

from vsexp.common.errors import SpecError, VsexpError
from vsexp.config.spec import load_experiment
from vsexp.geometry import se3, targets
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import IBVS, PBVS, ArgumentError, IBVSEllipse, IBVSLines, IBVSPhotometric

cam = CentralCamera()
START = se3.trans(1, 1, -3) @ se3.rz(0.6)
LINES_START = se3.trans(0.5, 0.4, -1) @ se3.rz(0.4)


def _spec_message(tmp_path, text: str, overrides: list[str]) -> str:
    path = tmp_path / "exp.toml"
    path.write_text(text)
    with pytest.raises(SpecError) as e:
        load_experiment(path, overrides)
    return e.value.message


@pytest.mark.parametrize("ctor, kwargs, toml, overrides", [
    (IBVS, {"niter": -1}, "", ["controller.niter=-1"]),
    (IBVS, {"niter": 0}, "", ["controller.niter=0"]),
    (IBVS, {"noise": np.nan}, "", ["noise.sigma=nan"]),
    (IBVS, {"noise": -1.0}, "", ["noise.sigma=-1.0"]),
    (IBVS, {"gain": 0.0}, "", ["controller.gain=0.0"]),
    (IBVS, {"gain": np.zeros(6)}, "", ["controller.gain=[0,0,0,0,0,0]"]),
    (IBVS, {"depth": -2.0}, "", ["controller.depth=-2.0"]),
    (IBVS, {"eterm": -1.0}, "", ["controller.eterm=-1.0"]),
    (IBVS, {"vmax": 0.0}, "", ["controller.vmax=0.0"]),
    (IBVS, {"depth0": 0.0}, "", ["controller.depth0=0.0"]),
    (IBVS, {"jacobian": "inverse"}, "", ["controller.jacobian=inverse"]),
    (IBVS, {"pstar": np.zeros((3, 2))}, "", ["desired.pstar=[[0,0],[0,0],[0,0]]"]),
    (IBVSLines, {"depth": "estimate"}, '[controller]\ntype = "ibvs_lines"\n'
     '[target]\ntype = "circle"\nn = 3\n', ["controller.depth=estimate"]),
    (IBVSEllipse, {"depth": "estimate"}, '[controller]\ntype = "ibvs_ellipse"\n'
     '[target]\ntype = "circle"\nn = 10\n', ["controller.depth=estimate"]),
    (PBVS, {"depth": "estimate"}, '[controller]\ntype = "pbvs"\n', ["controller.depth=estimate"]),
    (IBVSPhotometric, {"depth": "estimate"}, '[controller]\ntype = "ibvs_photometric"\n',
     ["controller.depth=estimate"]),
    (PBVS, {"P": targets.mkgrid(2, 0.5)[:3]}, '[controller]\ntype = "pbvs"\n[target]\n'
     'type = "points"\npoints = [[-0.25, -0.25, 0], [-0.25, 0.25, 0], [0.25, 0.25, 0]]\n', []),
    (IBVSEllipse, {"P": targets.circle([0, 0, 0], 0.5, 4)}, '[controller]\n'
     'type = "ibvs_ellipse"\n[target]\ntype = "circle"\nn = 4\n', []),
    (IBVSLines, {"P": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]}, '[controller]\n'
     'type = "ibvs_lines"\n[target]\ntype = "points"\n'
     'points = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]\n', []),
])
def test_the_api_refuses_what_the_spec_refuses_with_its_message(tmp_path, ctor, kwargs, toml,
                                                                overrides):
    with pytest.raises(ArgumentError) as e:
        ctor(cam, **kwargs)
    assert isinstance(e.value, ValueError) and isinstance(e.value, VsexpError)
    assert e.value.message == _spec_message(tmp_path, toml, overrides)


def test_depth_estimate_message_for_other_features_is_the_specs():
    with pytest.raises(ArgumentError, match=r"depth = 'estimate' is the point-feature estimator "
                       r"\(Eq. 15.13\); controller.type = 'ibvs_lines' takes 'true' or a "
                       r"constant"):
        IBVSLines(cam, depth="estimate")


def test_three_points_with_the_default_four_point_pstar_say_so():
    with pytest.raises(ArgumentError, match="4 points given; expected 3, one per target point"):
        IBVS(cam, P=targets.mkgrid(2, 0.5)[:3])
    # with its own pstar, a three-point target runs
    P = targets.mkgrid(2, 0.5)[:3]
    pstar = cam.project(P, pose=se3.trans(0, 0, -1))[0]
    assert IBVS(cam, P=P, pstar=pstar).run().status in ("converged", "max_iter", "singular")


@pytest.mark.parametrize("ctor, base, P", [
    (IBVS, START, targets.mkgrid(2, 0.5)),
    (PBVS, START, targets.mkgrid(2, 0.5)),
    (IBVSLines, LINES_START, targets.circle([0, 0, 0], 0.5, 3)),
    (IBVSEllipse, LINES_START, targets.circle([0, 0, 0], 0.5, 10)),
])
@pytest.mark.parametrize("bad", [0, 4])
def test_a_nan_target_point_ends_only_its_own_episode(ctor, base, P, bad):
    B = 6
    P_g = np.broadcast_to(P, (B, *P.shape)).copy()
    P_g[bad, 0, 0] = np.nan
    poses = np.broadcast_to(base, (B, 4, 4))
    r = ctor(cam, P=P_g, pose0=poses, record="none").run()
    alone = ctor(cam, P=P, pose0=base, record="none").run()
    for i in range(B):
        if i == bad:
            assert r.status[i] == "diverged"
        else:
            assert r.status[i] == alone.status and r.steps[i] == alone.steps


def test_each_episode_servoes_on_its_own_target_plane():
    # per-episode targets at different depths: the line features' plane is each episode's own
    P0 = targets.circle([0, 0, 0], 0.5, 3)
    P_g = np.stack([P0, P0 + np.array([0, 0, 0.5])])
    batch = IBVSLines(cam, P=P_g, pose0=np.broadcast_to(LINES_START, (2, 4, 4)),
                      record="none").run().summary
    alone = IBVSLines(cam, P=P_g[1], pose0=LINES_START, record="none").run().summary
    assert batch.iloc[[1]].reset_index(drop=True).equals(alone)


# --- the notebook: names and the book's plot methods ------------------------------------------

def test_dir_lists_the_lazy_names_a_notebook_completes():
    import vsexp

    names = dir(vsexp)
    assert {"IBVS", "PBVS", "IBVSLines", "IBVSEllipse", "CentralCamera", "load",
            "ENGINE_VERSION"} <= set(names)
    assert "import_module" not in names and "Any" not in names
    assert all(hasattr(vsexp, n) for n in names)


def _lines(fig, ylabel: str):
    (ax,) = [a for a in fig.get_axes() if a.get_ylabel() == ylabel]
    return [ln for ln in ax.lines if len(ln.get_xdata())]


def test_ibvs_plot_methods_draw_the_history():
    r = IBVS(cam).run()
    h = r.history
    moved = h["step"] < r.steps
    fig = r.plot_p()
    (img,) = fig.get_axes()
    assert img.get_xlabel() == "u (pixels)" and img.get_ylim()[0] > img.get_ylim()[1]
    paths = [ln for ln in img.lines if ln.get_linestyle() == "-" and len(ln.get_xdata()) > 1]
    for i, ln in enumerate(paths):
        np.testing.assert_array_equal(ln.get_xdata(), h["p"][:, i, 0])
        np.testing.assert_array_equal(ln.get_ydata(), h["p"][:, i, 1])
    stars = [ln for ln in img.lines if ln.get_marker() == "*" and len(ln.get_xdata())]
    assert [ln.get_markeredgecolor() for ln in stars] == [ln.get_color() for ln in paths]
    vel = _lines(r.plot_vel(), "velocity (m/step, rad/step)")
    assert len(vel) == 6
    for j, ln in enumerate(vel):
        np.testing.assert_array_equal(ln.get_ydata(), h["vel"][moved, j])
    # coinciding components stay apart: no two share both dash pattern and width
    assert len({(ln.get_linestyle(), ln.get_linewidth()) for ln in vel}) == 6
    (jc,) = _lines(r.plot_jcond(), "Jacobian condition number")
    np.testing.assert_array_equal(jc.get_ydata(), h["jcond"])
    pos = _lines(r.plot_camera(), "position (m)")
    np.testing.assert_allclose(pos[2].get_ydata()[[0, -1]], [-3, r.pose[2, 3]])
    (err,) = _lines(r.plot_error(), "error norm (px)")
    np.testing.assert_array_equal(err.get_ydata(), h["enorm"])
    assert r.plot_world().get_axes()[0].name == "3d"
    assert len(r.plot_all().subfigs) == 6


def test_plot_methods_draw_what_the_reports_episode_panels_draw(tmp_path):
    """The chapter's IBVS run, stored by the CLI, and the same run in the notebook: the
    report's episode figure and Result.plot_all are one drawing of the same numbers."""
    from pathlib import Path

    from click.testing import CliRunner

    from vsexp.cli import main
    from vsexp.report import data
    from vsexp.report.plots import episode_figure

    toml = Path(__file__).resolve().parent.parent / "experiments" / "chapter" / "ibvs.toml"
    r = CliRunner().invoke(main, ["run", str(toml), "--results", str(tmp_path), "--workers",
                                  "1", "--quiet"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    exp = data.load("ch15_ibvs", tmp_path)
    stored = episode_figure(exp, exp.only_episode())
    mine = IBVS(cam, motion="delta").run().plot_all()

    def drawn(fig):
        return [(ax.get_xlabel(), ax.get_ylabel(), [np.c_[ln.get_xdata(), ln.get_ydata()]
                                                    for ln in ax.lines if ax.name != "3d"])
                for ax in fig.get_axes()]

    a, b = drawn(stored), drawn(mine)
    assert [x[:2] for x in a] == [x[:2] for x in b]
    for (_, _, la), (_, _, lb) in zip(a, b, strict=True):
        assert len(la) == len(lb)
        for p, q in zip(la, lb, strict=True):
            np.testing.assert_allclose(p, q, rtol=1e-9, atol=1e-9)


def test_pbvs_has_no_condition_number_and_names_its_error_unit():
    r = PBVS(cam).run()
    with pytest.raises(ValueError, match="PBVS inverts no image Jacobian"):
        r.plot_jcond()
    fig = r.plot_all()
    labels = [ax.get_ylabel() for ax in fig.get_axes()]
    assert "Jacobian condition number" not in labels and len(fig.subfigs) == 6
    assert sum(bool(s.get_axes()) for s in fig.subfigs) == 5
    assert "error norm (twist of the remaining motion, m and rad)" in labels


def test_line_features_plot_their_lines_with_a_legend_per_line():
    r = IBVSLines(cam).run()
    (ax,) = r.plot_p().get_axes()
    leg = ax.get_legend()
    entries = dict(zip([t.get_text() for t in leg.get_texts()], leg.legend_handles,
                       strict=True))
    drawn = {ln.get_color() for ln in ax.lines}
    for j in range(3):
        assert entries[f"line {j + 1}"].get_color() in drawn  # each colour is a drawn line's
    assert {"current lines", "desired lines"} <= set(entries) or "final lines" in entries


def test_a_run_without_history_has_nothing_to_plot():
    r = IBVS(cam, record="none").run()
    with pytest.raises(VsexpError, match="no recorded history"):
        r.plot_p()
