"""What a run records: a new manifest (`_new_manifest`: the experiment as written, versions,
git state, packages), a part's metadata, and the last manifest write of a run."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import vsexp
from vsexp.common.errors import VsexpError
from vsexp.run.runner.chunks import Plan
from vsexp.store import store as st
from vsexp.store.manifest import ChunkRecord, ChunkState, Layout, Manifest, RunState

_PACKAGES = ("numpy", "scipy", "pandas", "pyarrow", "click", "duckdb", "dask", "distributed")


def _write_last_manifest(store: st.Store, manifest: Manifest) -> None:
    """Write the manifest that ends a run. Where that fails (a full disk), the manifest on disk,
    which says `running`, is made to say `failed` in place: overwriting the same bytes needs no
    new space. The write's error is raised either way."""
    try:
        store.write_manifest(manifest)
    except (OSError, VsexpError):  # the store names the file in a VsexpError
        with contextlib.suppress(OSError):
            _mark_failed_in_place(store.manifest_path)
        raise


def _mark_failed_in_place(path: Path) -> None:
    """Overwrite the top-level `"state": "running"` of the manifest at `path` with `"failed" `
    (same length; the manifest is written with an indent of 2, so the top level is unique)."""
    key = b'\n  "state": '
    with open(path, "r+b") as f:
        data = f.read()
        at = data.find(key + b'"running"')
        if at < 0:
            return
        f.seek(at + len(key))
        f.write(b'"failed" ')
        f.flush()
        os.fsync(f.fileno())


def _part_meta(plan: Plan, chunk_id: str) -> dict[str, Any]:
    return {"experiment": plan.exp.name, "chunk": chunk_id, "spec_hash": plan.exp.spec_hash,
            "vsexp_version": vsexp.__version__,
            "engine_version": vsexp.ENGINE_VERSION, "master_seed": plan.exp.seed}


def _as_written(exp: Any) -> dict[str, Any]:
    """The manifest's record of experiment `exp` (a servo experiment or an analysis study) as
    this run reads it: what may change without changing the spec hash ([expect], the
    description, [report], --set of those) is recorded again by every run, resumed or not, so
    that `vsexp check` and the page judge by the same [expect] as the last `vsexp run` did."""
    return {"description": exp.description, "experiment_file": str(exp.path),
            "experiment_text": exp.text, "overrides": list(exp.overrides),
            "resolved": exp.resolved(), "expect": exp.expect.resolved()}


def _new_manifest(plan: Plan) -> Manifest:
    exp = plan.exp
    return Manifest(
        schema_version=st.SCHEMA_VERSION,
        name=exp.name,
        **_as_written(exp),
        spec_hash=exp.spec_hash,
        engine_version=vsexp.ENGINE_VERSION,
        vsexp_version=vsexp.__version__,
        master_seed=exp.seed,
        git=_git_state(),
        packages=_package_versions(),
        python=sys.version.split()[0],
        host=socket.gethostname(),
        started=_now(),
        ended=None,
        state=RunState.RUNNING,
        episodes=len(plan.episodes),
        total_episodes=plan.total_episodes,
        swept=plan.swept,
        # swept keys with a finite set of values (grid, zip, choice): what summaries group by
        group_by=[k for k in plan.swept if exp.sweep.values_of(k) is not None],
        layout=Layout(plan.chunk_size, plan.limit),
        chunks={c.id: ChunkRecord(
            group=c.group, episodes=c.size,
            first_index=int(plan.episodes["episode_index"].iloc[c.rows[0]]),
            last_index=int(plan.episodes["episode_index"].iloc[c.rows[-1]]),
            state=ChunkState.PENDING) for c in plan.chunks},
    )


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _git_state(src: Path | None = None) -> dict[str, Any]:
    """The commit of the vsexp source tree (or of `src`) and whether it has uncommitted changes,
    read without writing anything in the checkout."""
    src = Path(vsexp.__file__).resolve().parent if src is None else src
    # --no-optional-locks: `git status` refreshes the index, which takes .git/index.lock (and can
    # make a git command of the user's fail meanwhile); reading must not write there
    git = ["git", "--no-optional-locks"]
    try:
        commit = subprocess.run([*git, "rev-parse", "HEAD"], cwd=src, capture_output=True,
                                text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run([*git, "status", "--porcelain", "--untracked-files=no"], cwd=src,
                               capture_output=True, text=True, timeout=5, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit, "dirty": bool(dirty.strip())}


def _package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out
