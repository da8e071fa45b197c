"""A corrupted entry of numba's cache (random bytes over an `.nbi` index or an `.nbc` data file)
is named in one line, moved aside and compiled afresh: the run completes with the results of an
intact cache, in workers (their fork server loads the cache) and in the `vsexp` process (real
`vsexp run` processes, real engine, real Parquet)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from runner_helpers import assert_same_results, cli_env, frames

from vsexp.geometry import jit, kernels

EXPERIMENT = """\
name = "t_cache"
seed = 5

[controller]
type = "ibvs"

[noise]
sigma = 0.3

[sweep.random]
count = 6
"initial.pose" = { perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }
"""
KERNEL = kernels.view_points
"""A kernel every run of it calls, in workers and in this process (the fused steps do the rest:
their step 0 and final view included)."""
# `vsexp run` in this process with every kernel compiled (or loaded): a call of a small run
# would otherwise run interpreted and never read the cache
COMPILED_HERE = """
import sys
from vsexp.geometry import jit, kernels
jit.BUDGET_S = 0.0
from vsexp.cli import main
main(sys.argv[1:])
"""


def _run(args: list[str], cache: Path, here: bool, cwd: Path) -> subprocess.CompletedProcess:
    command = [sys.executable, "-c", COMPILED_HERE] if here else \
        [sys.executable, "-m", "vsexp.cli"]
    return subprocess.run([*command, "run", *args, *([] if here else ["--workers", "1"])],
                          env=cli_env(NUMBA_CACHE_DIR=str(cache)), cwd=cwd,
                          capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def warm(tmp_path_factory) -> tuple[Path, Path, Path]:
    """The experiment's file, its results with an intact cache, and that cache (this session's
    own, every kernel of the run compiled into it: once per machine)."""
    root = tmp_path_factory.mktemp("cache_repair")
    toml = root / "t_cache.toml"
    toml.write_text(EXPERIMENT)
    cache = Path(os.environ.get("NUMBA_CACHE_DIR") or jit.cache_dir())
    out = _run([str(toml), "--results", str(root / "ref"), "-q"], cache, True, root)
    assert out.returncode == 0, out.stderr
    return toml, root / "ref", cache


@pytest.mark.parametrize("here", [False, True], ids=["workers", "here"])
@pytest.mark.parametrize("suffix", [".nbi", ".nbc"])
def test_a_corrupted_cache_entry_is_named_moved_aside_and_compiled_afresh(
        warm, tmp_path, here, suffix):
    toml, reference, session = warm
    cache = tmp_path / "numba"
    shutil.copytree(session, cache, ignore=shutil.ignore_patterns("*.lock", "*.corrupt"))
    KERNEL._use_cache()  # enabled lazily: where its entry is
    index = cache / Path(KERNEL._cache._cache_file._index_path).relative_to(session)
    bad = index if suffix == ".nbi" else max(
        index.parent.glob(f"{index.name.removesuffix('.nbi')}.*.nbc"),
        key=lambda p: p.stat().st_mtime)  # the entry of this source (older ones are stale)
    data = bytearray(bad.read_bytes())
    data[:256] = np.random.default_rng(7).bytes(min(256, len(data)))
    bad.write_bytes(bytes(data))

    results = tmp_path / "results"
    out = _run([str(toml), "--results", str(results), "-q"], cache, here, tmp_path)
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr and "Aborted" not in out.stderr
    said = [line for line in out.stderr.splitlines() if "could not be read" in line]
    assert len(said) == 1 and f"numba's cache entry {bad} could not be read" in said[0], \
        out.stderr
    assert f"moved aside to {bad.name}.corrupt" in said[0]
    assert Path(f"{bad}.corrupt").read_bytes() == bytes(data)
    if here:  # compiled afresh, and said so at once, --quiet as it is (it explains a pause)
        assert f"vsexp: compiling kernels.view_points for this machine (once, about 1 s; " \
               f"cached in {cache})" in out.stderr.splitlines(), out.stderr
    assert_same_results(frames(results, "t_cache"), frames(reference, "t_cache"))

    # the next run finds nothing to repair
    again = _run([str(toml), "--results", str(tmp_path / "again"), "-q"], cache, here, tmp_path)
    assert again.returncode == 0 and "could not be read" not in again.stderr, again.stderr
    assert_same_results(frames(tmp_path / "again", "t_cache"), frames(reference, "t_cache"))
