"""The runner's columnar path: what the parent sends a worker for a chunk (`sweep.EpisodeChunk`)
is what the sweep defines, its poses are matrices equal to the parse of the stored text, no pose
is written as text on the way, and stored runs do not depend on the chunk size."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from runner_helpers import assert_same_results, frames

from vsexp.config import poses
from vsexp.config.keys import param
from vsexp.config.params import defaults
from vsexp.config.spec import load_experiment
from vsexp.config.sweep import episode_params, expand, expansion
from vsexp.geometry import se3
from vsexp.run import runner
from vsexp.run.batch import run_chunk

# 48 episodes: pose parts (a pose built of them), a swept pose, a zip mixing a word and a number
# (a JSON text column), a random pose and a random structural choice (two groups)
SWEEP = """\
name = "t_chunks"
seed = 3

[controller]
type = "ibvs"
niter = 12

[noise]
sigma = 0.2

[initial]
pose = "SE3(1,1,-3)*SE3.Rz(0.6)"

[sweep.grid]
"initial.pose.yaw" = [0.0, 0.3]
"initial.pose.z" = [-3.0, -2.5]
"target.pose" = ["SE3()", "SE3(0.1,0,0)*SE3.Rz(0.05)"]

[sweep.zip]
"controller.depth" = ["true", 2.0]
"controller.gain" = [0.1, 0.05]

[sweep.random]
count = 3
"desired.pose" = { perturb = "SE3(0,0,1)", translation = 0.05, rotation = 0.05 }
"controller.jacobian" = { choice = ["current", "mean"] }
"""


@pytest.fixture()
def exp(tmp_path):
    path = tmp_path / "t_chunks.toml"
    path.write_text(SWEEP)
    return load_experiment(path)


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float).view(np.uint64)


def test_the_matrix_of_rounded_parts_is_the_parse_of_their_text():
    rng = np.random.default_rng(5)
    x = np.column_stack([rng.uniform(-40, 40, (3000, 3)), rng.uniform(-3.2, 3.2, (3000, 3))])
    x[::7, :3] = 0  # a rotation alone: text "SE3.RPY(...)"
    x[::5, 3:] = 0  # a translation alone: "SE3(...)"
    x[::13] = 0  # the identity: "SE3()"
    x[::11, 4] = np.pi / 2  # gimbal lock
    x[::3, 0] = -0.0
    x[::17, 3:] = 1e-13  # rounds to zero
    T = se3.trans(x[:, 0], x[:, 1], x[:, 2]) @ se3.rpy(x[:, 3], x[:, 4], x[:, 5])
    parts = poses.rounded_parts(T)
    text = poses.format_parts(parts)
    assert text == poses.format_poses(T)
    assert {t[:7] for t in text} >= {"SE3()", "SE3.RPY", "SE3(0,0"[:7]}
    M = poses.pose_of_parts(parts)
    assert (_bits(M) == _bits(poses.parse_poses(text))).all()  # signs of zero included
    assert (_bits(M[:300]) == _bits(np.array([poses.parse_pose(t) for t in text[:300]]))).all()


def test_a_chunk_holds_what_the_sweep_defines_with_poses_as_parsed_matrices(exp):
    ex = expansion(exp)
    table = expand(exp)
    pos = np.array([0, 5, 17, 30, 47])
    chunk = pickle.loads(pickle.dumps(ex.chunk(pos)))  # as a worker receives it
    got = chunk.table()
    base = defaults()
    for i, r in enumerate(pos):
        want = episode_params(exp, table.iloc[r])
        for k, v in want.items():
            if k not in got:  # the worker fills the defaults
                assert v == base[k], k
            elif param(k).kind == "pose":
                assert got[k].iloc[i].shape == (4, 4)
                assert (_bits(got[k].iloc[i]) == _bits(poses.parse_pose(v))).all(), k
            else:
                assert got[k].iloc[i] == v, k
    stored = chunk.stored_columns(exp.sweep.columns())
    for k in ("episode_id", "episode_index", "seed", "group", *exp.sweep.columns()):
        want = table.index[pos].tolist() if k == "episode_index" else table[k].iloc[pos].tolist()
        column = stored[k]  # numpy, or Arrow for a pose's text
        assert (column.to_pylist() if hasattr(column, "to_pylist") else column.tolist()) == want, k


def test_a_chunk_is_made_without_writing_or_reading_pose_text(exp, monkeypatch):
    ex = expansion(exp)
    ex.chunk(np.arange(2))  # the swept poses' block values are parsed once, when first used

    def refused(*args, **kwargs):
        raise AssertionError("a pose written or read as text")

    monkeypatch.setattr(poses, "_format_row", refused)
    monkeypatch.setattr(poses, "_parse_string", refused)
    monkeypatch.setattr(poses, "_CANONICAL", None)
    chunk = ex.chunk(np.arange(len(ex)))
    assert chunk.rounded_parts("initial.pose").shape == (48, 6)
    assert chunk.settings["target.pose"].shape == (48, 4, 4)
    # a drawn pose travels as its parts (48 bytes a row); the worker composes its matrices
    assert "desired.pose" not in chunk.settings
    assert chunk.texts["desired.pose"].shape == (48, 6)
    frame = chunk.table()  # the worker's frame too
    drawn = np.stack(frame["desired.pose"].to_list())
    assert (_bits(drawn) == _bits(poses.pose_of_parts(chunk.texts["desired.pose"]))).all()


def test_the_engine_gives_the_same_results_from_columns_as_from_records(exp):
    ex = expansion(exp)
    table = expand(exp)
    pos = np.flatnonzero(table["controller.jacobian"] == "mean")
    chunk = ex.chunk(pos)
    records = [episode_params(exp, table.iloc[r]) for r in pos]
    a = run_chunk(chunk.table(), chunk.seeds())
    b = run_chunk(records, [int(s) for s in table["seed"].iloc[pos]])
    assert_same_results((a.runs, a.traces), (b.runs, b.traces))


def test_stored_runs_are_the_same_for_any_chunk_size_and_hold_the_pose_text(exp, tmp_path):
    one = runner.run(exp, tmp_path / "one", chunk_size=64, workers=1)
    cut = runner.run(exp, tmp_path / "cut", chunk_size=5, workers=2)
    assert one.ok and cut.ok and one.ran == cut.ran == 48
    a, b = frames(tmp_path / "one", exp.name), frames(tmp_path / "cut", exp.name)
    assert_same_results(a, b)
    runs = a[0].sort_values("episode_index")
    table = expand(exp)
    for k in ("episode_id", "seed", *exp.sweep.columns()):
        assert runs[k].tolist() == table[k].tolist(), k


def test_the_plan_of_a_parts_sweep_counts_its_poses_without_their_text(exp, tmp_path):
    plan = runner.make_plan(exp, tmp_path)
    assert "initial.pose" not in plan.episodes
    assert plan.n_values("initial.pose") == expand(exp)["initial.pose"].nunique() == 4
