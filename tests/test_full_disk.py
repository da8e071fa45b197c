"""A disk that fills up during a run: the run stops with the error, and the manifest says what
happened even when its final write fails (on a real, small tmpfs, mounted in a private mount
namespace so no privileges are needed)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

from runner_helpers import cli_env, write_sweep

# Runs inside the namespace: the run, with the disk filled up once its first chunk is stored.
SCRIPT = """
import json, sys
from pathlib import Path
from vsexp.run import runner
from vsexp.common.errors import VsexpError
from vsexp.run.progress import Progress
from vsexp.config.spec import load_experiment

class FillTheDisk(Progress):
    def __init__(self, filler):
        super().__init__(quiet=True)
        self.filler = filler

    def advance(self, n):
        super().advance(n)
        with open(self.filler, "wb") as f:
            try:
                while True:
                    f.write(b"x" * 65536)
                    f.flush()
            except OSError:
                pass

if __name__ == "__main__":  # worker processes import this module
    results = Path(sys.argv[2])
    exp = load_experiment(sys.argv[1])
    try:
        runner.run(exp, results, chunk_size=2, workers=1,
                   progress=FillTheDisk(results / "filler"))
    except VsexpError as e:  # the store names the file it could not write
        print("stopped by", "ENOSPC" if "No space left on device" in str(e) else e)
    from vsexp.store import store  # the manifest as readers see it: its journal applied
    print(json.dumps(store.Store(results, exp.name).read_manifest().to_json()))
    (results / "filler").unlink()
    res = runner.run(exp, results, workers=1)
    print(res.ok, res.skipped, res.ran)
"""


def test_a_full_disk_leaves_the_manifest_saying_the_run_failed(tmp_path):
    sweep = write_sweep(tmp_path, name="t_full")
    disk = tmp_path / "disk"
    disk.mkdir()
    unshare = shutil.which("unshare")
    assert unshare, "needs unshare(1) (util-linux) to mount a small tmpfs"
    script = tmp_path / "fill.py"
    script.write_text(SCRIPT)
    shell = (f'mount -t tmpfs -o size=4m tmpfs "{disk}" && '
             f'exec "{sys.executable}" "{script}" "{sweep}" "{disk}"')
    out = subprocess.run([unshare, "--user", "--map-root-user", "--mount", "sh", "-c", shell],
                         env=cli_env(), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    stopped, manifest, resumed = out.stdout.strip().splitlines()
    assert stopped == "stopped by ENOSPC"
    m = json.loads(manifest)
    assert m["state"] == "failed"  # not "running": the last write failed, the mark did not
    done = sum(c["state"] == "done" for c in m["chunks"].values())
    assert 1 <= done < 8
    # once there is room again, a resume runs what was not recorded as stored
    assert resumed == f"True {2 * done} {16 - 2 * done}"
