"""Hostile and careless input at the command line (issue 21): a degenerate camera is refused or
warned about (item 5), terminal escapes from a file never reach the terminal (item 11), deep
nesting is one line and exit 2 (item 14); and `plan` says how a swept pose part meets a drawn
pose (issue 20)."""

from __future__ import annotations

import io
import re

import numpy as np
import pytest
from click.testing import CliRunner

from vsexp.cli import _TerminalText, main
from vsexp.config.keys import MAX_NESTING
from vsexp.config.spec import load_experiment
from vsexp.config.sweep import expand

CONTROL = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f]")
SMALL = """name = "small"
seed = 1
[sweep.random]
count = 3
"initial.pose" = { perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.05, rotation = 0.02 }
"""


def _cli(*args: object) -> tuple[int, str]:
    r = CliRunner().invoke(main, [str(a) for a in args])
    return r.exit_code, r.output


@pytest.fixture
def small(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


@pytest.mark.parametrize("setting, blamed, shown", [
    ("camera.f=1e-9", "camera.f", "0.0001 px"), ("camera.f=1e-300", "camera.f", "1e-295 px"),
    ("camera.rho=1e300", "camera.rho", "8e-303 px"), ("camera.f=1e300", "camera.f", "1e+305 px"),
    ("model.f=1e-9", "model.f", "0.0001 px")])
def test_a_camera_with_a_focal_length_beyond_the_pixel_scale_is_refused(small, tmp_path, setting,
                                                                        blamed, shown):
    for command in ("plan", "run"):
        code, out = _cli(command, small, "--set", setting, "--results", tmp_path / "r")
        assert code == 2, out
        line, = out.strip().splitlines()
        assert line.startswith(f"error: --set: {blamed}: ") and shown in line, line
        assert "expected a focal length of 1 to 1e+08 pixels" in line
    assert not (tmp_path / "r").exists()


def test_a_swept_focal_length_is_checked_at_its_extremes(small, tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_text(SMALL + '[sweep.grid]\n"camera.f" = [8e-3, 1e-9]\n')
    code, out = _cli("plan", path)
    assert code == 2 and f"{path}: sweep.grid.camera.f: camera.f / camera.rho = 1e-09 m" in out
    path.write_text(SMALL + '[sweep.grid]\n"camera.f" = [4e-3, 8e-3, 16e-3]\n')
    assert _cli("plan", path)[0] == 0


def test_a_goal_image_smaller_than_a_pixel_is_warned_about_in_plan_and_run(small, tmp_path):
    # 1.5e-5 m / 1e-5 m = 1.5 px focal length: the 0.5 m square 1 m away spans 0.75 px
    for command in ("plan", "run"):
        code, out = _cli(command, small, "--set", "camera.f=1.5e-5", "--results", tmp_path / "r",
                         "-q" if command == "run" else "--limit=3")
        assert code in (0, 1), out
        assert ("warning: 3 of 3 episodes see the target at the desired view smaller than a "
                "pixel (first: draw=0,rep=0, 0.75 px across)") in out, out
    code, out = _cli("plan", small, "--set", "camera.f=5", "--results", tmp_path / "r")
    assert "more than 100 times larger than the image" in out, out
    assert "see the target at the desired view" not in _cli("plan", small)[1]


def test_terminal_escapes_in_a_file_reach_no_output(tmp_path):
    path = tmp_path / "esc.toml"
    path.write_text('name = "esc"\ndescription = "\\u001b]0;PWNED\\u0007\\u001b[2J\\u009b31m '
                    'tail\\r"\n')
    code, out = _cli("plan", path, "--results", tmp_path / "r")
    assert code == 0 and "PWNED" in out and "tail" in out
    assert not CONTROL.search(out), repr(out[:200])
    code, out = _cli("run", path, "--set", 'name="x\u001b]0;X\u0007"', "-q")  # quoted in an error
    assert code == 2 and not CONTROL.search(out), repr(out)


def test_the_output_filter_keeps_the_progress_line_its_own_escapes():
    sink = io.StringIO()
    out = _TerminalText(sink)
    out.write("\r[###   ] 3 of 6 episodes\x1b[K")
    out.write("a\x1b[2Jb\tc\n\r\x07")
    # each ESC removed, the inert text after it left
    assert sink.getvalue() == "\r[###   ] 3 of 6 episodes\x1b[Ka[2Jb\tc\n"


@pytest.mark.parametrize("depth", [MAX_NESTING + 1, 500, 5000])
def test_a_file_nested_too_deep_is_one_line_and_exit_2(tmp_path, depth):
    path = tmp_path / "deep.toml"
    for value in ("[" * depth + "1" + "]" * depth, "{a=" * depth + "1" + "}" * depth):
        path.write_text(f'name = "deep"\n[controller]\ngain = {value}\n')
        code, out = _cli("plan", path)
        assert code == 2, out[-300:]
        assert out.strip().splitlines() == [
            f"error: {path}: the file nests lists or tables more than {MAX_NESTING} deep; "
            f"expected at most {MAX_NESTING} levels"]


@pytest.mark.parametrize("key", ["controller.gain", "sweep.grid.controller.gain"])
def test_a_set_value_nested_too_deep_is_one_line_and_exit_2(small, key):
    code, out = _cli("plan", small, "--set", f"{key}={'[' * 3000}1{']' * 3000}")
    assert code == 2
    assert out.strip().splitlines() == [
        f"error: --set: {key}: the value nests lists or tables more than {MAX_NESTING} deep; "
        f"expected at most {MAX_NESTING} levels"]


def test_plan_says_a_swept_part_replaces_that_part_of_each_drawn_pose(small, tmp_path):
    path = tmp_path / "parts.toml"
    path.write_text(SMALL + '[sweep.grid]\n"initial.pose.yaw" = [0.1, 0.2]\n')
    code, out = _cli("plan", path, "--results", tmp_path / "r")
    assert code == 0
    assert ("note: initial.pose.yaw replaces that part of each initial.pose the perturbation "
            "draws, written as SE3(x,y,z)*SE3.RPY(roll,pitch,yaw): the draw's own yaw is "
            "discarded, its x, y, z, roll, pitch kept") in out
    # ... as the episodes are built: one draw, both yaws, the draw's other parts
    table = expand(load_experiment(path))
    for draw in range(3):
        rows = table[table["episode_id"].str.contains(f"draw={draw},")]
        poses = [p.split("*")[1] for p in rows["initial.pose"]]
        assert rows["initial.pose.yaw"].tolist() == [0.1, 0.2]
        assert [p.rsplit(",", 1)[1] for p in poses] == ["0.1)", "0.2)"]
        assert len({p.split("*")[0] for p in rows["initial.pose"]}) == 1
        assert len({p.rsplit(",", 1)[0] for p in poses}) == 1
    assert "note:" not in _cli("plan", small)[1]
    assert np.isfinite(table["initial.pose.yaw"]).all()
