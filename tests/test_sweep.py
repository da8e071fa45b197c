"""Sweep expansion: products, pairing, random draws, identities, seeds, groups, round trips."""

from __future__ import annotations

import hashlib
import itertools
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from vsexp.config.params import PARAMS, STRUCTURAL_KEYS
from vsexp.config.poses import parse_pose
from vsexp.config.spec import load_experiment
from vsexp.config.sweep import episode_params, expand
from vsexp.geometry import se3

BRIEF = """
seed = 11
[sweep]
repeats = 3
[sweep.grid]
"controller.gain" = [0.04, 0.08, 0.16]
"noise.sigma" = { linspace = [0, 2, 5] }
[sweep.zip]
"controller.depth" = [1.0, 3.0, 10.0]
"controller.eterm" = [0.5, 0.5, 1.0]
[sweep.random]
count = 100
"controller.vmax" = { uniform = [0.5, 2.0] }
"camera.f" = { normal = [0.008, 0.0002] }
"initial.pose" = { perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }
"""


def load(tmp_path: Path, text: str, overrides: tuple[str, ...] = (), name: str = "e.toml"):
    p = tmp_path / name
    p.write_text(text)
    return load_experiment(p, overrides)


@pytest.fixture(scope="module")
def brief(tmp_path_factory: pytest.TempPathFactory):
    exp = load(tmp_path_factory.mktemp("brief"), BRIEF)
    return exp, expand(exp)


def test_brief_example_shape_and_columns(brief) -> None:
    exp, t = brief
    assert len(t) == len(exp.sweep) == 3 * 5 * 3 * 100 * 3
    assert list(t.columns) == ["episode_id", "seed", "group", "controller.gain", "noise.sigma",
                               "controller.depth", "controller.eterm", "controller.vmax",
                               "camera.f", "initial.pose"]
    assert t["seed"].dtype == np.uint64
    assert t["controller.gain"].dtype == np.float64
    assert t["episode_id"].is_unique
    assert t["group"].nunique() == 1  # nothing structural is swept


def test_grid_is_a_product_and_zip_pairs(brief) -> None:
    _, t = brief
    combos = set(zip(t["controller.gain"], t["noise.sigma"], t["controller.depth"], strict=True))
    expected = set(itertools.product([0.04, 0.08, 0.16], np.linspace(0, 2, 5), [1.0, 3.0, 10.0]))
    assert combos == expected
    pairs = set(zip(t["controller.depth"], t["controller.eterm"], strict=True))
    assert pairs == {(1.0, 0.5), (3.0, 0.5), (10.0, 1.0)}
    # every (grid, zip) point carries all 100 draws times 3 repeats
    sizes = t.groupby(["controller.gain", "noise.sigma", "controller.depth"]).size()
    assert (sizes == 300).all()


def test_episode_ids_are_sorted_readable_identities(brief) -> None:
    _, t = brief
    first = t["episode_id"].iloc[0]
    assert first == ("controller.depth=1,controller.eterm=0.5,controller.gain=0.04,"
                     "noise.sigma=0,draw=0,rep=0")
    parts = [p.split("=", 1)[0] for p in first.split(",")]
    named = parts[:-2]
    assert named == sorted(named) and parts[-2:] == ["draw", "rep"]


def test_seed_is_a_hash_of_master_seed_and_id(brief) -> None:
    exp, t = brief
    row = t.iloc[1234]
    digest = hashlib.blake2b(f"{exp.seed}|{row['episode_id']}".encode(), digest_size=8).digest()
    assert int(row["seed"]) == int.from_bytes(digest, "little")
    assert t["seed"].is_unique


