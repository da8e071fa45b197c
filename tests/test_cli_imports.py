"""What each command imports, checked without timing: a command loads a heavy library only when
it needs it (issue 13, `bench/bench_cli.py` measures the time). Each command runs in a fresh
process, which then lists the heavy modules it holds."""

from __future__ import annotations

from pathlib import Path

import pytest
from runner_helpers import cli_in_fresh_process

HEAVY = ("matplotlib", "pandas", "numpy", "pyarrow", "scipy", "numba", "duckdb", "cv2", "dask",
         "distributed", "vsexp.geometry.kernels", "vsexp.control.engine")

EXPERIMENT = """name = "two"
seed = 1
[controller]
type = "ibvs"
[sweep.random]
count = 2
"initial.pose" = { perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }
[expect]
converged_fraction = { min = 1.0 }
"""


def _held(tmp: Path, *args: str) -> tuple[set[str], str]:
    """(heavy modules held after `vsexp ARGS` in a fresh process, its standard output)."""
    code, held, r = cli_in_fresh_process(tmp, HEAVY, *args)
    assert code in (0, None), r.stdout + r.stderr
    return set(held), r.stdout


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> tuple[Path, Path, set[str]]:
    """(the experiment file, a result database holding it, run once for real, and the heavy
    modules that run's own process held)."""
    root = tmp_path_factory.mktemp("imports")
    toml = root / "two.toml"
    toml.write_text(EXPERIMENT)
    held, _ = _held(root, "run", toml, "--results", root / "results", "--workers", "1", "-q")
    return toml, root / "results", held


def test_run_leaves_the_engine_and_numba_to_its_worker(stored):
    # the parent plans, checks and stores; the engine and its kernels run in the worker
    assert not stored[2] & {"numba", "vsexp.geometry.kernels", "vsexp.control.engine", "matplotlib",
                            "duckdb", "cv2", "dask", "distributed"}, stored[2]


def test_help_lists_the_plugins_and_imports_nothing_heavy(tmp_path):
    held, text = _held(tmp_path, "--help")
    assert "report" in text and "plot" in text
    assert not held, held  # not even numpy: listing a plugin reads its click command alone
    for plugin in ("report", "plot"):
        held, text = _held(tmp_path, plugin, "--help")
        assert "--results" in text and not held & {"matplotlib", "pandas", "duckdb"}, held


def test_ls_reads_manifests_and_part_footers_alone(stored, tmp_path):
    held, text = _held(tmp_path, "ls", "--results", stored[1])
    assert "two" in text and "2/2" in text
    assert held <= {"numpy", "pyarrow"}, held  # pyarrow (and its numpy) read the parts' footers


def test_plan_show_and_check_load_no_engine_and_no_plotting(stored, tmp_path):
    toml, results, _ = stored
    for args, says in ((["plan", toml, "--results", results], "episodes 2"),
                       (["show", "two", "--results", results], "experiment two"),
                       (["check", "two", "--results", results], "1 of 1 expectations hold")):
        held, text = _held(tmp_path, *args)
        assert says in text, text
        assert not held & {"numba", "vsexp.geometry.kernels", "vsexp.control.engine", "matplotlib",
                           "duckdb", "cv2", "dask", "distributed"}, (args, held)
