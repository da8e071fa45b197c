"""target.subset (exercise 4e): point IBVS servoes on all, the first, a random or the
best-conditioned subset of the target's points, chosen once per episode before the first step."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from vsexp.cli import main
from vsexp.config import subsets
from vsexp.config.params import defaults
from vsexp.config.poses import parse_pose
from vsexp.features.registry import FEATURES
from vsexp.run.batch import run_chunk

# an irregular planar target seen obliquely at the desired pose: no two subsets of three have
# the same condition number there, so the best one is unique
POINTS = [[0.0, 0.0, 0.0], [0.3, 0.05, 0.0], [0.1, 0.35, 0.0], [-0.25, 0.2, 0.0],
          [-0.2, -0.3, 0.0], [0.22, -0.27, 0.0], [0.05, -0.1, 0.0]]
DESIRED = "SE3(0.05,-0.02,1.1)*SE3.RPY(0.1,-0.15,0.2)"  # Cd_T_G: the goal from the camera
START = "SE3(0.1,0.05,-1.3)*SE3.RPY(0.05,0.1,-0.3)"  # world-from-camera, target at the origin
F_PIX, PP = 8e-3 / 10e-6, 512.0  # the default camera


def _episode(**settings) -> dict:
    return {**defaults(), "target.type": "points", "target.points": POINTS,
            "desired.pose": DESIRED, "initial.pose": START, "controller.niter": 3,
            "record.history": "full", **settings}


def _used_points(params: dict, seed: int = 7) -> list[int]:
    """Which target points the engine servoed on: the step-0 image of each used point, matched
    to the projection of every target point at the start (no noise)."""
    trace = run_chunk([params], [seed]).traces
    first = trace[trace["step"] == 0].iloc[0]
    seen = np.stack([first["u"], first["v"]], axis=-1)
    T = parse_pose(START)
    P_c = (np.asarray(POINTS) - T[:3, 3]) @ T[:3, :3]
    every = F_PIX * P_c[:, :2] / P_c[:, 2:] + PP
    hits = [int(np.argmin(np.linalg.norm(every - p, axis=1))) for p in seen]
    assert np.allclose(every[hits], seen, atol=1e-9)
    return hits


def _condition_at_desired(idx: tuple[int, ...]) -> float:
    """Condition number of the stacked Eq. 15.6 (docs/errata.md) of points `idx` at the desired
    view, written out here independently of the engine."""
    T = parse_pose(DESIRED)
    rows = []
    for i in idx:
        X, Y, Z = T[:3, :3] @ POINTS[i] + T[:3, 3]
        u, v = F_PIX * X / Z, F_PIX * Y / Z  # relative to the principal point
        rows.append([-F_PIX / Z, 0, u / Z, u * v / F_PIX, -(F_PIX**2 + u**2) / F_PIX, v])
        rows.append([0, -F_PIX / Z, v / Z, (F_PIX**2 + v**2) / F_PIX, -u * v / F_PIX, -u])
    return float(np.linalg.cond(np.array(rows)))


def test_all_uses_every_point_and_first_the_first_ones():
    assert _used_points(_episode()) == list(range(len(POINTS)))
    assert _used_points(_episode(**{"target.subset": "first"})) == [0, 1, 2]
    assert _used_points(_episode(**{"target.subset": "first", "target.subset_size": 5})) == \
        [0, 1, 2, 3, 4]


def test_best_is_the_subset_with_the_smallest_condition_number_at_the_desired_view():
    conds = {idx: _condition_at_desired(idx) for idx in itertools.combinations(range(7), 3)}
    ranked = sorted(conds, key=conds.get)
    assert conds[ranked[1]] > conds[ranked[0]] * (1 + 1e-6)  # a unique best
    assert ranked[0] != (0, 1, 2)  # so that "best" is not "first" by accident
    assert _used_points(_episode(**{"target.subset": "best"})) == list(ranked[0])
    conds4 = {idx: _condition_at_desired(idx) for idx in itertools.combinations(range(7), 4)}
    assert _used_points(_episode(**{"target.subset": "best", "target.subset_size": 4})) == \
        list(min(conds4, key=conds4.get))


def test_best_breaks_ties_to_the_first_subset():
    # the chapter's square seen head-on: all four corner triples are equally conditioned
    square = {**defaults(), "target.subset": "best", "controller.niter": 2, "record.history": 1}
    trace = run_chunk([square], [1]).traces
    assert len(trace["u"].iloc[0]) == 3
    first = run_chunk([{**square, "target.subset": "first"}], [1]).traces
    pd.testing.assert_frame_equal(trace, first)


def test_random_is_the_episodes_own_reproducible_draw():
    draws = [tuple(_used_points(_episode(**{"target.subset": "random"}), seed)) for seed in
             range(12)]
    assert all(len(set(d)) == 3 and list(d) == sorted(d) for d in draws)
    assert len(set(draws)) > 4  # each episode's own seed decides
    assert draws == [tuple(_used_points(_episode(**{"target.subset": "random"}), seed))
                     for seed in range(12)]
    # every point equally likely: each is chosen in k/N of many episodes
    P = np.broadcast_to(np.asarray(POINTS), (4000, 7, 3))
    idx = subsets.choose("random", 3, P, seeds=np.arange(4000, dtype=np.uint64) * 977 + 5)
    share = np.bincount(idx.ravel(), minlength=7) / 4000
    assert np.all(np.abs(share - 3 / 7) < 4 * math.sqrt(3 / 7 * 4 / 7 / 4000))


@pytest.mark.parametrize("mode", ["random", "best"])
def test_subsets_are_bit_identical_across_batch_cuts(mode):
    # random: each episode's own seed; best: per-episode desired views and targets
    rng = np.random.default_rng(3)
    eps = [_episode(**{"target.subset": mode, "noise.sigma": 0.5, "controller.niter": 6,
                       "target.pose": f"SE3({x:.3f},{y:.3f},0)",
                       "desired.pose": f"SE3(0.05,-0.02,1.1)*SE3.RPY({r:.3f},-0.15,0.2)"})
           for x, y, r in rng.uniform(-0.1, 0.1, (11, 3))]
    seeds = list(range(100, 111))
    whole = run_chunk(eps, seeds)
    for cut in ([0, 4, 11], [0, 1, 2, 7, 11]):
        runs, traces = [], []
        for a, b in itertools.pairwise(cut):
            part = run_chunk(eps[a:b], seeds[a:b])
            runs.append(part.runs)
            traces.append(part.traces.assign(episode=part.traces["episode"] + a))
        pd.testing.assert_frame_equal(pd.concat(runs, ignore_index=True), whole.runs,
                                      check_exact=True)
        pd.testing.assert_frame_equal(pd.concat(traces, ignore_index=True), whole.traces,
                                      check_exact=True)


def test_the_subset_decides_the_run_and_its_final_error_is_on_the_chosen_points():
    # three points of a ring converge in the image whichever three they are, each subset to
    # its own end; the pixel error is measured on the three, the pose error on the camera
    ring = {**defaults(), "target.type": "circle", "target.n": 8, "target.radius": 0.25,
            "initial.pose": "SE3(0.1,0.05,-1.3)*SE3.RPY(0.05,0.1,-0.3)",
            "controller.niter": 300}
    out = run_chunk([{**ring, "target.subset": m} for m in ("all", "first", "best")],
                    [1, 1, 1]).runs
    assert list(out["status"]) == ["converged"] * 3
    assert len(set(out["steps"])) == 3
    assert (out["final_err_px"] < 1).all()


BAD = [
    ('[target]\ntype = "circle"\nn = 4\nsubset = "first"\nsubset_size = 5\n',
     "target.subset_size: target.subset_size = 5 but the target has 4 points; expected at most 4"),
    ('[target]\ntype = "circle"\nn = 5\nsubset = "random"\n[sweep.grid]\n'
     '"target.subset_size" = [3, 6]\n',
     "sweep.grid.target.subset_size: target.subset_size = 6 but the target has 5 points"),
    ('[target]\nsubset = "first"\nsubset_size = 2\n',
     "target.subset_size: got 2; expected a number >= 3"),
    ('[target]\nsubset = "bset"\n', "target.subset: got 'bset' (did you mean 'best'?)"),
    ('[target]\nn = 5\nsubset = "best"\nsubset_size = 10\n',
     "target.subset_size: target.subset = 'best' would search all C(25, 10) = 3268760 subsets; "
     "expected at most 5000"),
    ('[target]\ntype = "circle"\nn = 3\nsubset = "first"\npose = "SE3(0,0,3)"\n[controller]\n'
     'type = "ibvs_lines"\n',
     "target.subset: not used by controller.type = 'ibvs_lines' (used by "
     f"{', '.join(n for n, f in FEATURES.items() if f.image_points)})"),
    ('[target]\nsubset = "first"\n[desired]\n'
     'pstar = [[412, 412], [412, 612], [612, 612], [612, 412]]\n',
     "target.subset: not used with desired.pstar = [[412.0, 412.0]"),
    ('[target]\nsubset_size = 4\n',
     "target.subset_size: not used with target.subset = 'all'"),
    ('[target]\nsubset = "random"\n[controller]\ndepth = [1.0, 1.0, 2.0, 2.0]\n',
     "controller.depth: one depth a point is not read with target.subset = 'random'"),
]


@pytest.mark.parametrize(("text", "message"), BAD, ids=[m.split(":")[0] + str(i)
                                                       for i, (_, m) in enumerate(BAD)])
@pytest.mark.parametrize("command", ["plan", "run"])
def test_bad_subset_settings_are_one_line_and_exit_2(tmp_path: Path, text, message, command):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    results = tmp_path / "results"
    extra = ["--results", str(results), "--quiet"] if command == "run" else []
    r = CliRunner().invoke(main, [command, str(path), *extra])
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}: ") and message in lines[0], \
        r.output
    assert not results.exists() or not any(results.iterdir())  # nothing was run or stored
