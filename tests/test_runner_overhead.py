"""What `vsexp run` costs besides the engine: the pool's hand-over, the worker's per-row Python,
the default chunk layout, the worker's and the parent's memory, and what planning imports."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import chi

from vsexp.config import advice
from vsexp.config.advice import advise
from vsexp.config.spec import load_experiment
from vsexp.config.sweep import expansion
from vsexp.geometry.camera import CentralCamera, to_camera
from vsexp.run import batch, runner
from vsexp.run.pool import SupervisedPool

ROOT = Path(__file__).resolve().parents[1]
RANDOM_POSES = ('[sweep.random]\ncount = {n}\n"initial.pose" = {{ perturb = '
                '"SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }}\n')


def started_at(seconds: float) -> float:
    """A pool task (module level: the workers import it): when it started, after `seconds`."""
    t = time.time()
    time.sleep(seconds)
    return t


def test_a_finished_worker_gets_its_next_task_before_its_result_is_stored():
    """The caller stores each result (seconds, for a large chunk); meanwhile the worker that
    made it is already on its next task, which was made while the workers computed."""
    made: list[float] = []

    def tasks():
        for k in range(3):
            made.append(time.time())
            yield k, 0.5

    with SupervisedPool(1, started_at) as pool:
        handed = []
        for key, started in pool.run(tasks()):
            handed.append((key, started, time.time()))
            time.sleep(2.0)  # storing the result
    assert [k for k, _, _ in handed] == [0, 1, 2]
    for (_, _, yielded), (_, started, _) in itertools.pairwise(handed):
        assert started < yielded + 1.5  # began while the caller still held the last result
    assert made[2] < handed[1][2]  # task 2 was made before task 1's result was handed over


def _chunk_table(n: int) -> pd.DataFrame:
    """A worker's table of n episodes mixing two depth modes (two engine structures)."""
    from vsexp.config.params import defaults

    table = pd.DataFrame({k: [v] * n for k, v in defaults().items()})
    table["controller.depth"] = ["true" if i % 3 else 1.5 for i in range(n)]
    table["initial.pose"] = [np.eye(4) + i for i in range(n)]  # a distinct object per row
    return table


def test_structures_are_told_apart_without_a_call_per_row(monkeypatch):
    table = _chunk_table(300)
    expected: dict[tuple, list[int]] = {}
    for i, e in enumerate(table.to_dict("records")):
        expected.setdefault(batch.batch_structure(e), []).append(i)
    calls = []
    real = batch.batch_structure
    monkeypatch.setattr(batch, "batch_structure", lambda e: calls.append(1) or real(e))
    assert batch._structures(table) == expected
    assert len(expected) == 2 and len(calls) <= 2 * len(expected)


def test_a_column_of_one_object_is_told_from_one_of_equal_objects():
    """`_one_object` compares the cells' addresses: one object filled in (a default, a
    constant) is one code at once; equal objects that are not one are coded by content."""
    pose = np.eye(4)
    column = np.empty(7, dtype=object)
    column.fill(pose)
    assert batch._one_object(column) and batch._one_object(column[::3])  # a strided view too
    column[4] = pose.copy()  # equal, not the same object
    assert not batch._one_object(column) and batch._one_object(column[:4])
    assert batch._cell_codes(pd.Series(column)).tolist() == [0] * 7
    column[5] = pose + 1
    assert batch._cell_codes(pd.Series(column)).tolist() == [0, 0, 0, 0, 0, 1, 0]


def test_a_row_is_the_records_row_whatever_the_columns_kinds():
    numbers = pd.DataFrame({"a": [1, 2], "b": [0.5, 1.5], "c": [True, False]})
    mixed = numbers.assign(d=["x", "y"], e=[np.eye(4), None])
    for table in (numbers, mixed):
        for i in range(2):
            row, records = batch._row(table, i), table.iloc[[i]].to_dict("records")[0]
            assert list(row) == list(records)
            assert [type(v) for v in row.values()] == [type(v) for v in records.values()]
            assert all(x is y or x == y for x, y in zip(row.values(), records.values(),
                                                         strict=True) if x is not None
                       and not isinstance(x, np.ndarray))


