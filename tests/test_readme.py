"""The README's examples run as written: its experiment passes its own [expect] table through
the CLI, and its Python snippet runs."""

import re
from pathlib import Path

from click.testing import CliRunner

from vsexp.cli import main

README = (Path(__file__).parent.parent / "README.md").read_text()


def _block(lang: str) -> str:
    blocks = re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)
    assert blocks, f"no {lang} block in the README"
    return blocks[0]


def test_readme_experiment_runs_and_meets_its_expectations(tmp_path):
    path = tmp_path / "gain_noise.toml"
    path.write_text(_block("toml"))
    result = CliRunner().invoke(main, ["run", str(path), "--results", str(tmp_path / "r"),
                                       "--workers", "1", "--quiet"])
    assert result.exit_code == 0, result.output
    assert "4 of 4 expectations hold" in result.output


def test_readme_python_snippet_runs():
    namespace: dict = {}
    exec(compile(_block("python"), "README.md", "exec"), namespace)
    r, batch = namespace["r"], namespace["batch"]
    assert (r.status, r.steps) == ("converged", 103)
    assert r.history["p"].shape[1:] == (4, 2)
    assert len(batch.status) == 1000