def test_seeds_follow_identity_not_position(tmp_path: Path) -> None:
    a = expand(load(tmp_path, '[sweep.grid]\n"controller.gain" = [0.1, 0.2, 0.3]\n', name="a.toml"))
    b = expand(load(tmp_path, '[sweep.grid]\n"controller.gain" = [0.3, 0.1, 0.2]\n', name="b.toml"))
    assert list(a["episode_id"]) != list(b["episode_id"])  # another row order ...
    pa_, pb = (dict(zip(x["episode_id"], x["seed"], strict=True)) for x in (a, b))
    assert pa_ == pb  # ... the same episodes with the same seeds
    # more repeats keep the existing episodes and their seeds
    c = expand(load(tmp_path, '[sweep]\nrepeats = 3\n[sweep.grid]\n"controller.gain" = '
                    "[0.1, 0.2, 0.3]\n", name="c.toml"))
    pc = dict(zip(c["episode_id"], c["seed"], strict=True))
    assert len(pc) == 9 and all(pc[k] == v for k, v in pa_.items())
    # another master seed changes every seed
    d = expand(load(tmp_path, 'seed = 1\n[sweep.grid]\n"controller.gain" = [0.1, 0.2, 0.3]\n',
                    name="d.toml"))
    assert not set(d["seed"]) & set(a["seed"])


def test_no_sweep_is_one_episode(tmp_path: Path) -> None:
    t = expand(load(tmp_path, ""))
    assert list(t["episode_id"]) == ["rep=0"] and list(t.columns) == ["episode_id", "seed",
                                                                       "group"]


def test_ranges(tmp_path: Path) -> None:
    exp = load(tmp_path, '[sweep.grid]\n"camera.f" = { logspace = [-3, -2, 3] }\n'
               '"controller.niter" = { linspace = [100, 300, 3] }\n')
    assert exp.sweep.grid["camera.f"] == pytest.approx([1e-3, 10**-2.5, 1e-2])
    assert exp.sweep.values_of("controller.niter") == [100, 200, 300]
    assert exp.resolved()["sweep"]["grid"]["controller.niter"] == [100, 200, 300]
    t = expand(exp)
    assert t["controller.niter"].dtype == np.int64 and len(t) == 9


def test_shorthand_axis_under_sweep(tmp_path: Path) -> None:
    a = load(tmp_path, '[sweep]\n"noise.sigma" = [0, 1]\n', name="a.toml")
    b = load(tmp_path, '[sweep.grid]\n"noise.sigma" = [0, 1]\n', name="b.toml")
    c = load(tmp_path, "[sweep.grid.noise]\nsigma = [0, 1]\n", name="c.toml")
    assert a.sweep.grid == b.sweep.grid == c.sweep.grid == {"noise.sigma": [0.0, 1.0]}
    assert a.spec_hash == b.spec_hash == c.spec_hash


def test_random_draws(brief) -> None:
    _, t = brief
    draws = t.drop_duplicates(["controller.vmax"])
    assert len(draws) == 100  # 100 draws, shared by every grid point and repeat
    assert t["controller.vmax"].between(0.5, 2.0).all()
    # the same draw index carries the same values wherever it appears
    by_draw = t.assign(draw=t["episode_id"].str.extract(r"draw=(\d+)")[0])
    assert (by_draw.groupby("draw")["camera.f"].nunique() == 1).all()


def test_random_normal_moments(tmp_path: Path) -> None:
    t = expand(load(tmp_path, '[sweep.random]\ncount = 20000\n"noise.sigma" = '
                    "{ normal = [1.0, 0.2] }\n"))
    x = t["noise.sigma"].to_numpy()
    assert abs(x.mean() - 1.0) < 5 * 0.2 / np.sqrt(len(x))
    assert abs(x.std() - 0.2) < 0.01


def test_loguniform_and_choice(tmp_path: Path) -> None:
    t = expand(load(tmp_path, '[sweep.random]\ncount = 4000\n"camera.f" = '
                    "{ loguniform = [0.001, 0.1] }\n"
                    '"controller.jacobian" = { choice = ["current", "mean"] }\n'))
    f = np.log10(t["camera.f"].to_numpy())
    assert f.min() >= -3 and f.max() <= -1
    assert abs(np.mean(f < -2) - 0.5) < 0.05  # log-uniform: half the mass below the geometric mean
    counts = t["controller.jacobian"].value_counts()
    assert set(counts.index) == {"current", "mean"} and counts.min() > 1800
    assert t["group"].nunique() == 2  # the Jacobian choice is structural