@pytest.mark.parametrize("n", [0, 1, 7])
def test_the_defaults_a_chunk_lacks_are_the_columns_a_value_per_row_makes(n):
    """... a number's column as a list of it per row makes it, any other value's a column of
    that object (text too: not converted to pandas' Arrow text, cell by cell)."""
    from vsexp.config.params import defaults

    table = pd.DataFrame({"controller.gain": np.linspace(0.1, 0.2, n)})
    per_row = pd.DataFrame({k: [v] * n if not n or isinstance(v, int | float) else
                            pd.Series([v] * n, dtype=object)
                            for k, v in defaults().items() if k not in table})
    filled = batch._table(table)
    pd.testing.assert_frame_equal(filled, pd.concat([table, per_row], axis=1))
    for k, v in defaults().items():  # every cell the default's own object: one code at once
        if n and filled[k].dtype == object:
            assert batch._one_object(filled[k].to_numpy()) and filled[k].iloc[0] is v


def _plan(tmp_path: Path, body: str, **kw) -> runner.Plan:
    path = tmp_path / "exp.toml"
    path.write_text('name = "overhead"\n' + body)
    return runner.make_plan(load_experiment(path), tmp_path / "results", **kw)


@pytest.mark.parametrize("n, chunks", [(10, 1), (2_000, 4), (20_000, 4), (100_000, 16)])
def test_the_default_layout_is_equal_chunks_in_a_multiple_of_four(tmp_path, n, chunks):
    plan = _plan(tmp_path, f'[sweep]\nrepeats = {n}\n')
    sizes = [c.size for c in plan.chunks]
    assert len(sizes) == chunks and sum(sizes) == n
    assert max(sizes) - min(sizes) <= max(sizes) // (len(sizes) or 1) + 1
    assert max(sizes) <= runner.MAX_CHUNK_SIZE


def test_the_default_chunk_holds_a_bounded_history(tmp_path):
    """A recorded history makes the chunks smaller: the worker's arrays stay bounded."""
    plan = _plan(tmp_path, '[controller]\nniter = 1000\n[record]\nhistory = "full"\n'
                 '[sweep]\nrepeats = 20000\n')
    per = runner.chunk_bytes_per_episode(plan)
    assert plan.chunk_size * per <= runner.CHUNK_MEMORY_BYTES < (plan.chunk_size + 1) * per
    assert plan.chunk_size < runner.MIN_CHUNK_SIZE


def test_a_worker_records_its_peak_memory_and_stays_under_1_gib(tmp_path):
    """Full history at the default layout: the worker's peak (VmHWM) is in the manifest."""
    path = tmp_path / "exp.toml"
    path.write_text('name = "peak"\n[controller]\neterm = 0.0\nniter = 300\n[record]\n'
                    'history = "full"\n' + RANDOM_POSES.format(n=600))
    res = runner.run(load_experiment(path), tmp_path / "results", workers=1)
    assert res.ok
    chunks = json.loads(res.store.manifest_path.read_text())["chunks"].values()
    assert len(chunks) > 1  # the history cut the sweep
    peaks = [c["peak_mib"] for c in chunks]
    assert all(0 < p < 1024 for p in peaks), peaks


def test_a_plan_of_random_poses_holds_numbers_not_text_or_matrices(tmp_path):
    """Planning and advising 10^5 random poses: no string and no matrix per draw (each would
    take 100+ bytes), only the draws' six numbers, the plan's index and its chunks."""
    n = 100_000
    path = tmp_path / "exp.toml"
    path.write_text('name = "big"\n' + RANDOM_POSES.format(n=n))
    tracemalloc.start()
    try:
        exp = load_experiment(path)
        plan = runner.make_plan(exp, tmp_path / "results")
        advise(exp, plan.episodes)
        held = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
    assert held < 100 * n, held / n
    assert "initial.pose" not in plan.episodes
    assert all(v.ndim < 3 or len(v) < n for v in expansion(exp)._matrices.values())


