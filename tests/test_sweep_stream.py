"""A random sweep's draws are made a batch at a time, and are the stream's draws made at once,
bit for bit; a plan counts the distinct poses of millions of draws in bounded memory."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from vsexp.config import sweep
from vsexp.config.poses import parse_pose, rounded_parts
from vsexp.config.sweep import draws
from vsexp.config.sweep import rows as row_hashes
from vsexp.geometry import se3

PERTURB = {"dist": "perturb", "perturb": "SE3(1,1,-3)*SE3.RPY(0,0,0.6)", "translation": 0.2,
           "rotation": 0.1}


def _at_once(d: dict, n: int, rng: np.random.Generator) -> np.ndarray:
    """The draws as the sweep made them before it drew in batches: every block at once."""
    T0 = parse_pose(d["perturb"])
    direction = rng.normal(size=(n, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    offset = direction * (d["translation"] * np.cbrt(rng.uniform(size=(n, 1))))
    axis = rng.normal(size=(n, 3))
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
    angle = rng.uniform(0.0, d["rotation"], size=n)
    T = T0 @ se3.angle_axis(angle, axis)
    T[:, :3, 3] = T0[:3, 3] + offset
    return rounded_parts(T)


def _bits(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x).view(np.uint64)


@pytest.mark.parametrize(("n", "batch"), [(1, 7), (3517, 1000), (70_000, draws._POSE_BATCH),
                                          (4000, 4000)])
def test_perturbed_draws_in_batches_are_the_draws_at_once(n, batch, monkeypatch):
    monkeypatch.setattr(draws, "_POSE_BATCH", batch)
    got = draws._perturbed(PERTURB, n, draws._rng(7, "initial.pose"))
    want = _at_once(PERTURB, n, draws._rng(7, "initial.pose"))
    assert got.shape == (n, 6)
    assert (_bits(got) == _bits(want)).all()


def test_distinct_rows_counts_as_np_unique_does_even_where_hashes_collide(monkeypatch):
    rng = np.random.default_rng(3)
    x = np.round(rng.normal(size=(5000, 6)), 1)
    x[::3] = x[0]  # many copies of one row
    x[1::7, 2] = 0.0
    for rows in (x, x[:1], x[:0], np.zeros((40, 6)), rng.normal(size=(3000, 6))):
        assert sweep.distinct_rows(rows) == len(np.unique(rows, axis=0))
    # every row hashed alike: the count comes from comparing the rows themselves
    monkeypatch.setattr(row_hashes, "_MIX", np.uint64(0))
    monkeypatch.setattr(row_hashes, "_PAIRS", 100)
    for rows in (x, np.zeros((40, 6))):
        assert sweep.distinct_rows(rows) == len(np.unique(rows, axis=0))


@pytest.mark.parametrize(("spread", "distinct"), [("translation = 0.2, rotation = 0.1", 3000),
                                                  ("translation = 0, rotation = 0", 1)])
def test_a_plan_counts_the_distinct_random_poses_as_their_text_does(tmp_path, spread, distinct):
    from vsexp.config.spec import load_experiment
    from vsexp.config.sweep import expand
    from vsexp.run import runner

    path = tmp_path / "e.toml"
    path.write_text('name = "e"\n[sweep]\nrepeats = 2\n[sweep.random]\ncount = 3000\n'
                    f'"initial.pose" = {{ perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", {spread} }}\n')
    exp = load_experiment(path)
    plan = runner.make_plan(exp, tmp_path / "r")
    assert plan.n_values("initial.pose") == expand(exp)["initial.pose"].nunique() == distinct
    half = runner.make_plan(exp, tmp_path / "r", limit=1000)  # a subset of the draws
    texts = expand(exp)["initial.pose"].iloc[half.episodes["episode_index"]]
    assert half.n_values("initial.pose") == texts.nunique()


def _same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two codes of the same rows group them alike."""
    pairs = np.unique(np.stack([a, b], 1), axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


@pytest.mark.parametrize(("n", "batch"), [(1, 7), (3517, 1000), (5000, 5000), (2000, 64)])
def test_draws_read_by_any_rows_are_the_draws_at_once(n, batch, monkeypatch):
    monkeypatch.setattr(draws, "_POSE_BATCH", batch)
    lazy = draws.Draws(PERTURB, n, draws._rng(7, "initial.pose"))
    want = _bits(_at_once(PERTURB, n, draws._rng(7, "initial.pose")))
    rng = np.random.default_rng(1)
    rows = rng.integers(n, size=3 * n)  # any order, repeated, across pieces
    assert len(lazy) == n and lazy.shape == (n, 6)
    assert (_bits(lazy[rows]) == want[rows]).all()
    assert (_bits(np.concatenate(list(lazy.pieces()))) == want).all()
    some = np.unique(rows[: n // 2 + 1])
    taken = lazy.take(some)
    assert (_bits(np.concatenate(list(taken.pieces()))) == want[some]).all()
    assert (_bits(taken[np.arange(len(some))[::-1]]) == want[some][::-1]).all()
    made = sum(p.nbytes for p in lazy._made.values())  # never every draw: a few pieces
    assert made <= draws.Draws._CACHED * min(batch, n) * 48
    if n > 2 * batch:
        assert made < n * 48


def test_distinct_draws_are_counted_and_coded_a_piece_at_a_time(monkeypatch):
    monkeypatch.setattr(draws, "_POSE_BATCH", 300)
    lazy = draws.Draws(PERTURB, 2000, draws._rng(5, "initial.pose"))
    still = draws.Draws(PERTURB | {"translation": 0.0, "rotation": 0.0}, 2000,
                        draws._rng(5, "initial.pose"))
    for d in (lazy, still):
        x = d[np.arange(len(d))]
        assert sweep.distinct_rows(d) == len(np.unique(x, axis=0))
        assert sweep.distinct_rows(d.take(np.arange(0, 2000, 7))) == len(
            np.unique(x[::7], axis=0))
        texts, codes = draws.distinct_codes(d)
        _, want = np.unique(x, axis=0, return_inverse=True)
        assert _same_partition(codes, want.reshape(-1))
        assert list(texts[codes]) == draws.format_parts(x)  # each draw's code names its text
    assert len(draws.distinct_codes(still)[0]) == 1
    # every draw hashed alike: the codes come from comparing the draws themselves
    monkeypatch.setattr(row_hashes, "_MIX", np.uint64(0))
    monkeypatch.setattr(row_hashes, "_AVALANCHE", np.uint64(0))
    texts, codes = draws.distinct_codes(lazy)
    x = lazy[np.arange(2000)]
    assert _same_partition(codes, np.unique(x, axis=0, return_inverse=True)[1].reshape(-1))
    assert list(texts[codes]) == draws.format_parts(x)
    assert sweep.distinct_rows(lazy) == 2000


def test_a_sweeps_random_poses_are_the_same_whatever_rows_a_piece_holds(tmp_path, monkeypatch):
    from vsexp.config.spec import load_experiment
    from vsexp.config.sweep import expand, expansion

    path = tmp_path / "e.toml"
    path.write_text('name = "e"\n[sweep]\nrepeats = 2\n[sweep.grid]\n"controller.gain" = '
                    '[0.1, 0.2]\n[sweep.random]\ncount = 900\n"initial.pose" = { perturb = '
                    '"SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }\n')
    want = expand(load_experiment(path))
    monkeypatch.setattr(draws, "_POSE_BATCH", 128)
    exp = load_experiment(path)
    got = expand(exp)
    pd.testing.assert_frame_equal(got, want)
    ex = expansion(exp)
    pos = np.random.default_rng(2).permutation(len(ex))[:1000]
    chunk = ex.chunk(pos)
    assert list(chunk.stored_columns(["initial.pose"])["initial.pose"].to_pylist()) == list(
        want["initial.pose"].iloc[pos])
    assert ex.n_poses("initial.pose", pos) == want["initial.pose"].iloc[pos].nunique()


def test_a_plan_holds_its_rows_and_groups_in_few_bytes_a_row(tmp_path):
    from vsexp.config.spec import load_experiment
    from vsexp.config.sweep import expansion
    from vsexp.run import runner

    path = tmp_path / "e.toml"
    path.write_text('name = "e"\n[sweep]\n"controller.type" = ["ibvs", "pbvs"]\n'
                    '[sweep.random]\ncount = 500\n"initial.pose" = { perturb = '
                    '"SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }\n')
    exp = load_experiment(path)
    plan = runner.make_plan(exp, tmp_path / "r", chunk_size=300)
    assert all(c.rows.dtype == np.int32 for c in plan.chunks)
    rows = np.concatenate([c.rows for c in plan.chunks])
    assert sorted(rows.tolist()) == list(range(1000))
    labels, codes = expansion(exp).groups()
    assert len(labels) == 2 and codes.dtype == np.int8
    assert list(plan.episodes["group"]) == list(labels[codes])
    one = tmp_path / "one.toml"
    one.write_text(path.read_text().replace('"controller.type" = ["ibvs", "pbvs"]\n', ""))
    labels, codes = expansion(load_experiment(one)).groups()
    assert len(codes) == 500 and (codes == 0).all() and codes.strides == (0,)
