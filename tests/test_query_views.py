"""`vsexp query` sees what plots see: pose parts as columns of `runs`, and every episode's swept
settings and pose parts beside its steps in `traces` (before: `Binder Error: Referenced column
"initial.pose.x" not found`, and every trace query needed a join)."""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from runner_helpers import write_sweep

from vsexp.cli import main
from vsexp.report.frame import plot_frame
from vsexp.store import store as st

POSES = """\
name = "t_poses"
seed = 5
[controller]
type = "ibvs"
niter = 6
[record]
history = 2
[sweep.grid]
"initial.pose" = ["SE3(1,1,-3)*SE3.Rz(0.6)", "SE3(0.2,0,-2)*SE3.RPY(0.1,-0.2,3.1)"]
"controller.gain" = [0.1, 0.2]
"""


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    from vsexp.config.spec import load_experiment
    from vsexp.run import runner

    tmp = tmp_path_factory.mktemp("views")
    (tmp / "poses.toml").write_text(POSES)
    for path in (write_sweep(tmp, "t_base", niter=8, repeats=1), tmp / "poses.toml"):
        assert runner.run(load_experiment(path), tmp / "res", workers=1).ok
    return tmp / "res"


def _query(results, sql: str) -> pd.DataFrame:
    r = CliRunner().invoke(main, ["query", sql, "--results", str(results), "--format", "csv"])
    assert r.exit_code == 0, r.output
    return pd.read_csv(io.StringIO(r.output))


PARTS = [f"initial.pose.{p}" for p in ("x", "y", "z", "roll", "pitch", "yaw")]


@pytest.mark.parametrize("name", ["t_base", "t_poses"])  # a base pose, a swept one
def test_pose_parts_are_columns_of_runs_as_plots_decompose_them(results, name):
    cols = ", ".join(f'"{c}"' for c in PARTS)
    got = _query(results, f"SELECT episode_id, {cols} FROM runs WHERE experiment = '{name}' "
                          "ORDER BY episode_index")
    runs, _ = st.load(name, results=results)
    frame = plot_frame(runs, st.Store(results, name).read_manifest())
    np.testing.assert_allclose(got[PARTS].to_numpy(), frame[PARTS].to_numpy(), rtol=1e-12)
    assert list(got["episode_id"]) == list(frame["episode_id"])


def test_traces_carry_each_episodes_swept_settings_and_pose_parts(results):
    got = _query(results, 'SELECT experiment, "controller.gain", "controller.jacobian", '
                          'round("initial.pose.yaw", 6) AS yaw, count(*) AS steps FROM traces '
                          "GROUP BY ALL ORDER BY ALL")
    joined = _query(results, 'SELECT t.experiment, r."controller.gain", '
                             'r."controller.jacobian", count(*) AS steps FROM traces t JOIN runs r '
                             "USING (experiment, episode_id) GROUP BY ALL ORDER BY ALL")
    assert got["steps"].sum() == joined["steps"].sum() > 0
    assert got.groupby(["experiment", "controller.gain"]).steps.sum().tolist() == \
        joined.groupby(["experiment", "controller.gain"]).steps.sum().tolist()
    poses = got[got.experiment == "t_poses"]
    assert sorted(set(poses["yaw"])) == [0.6, 3.1]
    base = got[got.experiment == "t_base"]
    assert set(base["yaw"]) == {0.6} and set(base["controller.jacobian"]) == {"current", "mean"}


def test_the_views_copy_nothing_into_the_store(results):
    before = sorted(p.relative_to(results) for p in results.rglob("*"))
    _query(results, 'SELECT avg("initial.pose.x") FROM traces')
    assert sorted(p.relative_to(results) for p in results.rglob("*")) == before