def test_a_random_pose_chunk_is_the_one_its_text_reads_back(tmp_path):
    """The worker's matrices of random poses are the stored text's, bit for bit."""
    from vsexp.config.poses import parse_poses

    path = tmp_path / "exp.toml"
    path.write_text('name = "rows"\n' + RANDOM_POSES.format(n=50))
    ex = expansion(load_experiment(path))
    pos = np.arange(7, 29)
    text = ex.rows(pos)["initial.pose"].tolist()
    frame = ex.chunk(pos).table()  # the worker's frame: the matrices composed from the parts
    assert np.array_equal(np.stack(frame["initial.pose"].to_list()), parse_poses(text))


def test_planning_imports_no_compiled_kernels_and_no_scipy_stats(tmp_path):
    """The parent plans and advises without numba (the workers' import) or scipy.stats."""
    path = tmp_path / "exp.toml"
    path.write_text('name = "light"\n[noise]\nsigma = 1.0\n' + RANDOM_POSES.format(n=100))
    code = ("import sys\nfrom vsexp.run import runner\nfrom vsexp.config.advice import advise\n"
            "from vsexp.config.spec import load_experiment\n"
            f"exp = load_experiment({str(path)!r})\n"
            f"plan = runner.make_plan(exp, {str(tmp_path / 'r')!r})\n"
            "assert advise(exp, plan.episodes)\n"
            "print([m for m in ('numba', 'scipy.stats', 'vsexp.control.engine')\n"
            "       if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert out.stdout.strip() == "[]", out.stderr


def test_advice_projects_as_the_camera_does():
    rng = np.random.default_rng(3)
    B, N = 400, 5
    table = pd.DataFrame({"camera.f": rng.uniform(4e-3, 16e-3, B),
                          "camera.rho": rng.uniform(5e-6, 2e-5, B),
                          "camera.width": rng.choice([640.0, 1024.0], B),
                          "camera.height": rng.choice([480.0, 1024.0], B),
                          "camera.u0": np.where(rng.uniform(size=B) < 0.5, np.nan, 300.0),
                          "camera.v0": np.nan})

    class Sweep:  # what `_numbers` asks of an experiment: these keys are swept
        @staticmethod
        def swept_keys():
            return list(table.columns)

    class Swept:
        sweep = Sweep

    P_c = rng.normal(0, 1, (B, N, 3)) + np.array([0, 0, 0.5])
    where = np.arange(B)
    w, h = table["camera.width"].to_numpy(), table["camera.height"].to_numpy()
    u0 = np.where(np.isnan(table["camera.u0"]), w / 2, table["camera.u0"])
    cam = CentralCamera(table["camera.f"].to_numpy(), table["camera.rho"].to_numpy(), (w, h),
                        (u0, h / 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        want = cam.project_camera(to_camera(np.broadcast_to(np.eye(4), (B, 4, 4)), P_c))[1]
        got = advice.visible_at_start(Swept, table, where, P_c)
    assert want.any() and not want.all()
    np.testing.assert_array_equal(got, want)


def test_the_chi_distribution_is_scipys():
    x = np.linspace(0.1, 12, 50)
    for m in (2, 8, 32):
        np.testing.assert_allclose(advice._chi_cdf(x, m), chi.cdf(x, m), rtol=1e-12, atol=1e-15)
        for q in (0.05, 0.95):
            assert advice._chi_ppf(q, m) == pytest.approx(chi.ppf(q, m), rel=1e-12)


def test_advice_reads_the_pose_its_swept_parts_make(tmp_path):
    """A start moved by a swept part (not the base pose) is the one warned about."""
    path = tmp_path / "exp.toml"
    path.write_text('name = "parts"\n[initial]\npose = "SE3(0,0,-1)"\n'
                    '[sweep.grid]\n"initial.pose.x" = [0.0, 3.0]\n')
    exp = load_experiment(path)
    (note,) = advise(exp, runner.make_plan(exp, tmp_path / "r").episodes)
    assert note.startswith("1 of 2 episodes start with a target point outside the image")
    assert "initial.pose.x=3" in note
