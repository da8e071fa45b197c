"""The automatic figures of a big random sweep read what they draw, and draw what they drew.

A store of 3,000 runs in the store's own format (`bench/bench_readers.py` writes it, as for the
readers' benchmark): a gain of ten values and one random start per run whose position varies
and whose rotation does not. `vsexp report NAME` decomposes the start's six pose parts to find
which vary (`auto.choose`), and keeps only those (`data.lean_runs`' optional parts): the three
constant angles are not held while the figures are drawn, and the figures are byte for byte
those drawn with all six held.
"""

from __future__ import annotations

import sys
from pathlib import Path

from vsexp.config.plotspec import POSE_PARTS
from vsexp.report import data, render
from vsexp.report.frame import schema_frame

BENCH = Path(__file__).resolve().parent.parent / "bench"
sys.path.insert(0, str(BENCH))

import bench_readers  # noqa: E402  (bench/ is no package)


def test_constant_pose_parts_are_not_held_and_the_figures_do_not_change(tmp_path, monkeypatch):
    results = tmp_path / "results"
    bench_readers.write_store(results, "big", 3000, expect=True)
    manifest = data.checked_manifest("big", results)
    schema = schema_frame("big", results, manifest)
    lean = render.figure_columns(manifest, schema)
    probe = lean - render.figure_columns(manifest, schema, parts=False)
    assert probe == {f"initial.pose.{p}" for p in POSE_PARTS}
    runs = data.load("big", results, lean, optional=probe).runs
    assert {c for c in runs.columns if c.startswith("initial.pose.")} == {
        "initial.pose.x", "initial.pose.y", "initial.pose.z"}  # the angles: one value each
    drawn = render.render_experiment("big", tmp_path / "lean", results=results)
    monkeypatch.setattr(data, "varies", lambda column: True)  # every part held, as before
    held = render.render_experiment("big", tmp_path / "held", results=results)
    assert [p.name for p in drawn.written] == [
        "status_by_controller_gain.png", "metrics_by_controller_gain.png",
        "domain_initial_pose.png"] == [p.name for p in held.written]
    for a, b in zip(drawn.written, held.written, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name
