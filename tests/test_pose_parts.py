"""Poses with parts (issue 10): a pose as a table of parts, and each part a key of its own
(`initial.pose.yaw`) that can be set and swept in grid, zip and random, stored as its own column
beside the canonical pose; run through the real CLI into a results folder."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from vsexp.cli import main
from vsexp.common.errors import SpecError
from vsexp.common.metrics import RUN_COLUMNS
from vsexp.config.params import PARAMS
from vsexp.config.poses import format_pose, parse_pose
from vsexp.config.spec import load_experiment
from vsexp.geometry import se3

HEAD = 'name = "{name}"\nseed = 3\n[controller]\nniter = 25\n[initial]\npose = "{pose}"\n'
METRICS = list(RUN_COLUMNS)


def _run(tmp_path: Path, name: str, body: str, *sets: str, pose: str = "SE3(1,1,-3)"):
    """Run an experiment through the CLI; its runs table as stored (Parquet types kept)."""
    path = tmp_path / f"{name}.toml"
    path.write_text(HEAD.format(name=name, pose=pose) + body)
    args = ["run", str(path), "--results", str(tmp_path / "r"), "-w", "1", "-q"]
    for s in sets:
        args += ["--set", s]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    parts = sorted((tmp_path / "r" / name / "runs").glob("*.parquet"))
    table = pq.read_table(parts[0]) if len(parts) == 1 else None
    assert table is not None
    return table


def _load(tmp_path: Path, text: str, sets: tuple[str, ...] = ()):
    path = tmp_path / "e.toml"
    path.write_text(text)
    return load_experiment(path, list(sets))


def test_every_pose_setting_has_parts_derived_from_the_schema():
    from vsexp.config.keys import PART_PARAMS

    poses = [k for k, p in PARAMS.items() if p.kind == "pose"]
    assert {"initial.pose", "desired.pose", "target.pose"} <= set(poses)
    assert set(PART_PARAMS) == {f"{k}.{p}" for k in poses
                                for p in ("x", "y", "z", "roll", "pitch", "yaw")}


def test_a_pose_table_of_parts_is_the_string_form_to_the_bit():
    T = parse_pose({"x": 0, "y": 0.5, "z": -1, "roll": 0.1, "pitch": -0.2, "yaw": 0.6})
    S = parse_pose("SE3(0,0.5,-1)*SE3.RPY(0.1,-0.2,0.6)")
    assert T.tobytes() == S.tobytes()
    assert parse_pose({"z": -1}).tobytes() == parse_pose("SE3(0,0,-1)*SE3.RPY(0,0,0)").tobytes()
    assert np.allclose(parse_pose({"yaw": 30, "unit": "deg"}), se3.rz(math.pi / 6))
    axis = parse_pose({"t": [0, 0, -1], "axis": [0, 0, 1], "angle": 0.6})
    assert np.allclose(axis, se3.trans(0, 0, -1) @ se3.rz(0.6))
    for bad, needle in [({"z": -1, "t": [0, 0, 1]}, "not both"), ({"yew": 1}, "'yaw'"),
                        ({"yaw": "0.6"}, "'yaw' must be a number")]:
        with pytest.raises(SpecError, match=needle):
            parse_pose(bad)


def test_a_set_part_replaces_that_part_of_the_base_pose(tmp_path):
    exp = _load(tmp_path, '[initial]\npose = "SE3(1,1,-3)*SE3.Rz(0.6)"\n',
                ("initial.pose.z=-2",))
    assert exp.base["initial.pose"] == "SE3(1,1,-2)*SE3.RPY(0,0,0.6)"
    assert "initial.pose.z" not in exp.base
    quoted = _load(tmp_path, '[initial]\npose = "SE3(1,1,-3)*SE3.Rz(0.6)"\n"pose.z" = -2\n')
    top = _load(tmp_path, '"initial.pose.z" = -2\n[initial]\npose = "SE3(1,1,-3)*SE3.Rz(0.6)"\n')
    assert quoted.base["initial.pose"] == top.base["initial.pose"] == exp.base["initial.pose"]
    assert quoted.spec_hash == top.spec_hash  # the same experiment, however written
    desired = _load(tmp_path, "", ("desired.pose.z=1.5",))  # the default desired pose, SE3(0,0,1)
    assert desired.base["desired.pose"] == "SE3(0,0,1.5)"


def test_a_grid_of_parts_is_stored_and_matches_the_string_form_bit_for_bit(tmp_path):
    yaws = [0.0, 0.3, 0.6]
    parts = _run(tmp_path, "parts", '[sweep.grid]\n"initial.pose.yaw" = { linspace = [0, 0.6, 3] }'
                 '\n', "target.pose.x=0.1").to_pandas()
    strings = _run(tmp_path, "strings", "[sweep.grid]\n\"initial.pose\" = ["
                   + ", ".join(f'"SE3(1,1,-3)*SE3.RPY(0,0,{y})"' for y in yaws) + "]\n",
                   "target.pose=SE3(0.1,0,0)").to_pandas()
    assert parts["initial.pose.yaw"].dtype == np.float64
    assert parts["initial.pose.yaw"].tolist() == yaws
    assert parts["initial.pose"].tolist() == [
        format_pose(se3.trans(1, 1, -3) @ se3.rpy(0, 0, y)) for y in yaws]
    assert parts["initial.pose"].tolist() == strings["initial.pose"].tolist()
    pd.testing.assert_frame_equal(parts[METRICS], strings[METRICS], check_exact=True)


def test_parts_in_zip_and_random_are_stored_as_columns(tmp_path):
    zipped = _run(tmp_path, "zipped", '[sweep.zip]\n"initial.pose.x" = [0.5, 1.0]\n'
                  '"initial.pose.yaw" = [0.1, -0.2]\n"desired.pose.z" = [1.0, 1.5]\n',
                  pose="SE3(1,1,-3)*SE3.Rx(0.05)")
    schema = {f.name: str(f.type) for f in zipped.schema}
    assert schema["initial.pose.x"] == schema["initial.pose.yaw"] == "double"
    z = zipped.to_pandas()
    base = parse_pose("SE3(1,1,-3)*SE3.Rx(0.05)")
    for x, yaw, dz, pose, desired in zip(z["initial.pose.x"], z["initial.pose.yaw"],
                                         z["desired.pose.z"], z["initial.pose"],
                                         z["desired.pose"], strict=True):
        T = parse_pose(pose)
        assert np.allclose(T[:3, 3], [x, 1, -3]) and np.allclose(T[:3, :3],
                                                                 se3.rpy(0.05, 0, yaw)[:3, :3])
        assert not np.allclose(T, base)
        assert np.allclose(parse_pose(desired), se3.trans(0, 0, dz))
    rand = _run(tmp_path, "rand", '[sweep.random]\ncount = 5\n"initial.pose.yaw" = '
                "{ uniform = [-0.3, 0.3] }\n").to_pandas()
    assert rand["initial.pose.yaw"].dtype == np.float64 and rand["initial.pose.yaw"].nunique() == 5
    for yaw, pose in zip(rand["initial.pose.yaw"], rand["initial.pose"], strict=True):
        assert np.allclose(parse_pose(pose), se3.trans(1, 1, -3) @ se3.rz(yaw), atol=1e-11)


def test_a_swept_pose_and_its_swept_parts_combine(tmp_path):
    from vsexp.config.sweep import expand

    exp = _load(tmp_path, '[sweep.grid]\n"initial.pose" = ["SE3(1,1,-3)", '
                '"SE3(0,1,-3)*SE3.Rz(0.2)"]\n"initial.pose.z" = [-2.0, -2.5]\n')

    t = expand(exp)
    assert list(t.columns[-2:]) == ["initial.pose", "initial.pose.z"]
    assert t["initial.pose"].tolist() == ["SE3(1,1,-2)", "SE3(1,1,-2.5)",
                                          "SE3(0,1,-2)*SE3.RPY(0,0,0.2)",
                                          "SE3(0,1,-2.5)*SE3.RPY(0,0,0.2)"]


@pytest.mark.parametrize(("text", "sets", "needles"), [
    ('[sweep.grid]\n"initial.pose.yew" = [0.1, 0.2]\n', (), ("did you mean 'initial.pose.yaw'",)),
    ('"initial.pose.yew" = 0.1\n', (), ("did you mean 'initial.pose.yaw'",)),
    ("", ("initial.pose.yew=0.1",), ("--set", "did you mean 'initial.pose.yaw'")),
    ("", ("sweep.grid.target.pose.rol=[0.1]",), ("did you mean 'sweep.grid.target.pose.roll'",)),
    ('[sweep.grid]\n"initial.pose.yaw" = ["a", "b"]\n', (), ("sweep.grid.initial.pose.yaw",
                                                           "got 'a'; expected a number")),
    ("", ("initial.pose.z=abc",), ("--set", "initial.pose.z", "expected a number")),
    ('[sweep.random]\ncount = 3\n"desired.pose.x" = { perturb = "SE3()" }\n', (),
     ("perturb applies to poses",)),
    ("", ("initial.pose.x=2e6",), ("initial.pose.x", "<= 1e+06")),
    ('[sweep.grid]\n"initial.pose" = ["SE3(1,1,-3)", "SE3(0,0,-2)"]\n', ("initial.pose.z=-2",),
     ("--set", "initial.pose is swept", "sweep initial.pose.z beside it")),
])
def test_bad_parts_are_refused_with_a_clear_line(tmp_path, text, sets, needles):
    with pytest.raises(SpecError) as e:
        _load(tmp_path, text, sets)
    for n in needles:
        assert n in str(e.value), str(e.value)
    assert "\n" not in str(e.value)


def test_an_unquoted_part_key_in_a_sweep_says_to_quote_it(tmp_path):
    """`initial.pose.yaw = [...]` unquoted is TOML for a table {yaw = [...]} under initial.pose."""
    path = tmp_path / "unquoted.toml"
    path.write_text("[sweep.grid]\ninitial.pose.yaw = [0, 1]\n")
    with pytest.raises(SpecError, match=r'quote the dotted key: "initial\.pose\.yaw"'):
        load_experiment(path)
