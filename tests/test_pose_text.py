"""The canonical pose text written by array operations (`poses.parts_text`) is, byte for byte,
the text the per-number formatter (`poses._num`, `poses._format_row`) writes."""

from __future__ import annotations

import numpy as np

from vsexp.config import poses
from vsexp.geometry import se3

EDGES = [0.0, -0.0, 1e-13, -1e-13, 4e-13, 5e-13, -5e-13, 5.000000000001e-13, 6e-13, 1e-12,
         -1e-12, 1.5e-12, 2.5e-12, 0.5, -0.5, 1.0, -1.0, 3.0, -3.0, 1.0000000000005,
         0.1234567890125, -0.1234567890115, 0.1 + 0.2, 999.999999999999, 999.9999999999995,
         -999.9999999999999, 1000.0, -1000.000000000001, 12345.678901234567, 1e6, -1e6, 2.0**52,
         1e300, -1e-300, 5e-324, np.pi, -np.pi, np.pi / 2, float("nan"), float("inf"),
         float("-inf")]


def _old_numbers(v: np.ndarray) -> list[str]:
    return [poses._num(x) for x in v.tolist()]


def test_numbers_are_written_as_the_per_number_formatter_writes_them():
    rng = np.random.default_rng(13)
    n = 200_000
    magnitude = 10.0 ** rng.uniform(-15, 5, n)
    v = rng.choice([-1.0, 1.0], n) * magnitude
    rounded = np.round(v, 12) + 0.0  # what rounded_parts gives
    ints = rng.integers(-2000, 2000, 5000).astype(float)
    # 12-decimal numbers and the numbers halfway between two of them, both ways of writing
    decimals = rng.integers(-10**15, 10**15, 20_000)
    grid = np.concatenate([decimals / 1e12, (decimals + 0.5) / 1e12, decimals * 1e-12])
    for values in (np.array(EDGES), v, rounded, ints, grid, np.round(grid, 12)):
        got = poses._numbers_text(values).to_pylist()
        assert got == _old_numbers(values)


def test_pose_rows_are_written_as_format_row_writes_them(monkeypatch):
    rng = np.random.default_rng(14)
    n = 30_000
    x = np.column_stack([rng.uniform(-40, 40, (n, 3)), rng.uniform(-3.2, 3.2, (n, 3))])
    x[::7, :3] = 0  # a rotation alone: "SE3.RPY(...)"
    x[::5, 3:] = 0  # a translation alone: "SE3(...)"
    x[::13] = 0  # the identity: "SE3()"
    x[::3, 0] = -0.0
    x[::17, 3:] = 1e-13  # a rotation that rounds away
    x[::19, :3] = -4e-13  # a translation that rounds away
    x[::23, 1] = 2345.678901234567  # beyond the exact range: written one by one
    x[::29, 5] = np.nan
    x[::31] = rng.choice(EDGES, (len(x[::31]), 6))
    with np.errstate(over="ignore"):  # 1e300 * 1e12
        rounded = np.round(x, 12) + 0.0
    for parts in (x, rounded):
        want = [poses._format_row(row) for row in parts.tolist()]
        assert poses.parts_text(parts).to_pylist() == want
        assert poses.format_parts(parts) == want
        monkeypatch.setattr(poses, "_TEXT_BATCH", 999)  # a long list: written in pieces
        assert poses.format_parts(parts) == want
        monkeypatch.undo()
    assert {t[:5] for t in want} >= {"SE3()", "SE3.R", "SE3(0", "SE3(-"}


def test_poses_text_is_format_pose_of_each_and_reads_back():
    rng = np.random.default_rng(15)
    T = se3.trans(*rng.uniform(-5, 5, (3, 500))) @ se3.rpy(*rng.uniform(-3, 3, (3, 500)))
    text = poses.format_poses(T)
    assert text == [poses.format_pose(Ti) for Ti in T]
    assert np.allclose(poses.parse_poses(text), T, atol=1e-9)
    assert poses.parts_text(np.empty((0, 6))).to_pylist() == []
