"""`vsexp show` and `vsexp check` start fast (issue 13): they read the runs from Arrow as numpy
columns and import neither pandas nor scipy, yet print what the pandas implementation printed.

The fresh-process tests run the real command line on an experiment stored by a real run; the
others hold the numpy summary, its text and the expectations' aggregates against pandas itself
(the summary as it was computed with a pandas group-by, kept here as the reference)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from click.testing import CliRunner
from runner_helpers import cli_in_fresh_process

from vsexp.cli import main
from vsexp.common.metrics import STATUSES
from vsexp.config.expect import check, format_outcomes, from_resolved, metric_value
from vsexp.run.runner import stored_experiment
from vsexp.store import store
from vsexp.store.columns import Columns
from vsexp.store.summary import MOTION_COLUMNS, summarize, summary_columns, table_text

SLOW = ("pandas", "scipy", "scipy.spatial", "matplotlib", "numba", "duckdb")

EXPERIMENT = """name = "startup"
seed = 1
[controller]
type = "ibvs"
[sweep.grid]
"controller.gain" = [0.08, 0.12]
[sweep.random]
count = 2
"initial.pose" = { perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }
[expect]
converged_fraction = { min = 1.0, by = "controller.gain" }
"p90.steps" = { max = 1000, where = { "controller.gain" = 0.08 } }
"std.final_err_px" = { max = 100, status = "converged" }
[[expect.compare]]
by = "controller.gain"
metric = "median_steps"
decreasing = [0.08, 0.12]
"""


def _fresh(tmp: Path, *args: str) -> tuple[int, list[str], str]:
    """(exit code, slow modules held, standard output) of `vsexp ARGS` in a fresh process."""
    code, held, r = cli_in_fresh_process(tmp, SLOW, *args)
    return code or 0, held, r.stdout


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> Path:
    """A result database holding EXPERIMENT, run for real (4 episodes, 2 groups, 2 parts)."""
    root = tmp_path_factory.mktemp("startup")
    (root / "startup.toml").write_text(EXPERIMENT)
    r = CliRunner().invoke(main, ["run", str(root / "startup.toml"), "--results",
                                  str(root / "results"), "-w", "1", "-q", "--chunk-size", "2"])
    assert r.exit_code == 0, r.output
    return root / "results"


def _pandas_summary(runs: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """The summary as `vsexp show` computed it with pandas before issue 13 (the reference)."""
    df = runs.copy()
    if "episode_index" in df.columns:
        df = df.sort_values("episode_index", kind="stable")
    present = set(df["status"]) if "status" in df.columns else set()
    statuses = [s for s in STATUSES if s == "converged" or s in present]
    for s in statuses:
        df[f"_frac_{s}"] = (df["status"] == s).astype(float)
    df["_error"] = (df["status"] == "error").astype(int)
    df["_left"] = (df["first_left_image"] >= 0).astype(int) if "first_left_image" in df else 0
    keys = by if by else [pd.Series("all", index=df.index, name="episodes")]
    grouped = df.groupby(keys, sort=False, dropna=False)
    columns = {"n": grouped.size()}
    for s in statuses:
        columns[s] = grouped[f"_frac_{s}"].mean().round(3)
    columns["steps_med"] = grouped["steps"].median()
    columns["steps_p90"] = grouped["steps"].quantile(0.9)
    for name, col in (("err_px_med", "final_err_px"), ("pose_t_med", "pose_err_t"),
                      ("pose_r_med", "pose_err_r")):
        columns[name] = grouped[col].median()
    columns["retreat_max"] = grouped["retreat"].max()
    columns["min_depth"] = grouped["min_depth"].min()
    columns["n_left_image"] = grouped["_left"].sum()
    for name, col, how in MOTION_COLUMNS:
        if col in df.columns and df[col].notna().any():
            columns[name] = getattr(grouped[col], how)()
    columns["errors"] = grouped["_error"].sum()
    return pd.DataFrame(columns).reset_index()


def test_show_and_check_import_neither_pandas_nor_scipy(stored, tmp_path):
    for args in (["show", "startup"], ["show", "startup", "--by", "status"], ["check", "startup"]):
        code, held, text = _fresh(tmp_path, *args, "--results", stored)
        assert code == 0 and held == [], (args, held, text)


def test_show_prints_the_pandas_summary_text(stored, tmp_path):
    runs = store.Store(stored, "startup").load_runs()
    for by in ([], ["status"], ["controller.gain", "status"]):
        options = [x for c in by for x in ("--by", c)]
        _, _, text = _fresh(tmp_path, "show", "startup", "--results", stored, *options)
        expected = _pandas_summary(runs, by or ["controller.gain"])  # swept: the default
        assert text.splitlines()[3:] == expected.to_string(index=False).splitlines(), by


def test_check_prints_the_outcomes_of_the_experiment_as_run(stored, tmp_path):
    m = store.Store(stored, "startup").read_manifest()
    runs = store.Store(stored, "startup").load_runs()
    expected = format_outcomes(check(stored_experiment(m).expect, runs))  # the file, reparsed
    code, _, text = _fresh(tmp_path, "check", "startup", "--results", stored)
    source = (f"expectations of {m.experiment_file} (recorded in "
              f"{store.Store(stored, 'startup').manifest_path} by its last run):")
    assert code == 0 and text.strip() == f"{source}\n{expected}"
    assert "[controller.gain=0.12]" in text and "along controller.gain" in text
    assert from_resolved(m.expect, "here") == stored_experiment(m).expect


def test_check_judges_by_the_expectations_recorded_not_the_file_text(stored, tmp_path):
    copy = tmp_path / "results"
    (copy / "startup").mkdir(parents=True)
    src = store.Store(stored, "startup")
    for kind in ("runs",):
        (copy / "startup" / kind).mkdir()
        for p in src.folder(kind).glob("*.parquet"):
            (copy / "startup" / kind / p.name).write_bytes(p.read_bytes())
    m = src.read_manifest()
    m.experiment_text += "\n[camera]\nbogus = 1\n"  # a file a later vsexp no longer loads
    s = store.Store(copy, "startup")
    s.write_manifest(m)
    r = CliRunner().invoke(main, ["check", "startup", "--results", str(copy)])
    assert r.exit_code == 0 and "5 of 5 expectations hold" in r.output, r.output
    m.expect["checks"][1]["max"] = "lots"
    s.write_manifest(m)
    r = CliRunner().invoke(main, ["check", "startup", "--results", str(copy)])
    assert r.exit_code == 2
    line, = r.output.strip().splitlines()
    assert line == (f"error: {s.manifest_path}: not a valid manifest (expect.checks[1].max: "
                    "got 'lots'; expected a number or null); run the experiment again with "
                    "--force to recompute it")


def test_columns_hold_what_pandas_reads(tmp_path):
    old = pa.table({"episode_index": [3, 1], "steps": pa.array([5, 7], pa.int64()),
                    "status": ["converged", None], "ok": [True, False],
                    "star_u": pa.array([[1.0, 2.0], None], pa.list_(pa.float64()))})
    new = pa.table({"episode_index": [0, 2], "steps": pa.array([None, 9], pa.int64()),
                    "status": ["diverged", "converged"], "ok": [None, True],
                    "star_u": pa.array([[3.0], [4.0]], pa.list_(pa.float64())),
                    "depth_err": [0.5, None]})  # a newer column: absent from the old part
    table = pa.concat_tables([old, new], promote_options="permissive")
    order = np.argsort(np.array([3, 1, 0, 2]), kind="stable")
    cols, df = Columns(table, order), Columns(table, order).to_pandas()
    assert cols.columns == list(df.columns) and len(cols) == len(df) == 4
    for c in df.columns:
        expected = np.asarray(df[c])
        assert cols[c].dtype == expected.dtype, c
        assert [repr(x) for x in cols[c].tolist()] == [repr(x) for x in expected.tolist()], c
    assert df["episode_index"].tolist() == [0, 1, 2, 3]


def _random_runs(rng: np.random.Generator, n: int) -> pd.DataFrame:
    floats = rng.normal(size=n) * 10.0 ** rng.integers(-8, 8)
    floats[rng.random(n) < 0.2] = np.nan
    return pd.DataFrame({
        "episode_index": rng.permutation(n), "status": rng.choice(
            ["converged", "diverged", "error", "left_image"], n, p=[0.6, 0.2, 0.1, 0.1]),
        "steps": rng.integers(1, 300, n), "final_err_px": rng.exponential(size=n),
        "pose_err_t": floats, "pose_err_r": np.full(n, np.nan), "retreat": rng.random(n),
        "min_depth": rng.random(n) + 0.5, "first_left_image": rng.integers(-1, 5, n),
        "path_ratio": rng.random(n) * 1e7, "max_excursion": np.where(rng.random(n) < .5, 1., 2.),
        "gain": rng.choice([0.04, 0.08, np.nan], n), "depth": rng.choice(["true", "1.0"], n),
        "flag": rng.random(n) < 0.5, "width": rng.choice([640, 1024], n)})


@pytest.mark.parametrize("seed", range(12))
def test_summary_equals_the_pandas_group_by_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    runs = _random_runs(rng, int(rng.integers(1, 60)))
    by = list(rng.choice(["gain", "depth", "flag", "width", "status"], int(rng.integers(0, 3)),
                         replace=False))
    expected = _pandas_summary(runs, by)
    got = summarize(runs, by)
    pd.testing.assert_frame_equal(got, expected, check_exact=True, check_dtype=False)
    assert [str(got[c].dtype) for c in by] == [str(expected[c].dtype) for c in by]
    assert table_text(summary_columns(runs, by)) == expected.to_string(index=False)


@pytest.mark.parametrize("seed", range(30))
def test_table_text_equals_pandas_to_string(seed):
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(1, 8))
    scale = 10.0 ** rng.integers(-9, 10)
    cols = {
        "f": rng.normal(size=n) * scale, "long header name": rng.integers(-5, 10 ** 6, n),
        "b": rng.random(n) < 0.5, "s": np.array(rng.choice(["a", "bc\td", "é"], n), dtype=object),
        "o": np.array([[None, np.nan, True, 1.5][i % 4] for i in range(n)], dtype=object),
        "r": np.round(rng.random(n), int(rng.integers(0, 4))), "z": np.zeros(n),
    }
    cols["f"][rng.random(n) < 0.3] = rng.choice([np.nan, np.inf, -np.inf])
    assert table_text(cols) == pd.DataFrame(cols).to_string(index=False)


@pytest.mark.parametrize("seed", range(10))
def test_metric_values_equal_pandas_series_methods(seed):
    rng = np.random.default_rng(200 + seed)
    n = int(rng.integers(1, 700))
    x = rng.normal(size=n) * 10.0 ** rng.integers(-3, 4)
    x[rng.random(n) < 0.1] = np.nan
    runs = pd.DataFrame({"status": "converged", "pose_err_t": x})
    s = runs["pose_err_t"]
    for head, expected in (("mean", s.mean()), ("median", s.median()), ("std", s.std()),
                           ("min", s.min()), ("max", s.max()), ("p90", s.quantile(0.9)),
                           ("p7", s.quantile(0.07))):
        got = metric_value(f"{head}.pose_err_t", runs)
        assert got == expected or (math.isnan(got) and math.isnan(expected)), head
    assert metric_value("fraction.pose_err_t", runs, 0.1) == float((s > 0.1).mean())


def test_parts_whose_columns_do_not_fit_together_are_one_line_exit_2(stored, tmp_path):
    copy = tmp_path / "results"
    shutil.copytree(stored, copy)
    s = store.Store(copy, "startup")
    parts = s.parts("runs", s.read_manifest())
    assert len(parts) == 2
    table = store._read_part(parts[1])
    at = table.column_names.index("initial.pose")
    s.write_part("runs", parts[1].stem, table.set_column(  # a pose stored as a list of numbers
        at, "initial.pose", pa.array([[1.0]] * len(table), pa.list_(pa.float64()))))
    for command in ("show", "check"):
        r = CliRunner().invoke(main, [command, "startup", "--results", str(copy)])
        assert r.exit_code == 2, r.output
        line, = r.output.strip().splitlines()
        assert line.startswith(f"error: {s.folder('runs')}: parts that do not fit together (")


EXPERIMENTS = sorted((Path(__file__).parent.parent / "experiments").glob("**/*.toml"))


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.stem)
def test_the_recorded_expectations_read_back_as_parsed(path):
    # what `vsexp check` reads (the manifest's JSON) is the [expect] the file parses to
    from vsexp.config.spec import load_experiment

    expect = load_experiment(path, []).expect
    assert from_resolved(json.loads(json.dumps(expect.resolved())), str(path)) == expect
