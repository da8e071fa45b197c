"""Shared by the runner, resume, Dask and CLI tests: small real experiments and result readers."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

from vsexp.store import store

ROOT = Path(__file__).resolve().parents[1]

# 16 episodes in 2 structural groups (the Jacobian choice), with pixel noise (so every episode's
# seed matters) and every 4th step recorded (so traces are stored too).
SWEEP = """\
name = "{name}"
description = "runner test sweep"
seed = 11

[controller]
type = "ibvs"
niter = {niter}
eterm = {eterm}

[noise]
sigma = 0.3

[record]
history = 4

[sweep]
repeats = {repeats}

[sweep.grid]
"controller.jacobian" = ["current", "mean"]
"controller.gain" = [0.06, 0.1]
"""


def write_sweep(folder: Path, name: str = "t_sweep", niter: int = 40, repeats: int = 4,
                eterm: float = 0.5) -> Path:
    """Write the test sweep (2 x 2 x `repeats` episodes) to `folder`/`name`.toml."""
    path = folder / f"{name}.toml"
    path.write_text(SWEEP.format(name=name, niter=niter, repeats=repeats, eterm=eterm))
    return path


def baseline_frames(sweep: Path, results: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The rows of one uninterrupted run of `sweep` (one worker, one chunk a group)."""
    from vsexp.config.spec import load_experiment
    from vsexp.run import runner

    exp = load_experiment(sweep)
    res = runner.run(exp, results, chunk_size=16, workers=1)
    assert res.ok and res.ran == 16
    return frames(results, exp.name)


def frames(results: Path, name: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The stored runs and traces of one experiment."""
    return store.load(name, results=results)


def manifest_as_read(path: Path) -> dict | None:
    """The manifest at `path` (a `manifest.json`) as readers see it, its journal's chunks applied
    (`Store.read_manifest`), as a JSON document; None while there is none (or it is damaged)."""
    from vsexp.common.errors import VsexpError

    try:
        m = store.Store(path.parents[1], path.parent.name).read_manifest()
    except VsexpError:
        return None
    return None if m is None else m.to_json()


def assert_same_results(a: tuple[pd.DataFrame, pd.DataFrame],
                        b: tuple[pd.DataFrame, pd.DataFrame]) -> None:
    """Exactly the same rows and values (runs and traces)."""
    for x, y in zip(a, b, strict=True):
        pd.testing.assert_frame_equal(x.reset_index(drop=True), y.reset_index(drop=True),
                                      check_exact=True)


def cli_env(**extra: str) -> dict[str, str]:
    """Environment for a `python -m vsexp.cli` subprocess that imports this checkout."""
    env = dict(os.environ, **extra)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def cli_process(args: list[str], **extra: str) -> subprocess.Popen:
    """Start `vsexp ARGS` in a subprocess."""
    return subprocess.Popen([sys.executable, "-m", "vsexp.cli", *args], env=cli_env(**extra),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


# `vsexp ARGS` in a fresh interpreter (argv: the report file, then ARGS); it writes its exit code
# and which of `modules` (formatted in) it then holds, as JSON, into the report file
_CLI_CHILD = """
import json, sys
from vsexp.cli import main
out = sys.argv.pop(1)
code = None
try:
    main(sys.argv[1:], prog_name="vsexp")
except SystemExit as e:
    code = e.code
held = sorted(m for m in {modules!r} if m in sys.modules)
open(out, "w").write(json.dumps({{"code": code, "held": held}}))
"""


def cli_in_fresh_process(tmp: Path, modules: tuple[str, ...], *args: object
                         ) -> tuple[int | None, list[str], subprocess.CompletedProcess]:
    """(exit code, the `modules` held at the end, the process) of `vsexp ARGS` run in a fresh
    interpreter: what a command imports, seen from outside."""
    import json

    out = tmp / "held.json"
    r = subprocess.run([sys.executable, "-c", _CLI_CHILD.format(modules=modules), str(out),
                        *map(str, args)], capture_output=True, text=True, timeout=600)
    report = json.loads(out.read_text())
    return report["code"], report["held"], r


def live_processes(field: int, value: int) -> list[tuple[int, str]]:
    """(pid, command line) of every live (not zombie) process whose /proc stat field `field`
    (counted after the command name: 1 the parent's pid, 3 the session) is `value`."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
            cmd = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        fields = text[text.rindex(")") + 2:].split()
        if int(fields[field]) == value and fields[0] != "Z":
            found.append((int(stat.parent.name), cmd))
    return found


def assert_spec_message(tmp_path: Path, text: str, message: str) -> None:
    """An experiment file of `text` is refused by `load_experiment` with `message` in its one
    line."""
    import pytest

    from vsexp.common.errors import SpecError
    from vsexp.config.spec import load_experiment

    path = tmp_path / "exp.toml"
    path.write_text(text)
    with pytest.raises(SpecError) as info:
        load_experiment(path)
    assert message in str(info.value), str(info.value)
