"""The flow field as a camera-model analysis (`vsexp.analysis.flowfield`), the refusal of the
former `controller.type = "flowfield"`, and the one constructor of the target's points."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from runner_helpers import ROOT

from vsexp.analysis.flowfield import motion_name
from vsexp.cli import main
from vsexp.config.params import defaults
from vsexp.config.spec import load_experiment
from vsexp.geometry import targets
from vsexp.geometry.camera import CentralCamera
from vsexp.run import assembly, batch
from vsexp.run.study import table_of

CHAPTER = ROOT / "experiments" / "chapter" / "flowfield.toml"
EXERCISES = ROOT / "experiments" / "exercises"


def _invoke(*args: object):
    return CliRunner().invoke(main, [str(a) for a in args])


def _composite(tmp_path: Path) -> Path:
    """A flowfield analysis with a composite, a negative and a scaled velocity, a camera that
    is not the default, two focal lengths and two depths."""
    path = tmp_path / "flow.toml"
    path.write_text('name = "flow"\n[analysis]\ntype = "flowfield"\n'
                    "velocity = [[0.3, -0.2, 0.5, 0.1, -0.4, 0.7], [0, 0, 0, -1, 0, 0]]\n"
                    "f = [4e-3, 12e-3]\ndepth = [0.7, 3.0]\ngrid = 5\nwidth = 640\n"
                    "height = 480\nrho = 8e-6\n")
    return path


def test_flow_is_the_image_jacobian_times_the_velocity(tmp_path: Path) -> None:
    """Every row: (du, dv) = L v with L the point Jacobian (Eq. 15.6) of that pixel at that
    depth (`CentralCamera.visjac_p`; L itself is proven against finite differences of the
    projection in test_contract), and the derived columns from (du, dv)."""
    study = load_experiment(_composite(tmp_path))
    table = table_of(study)
    assert len(table) == 2 * 2 * 2 * 25 == study.count()
    s = study.settings
    for _, row in table.iterrows():
        c = int(row["config"])
        v = np.asarray(s["velocity"][c // 4])
        f, Z = s["f"][(c // 2) % 2], s["depth"][c % 2]
        assert (row["f"], row["depth"], row["motion"]) == (f, Z, motion_name(list(v)))
        cam = CentralCamera(f, 8e-6, (640, 480))
        L = cam.visjac_p(np.array([row["u"], row["v"]]), Z)
        np.testing.assert_allclose([row["du"], row["dv"]], L @ v, rtol=1e-12, atol=1e-9)
        assert row["speed"] == pytest.approx(np.hypot(row["du"], row["dv"]), rel=1e-12)
        assert row["direction_deg"] == pytest.approx(
            np.degrees(np.arctan2(row["dv"], row["du"])) % 360, abs=1e-9)
        ray = np.array([row["u"] - 320, row["v"] - 240])
        if not ray.any():  # the principal point: no ray out of it
            assert np.isnan(row["radial_deg"])
            continue
        cos = ray @ [row["du"], row["dv"]] / np.linalg.norm(ray) / row["speed"]
        assert row["radial_deg"] == pytest.approx(np.degrees(np.arccos(cos)), abs=1e-6)
    # the grid is CentralCamera.flowfield's, and so are the fields
    first = table[table["config"] == 0]
    uv, duv = CentralCamera(4e-3, 8e-6, (640, 480)).flowfield(s["velocity"][0], n=5, Z=0.7)
    np.testing.assert_array_equal(first[["u", "v"]].to_numpy(), uv)
    np.testing.assert_allclose(first[["du", "dv"]].to_numpy(), duv, rtol=1e-12, atol=1e-9)


def test_a_row_does_not_depend_on_the_rows_beside_it(tmp_path: Path) -> None:
    study = load_experiment(_composite(tmp_path))
    whole = table_of(study).set_index("episode_index")
    part = table_of(study, limit=7).set_index("episode_index")
    assert len(part) == 7
    cols = [c for c in whole.columns if c != "episode_id"]
    assert whole.loc[part.index, cols].equals(part[cols])


def test_the_studies_claims_hold_on_the_table() -> None:
    """The chapter's and the exercises' claims, recomputed from the table: x-translation moves
    every point left, z-translation radiates, z-rotation turns, translational flow goes as 1/Z."""
    chapter = table_of(load_experiment(CHAPTER))
    vx, vz, wz = (chapter[chapter["motion"] == m] for m in ("vx", "vz", "wz"))
    assert np.all(vx["du"] < 0) and np.all(vx["dv"] == 0)
    moving = vz["speed"] > 0
    np.testing.assert_allclose(vz.loc[moving, "radial_deg"], 0, atol=1e-6)
    np.testing.assert_allclose(wz.loc[wz["speed"] > 0, "radial_deg"], 90, atol=1e-9)
    composite = table_of(load_experiment(EXERCISES / "ex2b_flow_composite.toml"))
    t = composite[composite["motion"] == "vx+vz"]
    near, far = (t[t["depth"] == z]["speed"].to_numpy() for z in (1.0, 5.0))
    np.testing.assert_allclose(near, 5 * far, rtol=1e-12)


def test_bad_flowfield_settings_are_one_line(tmp_path: Path) -> None:
    for text, message in [
        ("velocity = [[1, 0, 0]]", "analysis.velocity: item 0: got [1, 0, 0]; expected a list "
         "of 6 numbers"),
        ("velocity = [[1, 0, 0, 0, 0, 0], [1.0, 0, 0, 0, 0, 0]]", "analysis.velocity: a value "
         "is listed twice"),
        ("depth = [0.0]", "analysis.depth: got 0.0; expected > 0"),
        ('velocity = "vx"', "analysis.velocity: got 'vx'; expected a list"),
    ]:
        path = tmp_path / "bad.toml"
        path.write_text(f'[analysis]\ntype = "flowfield"\n{text}\n')
        r = _invoke("plan", path)
        assert r.exit_code == 2 and message in r.output, r.output
        assert len(r.output.strip().splitlines()) == 1 and "Traceback" not in r.output


@pytest.mark.parametrize("text, key", [
    ('[controller]\ntype = "flowfield"\ngrid = 9\nvelocity = [1.0, 0, 0, 0, 0, 0]\n',
     "controller.type"),
    ('[sweep.zip]\n"controller.type" = ["ibvs", "flowfield"]\n"controller.grid" = [5, 9]\n',
     "sweep.zip.controller.type"),
])
def test_a_file_of_the_former_flowfield_law_gets_one_error(tmp_path: Path, text: str,
                                                           key: str) -> None:
    """The old files (with the flow field's own keys) are refused for what they are, naming the
    analysis to write instead; nothing is stored."""
    path = tmp_path / "old.toml"
    path.write_text('name = "old_flow"\n' + text)
    res = tmp_path / "res"
    for command in (("plan", path), ("run", path, "--results", res)):
        r = _invoke(*command)
        assert r.exit_code == 2, r.output
        line = r.output.strip()
        assert len(line.splitlines()) == 1 and "Traceback" not in line
        assert f"{key}: got 'flowfield', which is not a control law" in line
        assert '[analysis] type = "flowfield"' in line
    assert not (res / "old_flow").exists()
    r = _invoke("plan", ROOT / "experiments" / "smoke" / "ibvs_nominal.toml",
                "--set", "controller.type=flowfield")
    assert r.exit_code == 2 and "not a control law" in r.output, r.output


def test_the_chapter_figure_is_drawn_from_the_stored_table(tmp_path: Path) -> None:
    """Fig. 15.7's six panels: each panel's arrows are its configuration's stored (du, dv),
    scaled together; `vsexp report ch15_flowfield` draws them and the page lists them."""
    res = tmp_path / "res"
    r = _invoke("run", CHAPTER, "--results", res)
    assert r.exit_code == 0 and "expectations hold" in r.output, r.output
    r = _invoke("report", "15.7", "--results", res)
    assert r.exit_code == 0, r.output
    for letter in "abcdef":
        png = res / "figures" / f"fig15_7{letter}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from vsexp.report import data
    from vsexp.report.registry import REGISTRY

    exp = data.load("ch15_flowfield", res)
    fig = REGISTRY["fig15_7c"].draw(exp)
    (ax,) = fig.axes
    (quiver,) = ax.collections
    rows = exp.runs[(exp.runs["motion"] == "wy") & (exp.runs["f"] == 20e-3)]
    duv = rows[["du", "dv"]].to_numpy()
    scale = quiver.U[0] / duv[0, 0]
    np.testing.assert_allclose(np.c_[quiver.U, quiver.V], duv * scale, rtol=1e-12)
    np.testing.assert_allclose(quiver.get_offsets(), rows[["u", "v"]].to_numpy())
    manifest = json.loads((res / "ch15_flowfield" / "manifest.json").read_text())
    assert manifest["analysis"] == "flowfield" and manifest["episodes"] == 972


# --------------------------------------------------------------------------- the target's points


TARGETS = [
    {"target.type": "grid", "target.n": 2, "target.side": [0.5, 0.3, 0.77]},
    {"target.type": "grid", "target.n": 5, "target.side": [0.5, 0.3, 0.77]},
    {"target.type": "circle", "target.n": 7, "target.radius": [0.5, 0.1, 1.3]},
    {"target.type": "points",
     "target.points": [[0, 0, 0], [0.4, 0.1, 0], [0.1, 0.5, 0.02], [-0.3, 0.2, 0.1]]},
]


@pytest.mark.parametrize("target", TARGETS, ids=lambda t: f"{t['target.type']}")
def test_every_caller_builds_the_target_points_as_goal_points(tmp_path: Path,
                                                              target: dict) -> None:
    """The engine's batches, the spec's desired-view check, plan's start-view warnings and the
    report's drawings all get the points of `targets.goal_points`: bit for bit in the engine's
    batch, and from the one function elsewhere."""
    from vsexp.config import advice
    from vsexp.config.poses import parse_pose
    from vsexp.config.sweep import expand
    from vsexp.report.data import Experiment

    sizes = target.get("target.side") or target.get("target.radius") or [None] * 3
    key = "target.side" if "target.side" in target else "target.radius"
    eps = [{**defaults(), **target, **({key: s} if s is not None else {})} for s in sizes]
    cam = CentralCamera()
    P = targets.goal_points_of({**eps[0], key: np.array([e[key] for e in eps])})
    assert P.shape == (3, targets.goal_points_of(eps[0]).shape[0], 3)
    engine = assembly.target_points(batch._table(eps), np.arange(3, dtype=np.uint64), cam, cam)
    np.testing.assert_array_equal(engine, P)  # the engine's points, bit for bit
    pose = np.array([[0, -1, 0, 0.2], [1, 0, 0, -0.1], [0, 0, 1, 0.5], [0, 0, 0, 1.0]])
    for i, e in enumerate(eps):
        np.testing.assert_array_equal(targets.goal_points_of(e, pose), targets.place(P[i], pose))
    # plan's warnings and the report, each through its own parameter handling
    exp = load_experiment(_target_file(tmp_path, target, key, sizes))
    table = expand(exp)
    T_w_g = np.asarray(parse_pose(exp.base["target.pose"]), dtype=float)
    world = advice._goal_points(exp, table, dict(exp.base), np.arange(len(table)))
    np.testing.assert_allclose(world, targets.place(P[: len(table)], T_w_g), rtol=0, atol=1e-12)
    runs = table.assign(status="converged")
    from vsexp.store.manifest import Layout, Manifest, RunState

    manifest = Manifest("t", exp.spec_hash, RunState.COMPLETE, len(runs), Layout(len(runs)), {},
                        resolved=exp.resolved())
    report = Experiment("t", manifest, runs, runs.iloc[:0])
    for r, ep in enumerate(runs["episode_id"]):
        np.testing.assert_allclose(report.target_points(ep), targets.place(P[r], T_w_g),
                                   rtol=0, atol=1e-12)


def _target_file(tmp_path: Path, target: dict, key: str, sizes: list) -> Path:
    lines = ["[target]", 'pose = "SE3(0.2,-0.1,0.5)*SE3.Rz(pi/2)"',
             f'type = "{target["target.type"]}"']
    if "target.n" in target:
        lines.append(f'n = {target["target.n"]}')
    if "target.points" in target:
        lines.append(f'points = {json.dumps(target["target.points"])}')
    lines += ["[initial]", 'pose = "SE3(0.2,-0.1,-2)"']
    if sizes[0] is not None:
        lines += ["[sweep.zip]", f'"{key}" = {json.dumps(sizes)}']
    path = tmp_path / "t.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_default_desired_pose_is_one_constant() -> None:
    """The spec, the sweep, plan and the report read `targets.DESIRED_POSE`; nothing in the
    package writes the pose out again."""
    import re

    pattern = re.compile(r'"SE3\(0, ?0, ?1\)"|trans\(0, 0, 1\)')
    found = {p.relative_to(ROOT).as_posix() for p in (ROOT / "vsexp").rglob("*.py")
             if pattern.search(p.read_text())}
    assert found == {"vsexp/geometry/targets.py"}, found


def test_the_readme_flowfield_example_runs_and_holds(tmp_path: Path) -> None:
    import re

    readme = (ROOT / "README.md").read_text()
    (block,) = [b for b in re.findall(r"```toml\n(.*?)```", readme, flags=re.S)
                if 'type = "flowfield"' in b]
    path = tmp_path / "readme_flow.toml"
    path.write_text(block)
    r = _invoke("run", path, "--results", tmp_path / "res")
    assert r.exit_code == 0 and "1 of 1 expectations hold" in r.output, r.output
