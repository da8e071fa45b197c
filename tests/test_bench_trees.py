"""bench/bench_trees.py: a reference commit extracted and measured against the working tree in
one run, a commit the repository lacks named and skipped, and the bench's own pose maps."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from scipy.linalg import expm

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "bench" / "bench_trees.py"
sys.path.insert(0, str(SCRIPT.parent))

import bench_trees  # noqa: E402  (bench/ is no package)


def test_se3_exp_is_the_matrix_exponential_of_the_twist():
    xi = np.random.default_rng(5).normal(size=(6, 6))
    xi[0, 3:] = 0  # a pure translation, and a tiny rotation, take the small-angle branch
    xi[1, 3:] = 1e-10
    for x, T in zip(xi, bench_trees.se3_exp(xi), strict=True):
        twist = np.zeros((4, 4))
        twist[:3, :3] = [[0, -x[5], x[4]], [x[5], 0, -x[3]], [-x[4], x[3], 0]]
        twist[:3, 3] = x[:3]
        np.testing.assert_allclose(T, expm(twist), atol=1e-12)
    c, s = np.cos(0.6), np.sin(0.6)
    np.testing.assert_allclose(bench_trees.trans_rz(1, 1, -3, 0.6),
                               [[c, -s, 0, 1], [s, c, 0, 1], [0, 0, 1, -3], [0, 0, 0, 1]],
                               atol=1e-15)


def test_reference_tree_against_working_tree_and_a_missing_commit_skipped(tmp_path):
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()
    # the harness is under test, not the kernels: numba would compile a fresh tree's kernels
    # for 15 s of CPU (its cache is keyed by the source's path), so they run as Python here
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    p = subprocess.run([sys.executable, str(SCRIPT), "--refs", "HEAD", "0000000deadbeef",
                        "--cases", "ibvs B=1", "--quick", "--repeat", "1", "--no-visp",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=600,
                       env=env)
    assert p.returncode == 0, p.stderr
    assert "reference commit 0000000deadbeef is not in this repository" in p.stdout
    assert (tmp_path / "trees" / head / "vsexp" / "__init__.py").is_file()
    rows = [line.split() for line in p.stdout.splitlines() if line.startswith("ibvs B=1")]
    assert len(rows) == 1, p.stdout  # one table (HEAD's), no "(steps differ)" in its row
    old, new, ratio = (float(x.replace(",", "")) for x in rows[0][3:6])
    assert old > 0 and new > 0 and abs(ratio - new / old) < 0.011  # shown rounded
    low, high = (float(x) for x in rows[0][6].split("–"))
    assert low <= high
    md = (tmp_path / "trees.md").read_text()
    assert "not in this repository" in md and "| ibvs B=1 | 1 |" in md