def test_random_streams_are_per_key(tmp_path: Path) -> None:
    one = expand(load(tmp_path, '[sweep.random]\ncount = 50\n"noise.sigma" = '
                      "{ uniform = [0, 1] }\n", name="a.toml"))
    two = expand(load(tmp_path, '[sweep.random]\ncount = 50\n"camera.f" = { uniform = [0.007, '
                      '0.009] }\n"noise.sigma" = { uniform = [0, 1] }\n', name="b.toml"))
    np.testing.assert_array_equal(one["noise.sigma"], two["noise.sigma"])
    other = expand(load(tmp_path, 'seed = 5\n[sweep.random]\ncount = 50\n"noise.sigma" = '
                        "{ uniform = [0, 1] }\n", name="c.toml"))
    assert not np.allclose(one["noise.sigma"], other["noise.sigma"])


def test_perturbation_spread(tmp_path: Path) -> None:
    t = expand(load(tmp_path, '[sweep.random]\ncount = 3000\n"initial.pose" = { perturb = '
                    '"SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }\n'))
    T0 = parse_pose("SE3(1,1,-3)*SE3.Rz(0.6)")
    T = np.stack([parse_pose(s) for s in t["initial.pose"]])
    d = np.linalg.norm(T[:, :3, 3] - T0[:3, 3], axis=1)
    assert d.max() <= 0.2 + 1e-9
    # uniform in the ball: the radius's cube is uniform, so a quarter of the draws lie
    # within radius 0.2 * 0.25**(1/3)
    assert abs(np.mean(d < 0.2 * 0.25 ** (1 / 3)) - 0.25) < 0.03
    angle = se3.rotation_angle(se3.inv(T0) @ T)
    assert angle.max() <= 0.1 + 1e-9 and abs(angle.mean() - 0.05) < 0.005
    axis = se3.log(se3.inv(T0) @ T)[:, 3:] / angle[:, None]
    assert np.all(np.abs(axis.mean(axis=0)) < 0.06)  # no preferred direction


def test_groups_follow_structural_values(tmp_path: Path) -> None:
    exp = load(tmp_path, '[sweep.grid]\n"controller.type" = ["ibvs", "pbvs"]\n'
               '"target.n" = [2, 3]\n"controller.gain" = [0.05, 0.1]\n')
    t = expand(exp)
    assert set(STRUCTURAL_KEYS) >= {"controller.type", "target.n"}
    assert t["group"].nunique() == 4
    assert (t.groupby(["controller.type", "target.n"])["group"].nunique() == 1).all()
    assert t["group"].str.fullmatch(r"[0-9a-f]{10}").all()
    # the group depends on values, not on which other keys are swept
    solo = expand(load(tmp_path, '[controller]\ntype = "pbvs"\n[target]\nn = 3\n', name="s.toml"))
    pbvs3 = t[(t["controller.type"] == "pbvs") & (t["target.n"] == 3)]["group"].iloc[0]
    assert solo["group"].iloc[0] == pbvs3


