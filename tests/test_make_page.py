"""`make figures` and `make studies` fail when an expectation on the page fails.

The real Makefile target runs (its folder of experiments pointed at a small one, its venv at the
one running the tests), over a results folder that also holds an experiment stored earlier whose
expectation fails: the page counts it at the top, and the exit code is non-zero. Without it, the
same target over a folder without any chapter experiment draws what it has and exits 0.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from vsexp.cli import main

ROOT = Path(__file__).resolve().parent.parent
EXPERIMENT = """
name = "{name}"
description = "A small sweep for the Makefile's page."
[controller]
niter = 40
[sweep.grid]
"controller.gain" = [0.1, 0.2]
[expect]
count = {{ min = {count}, claim = "the sweep stores its episodes" }}
"""


def _make(target: str, folder: Path, res: Path, stamp: Path) -> subprocess.CompletedProcess:
    if shutil.which("make") is None:
        pytest.fail("make is not installed (Debian's make package)")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        ["make", "-s", "-C", str(ROOT), target, f"CHAPTER={folder}", f"EXERCISES={folder}",
         f"RESULTS={res}", f"BIN={Path(sys.executable).parent}", f"STAMP={stamp}"],
        env=env, capture_output=True, text=True, timeout=600, check=False)


@pytest.mark.parametrize("target", ["figures", "studies"])
def test_make_fails_when_an_expectation_on_the_page_fails(tmp_path, target):
    folder, res, stamp = tmp_path / "experiments", tmp_path / "results", tmp_path / "stamp"
    folder.mkdir()
    (folder / "mk_ok.toml").write_text(EXPERIMENT.format(name="mk_ok", count=1))
    stamp.touch()  # newer than pyproject.toml: the target installs nothing
    bad = tmp_path / "mk_bad.toml"
    bad.write_text(EXPERIMENT.format(name="mk_bad", count=100))
    r = CliRunner().invoke(main, ["run", str(bad), "--results", str(res), "--workers", "1",
                                  "--quiet"])
    assert r.exit_code == 1 and "FAIL" in r.output  # stored, its expectation failing

    done = _make(target, folder, res, stamp)
    assert done.returncode != 0, done.stdout + done.stderr
    assert "1 of 2 expectations on the page hold; failed in mk_bad" in done.stdout
    page = (res / "index.html").read_text()
    top = page[:page.index("<nav>")]
    assert re.search(r"1 of 2 expectations hold</span> over 2 complete experiments", top)

    shutil.rmtree(res / "mk_bad")  # every expectation holds: no chapter experiment, exit 0
    done = _make(target, folder, res, stamp)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 of 1 expectations on the page hold" in done.stdout
    assert "chapter figures not drawn: their experiments are not stored" in done.stdout