def test_episode_params_decode(tmp_path: Path) -> None:
    exp = load(tmp_path, """
[sweep.grid]
"controller.depth" = ["true", 1.0, [1.0, 2.0, 3.0, 4.0]]
"controller.gain" = [0.1, [0.1, 0.1, 0.1, 0.2, 0.2, 0.2]]
"record.history" = ["none", 5]
"initial.pose" = ["SE3(1,1,-3)*SE3.Rz(0.6)", { t = [0, 0, -2], rpy = [0, 0, 0.1] }]
""")
    t = expand(exp)
    assert len(t) == 3 * 2 * 2 * 2
    assert set(t["controller.depth"]) == {"true", "1.0", "[1.0, 2.0, 3.0, 4.0]"}
    seen = set()
    for _, row in t.iterrows():
        p = episode_params(exp, row)
        assert set(p) == set(PARAMS)
        assert p["controller.depth"] in ("true", 1.0, [1.0, 2.0, 3.0, 4.0])
        assert p["controller.gain"] in (0.1, [0.1, 0.1, 0.1, 0.2, 0.2, 0.2])
        assert p["record.history"] in ("none", 5)
        parse_pose(p["initial.pose"])
        seen.add(repr((p["controller.depth"], p["controller.gain"], p["record.history"],
                       p["initial.pose"])))
        assert p["controller.niter"] == exp.base["controller.niter"]
    assert len(seen) == len(t)
    np.testing.assert_allclose(parse_pose(t["initial.pose"].iloc[-1]),
                               se3.trans(0, 0, -2) @ se3.rz(0.1), atol=1e-12)


def test_parquet_round_trip(brief, tmp_path: Path) -> None:
    _, t = brief
    path = tmp_path / "episodes.parquet"
    pq.write_table(pa.Table.from_pandas(t, preserve_index=False), path)
    back = pq.read_table(path).to_pandas()
    assert list(back.columns) == list(t.columns)
    assert back["seed"].dtype == np.uint64
    pd.testing.assert_frame_equal(back, t, check_dtype=False)


def test_expansion_is_deterministic(tmp_path: Path) -> None:
    a = expand(load(tmp_path, BRIEF, name="a.toml"))
    b = expand(load(tmp_path, BRIEF, name="b.toml"))
    pd.testing.assert_frame_equal(a, b)


def test_brief_blocks_verbatim(tmp_path: Path) -> None:
    """The syntax examples of the design brief, as written (random keys in a file of their own,
    since a key may be swept by one block only)."""
    products = load(tmp_path, """
[sweep]
repeats = 3                      # same parameters, different seeds
[sweep.grid]                     # Cartesian product
"controller.gain" = [0.04, 0.08, 0.16]
"noise.sigma" = { linspace = [0, 2, 5] }      # also logspace = [a, b, n] (exponents like numpy)
[sweep.zip]                      # paired axes, equal lengths
"controller.depth" = [1.0, 3.0, 10.0]
"controller.eterm" = [0.5, 0.5, 1.0]
""", name="p.toml")
    assert len(expand(products)) == 3 * 5 * 3 * 3
    random = load(tmp_path, """
[sweep.random]                   # random sampling, count and distributions, seeded by master seed
count = 100
"controller.gain" = { uniform = [0.02, 0.2] }
"noise.sigma" = { normal = [1.0, 0.2] }
"initial.pose" = { perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }
""", name="r.toml")
    t = expand(random)
    assert len(t) == 100 and t["controller.gain"].between(0.02, 0.2).all()
    assert t["initial.pose"].str.startswith("SE3(").all() and t["initial.pose"].nunique() == 100


def test_random_starts_behind_the_target_are_episodes_not_errors(tmp_path):
    # a wide random spread may put a few starts behind the target: the sweep runs, and those
    # episodes end as behind_camera at step 0 (an explicit pose behind it is still refused)
    from vsexp.run.batch import run_chunk

    path = tmp_path / "wide.toml"
    path.write_text('[sweep.random]\ncount = 40\n"initial.pose" = { perturb = "SE3(0,0,-0.1)", '
                    'translation = 0.5 }\n[controller]\nniter = 3\n')
    exp = load_experiment(path)
    table = expand(exp)
    runs = run_chunk([episode_params(exp, r) for _, r in table.iterrows()],
                     table["seed"].tolist()).runs
    behind = runs["status"] == "behind_camera"
    assert 0 < behind.sum() < len(runs)
    assert (runs.loc[behind, "steps"] == 0).all()
