"""A run planned against what is stored (`make_plan`): which chunks are stored or failed, why
stored results cannot be resumed (`_conflict`), what a run will do (`describe`), and the
experiment a manifest was run from (`stored_experiment`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import vsexp
from vsexp.common.errors import VsexpError
from vsexp.common.values import counted
from vsexp.run.runner.chunks import Plan, make_chunks, subset
from vsexp.run.runner.memory import (
    DEFAULT_MAX_TRACE_GB,
    _check_traces,
    _check_worker_memory,
    default_chunk_size,
)
from vsexp.store import store as st
from vsexp.store.manifest import ChunkState, Manifest


def make_plan(exp: Any, results: str | Path = "results", chunk_size: int | None = None,
              limit: int | None = None, max_trace_gb: float = DEFAULT_MAX_TRACE_GB) -> Plan:
    """Expand `exp` and compare with what `results` holds for it. Refuses a plan whose traces
    could take more than `max_trace_gb` GB (`estimate_bytes`)."""
    from vsexp.config.sweep import expansion

    ex = expansion(exp)  # rows are made a chunk at a time (`_Tasks`): none are made here
    total = len(ex)
    if total == 0:
        raise VsexpError(f"{exp.path}: the sweep has no episodes")
    episodes = ex.frame(subset(total, limit), derived_text=False)
    swept = list(exp.sweep.columns())
    store = st.Store(results, exp.name)
    manifest = store.read_manifest()
    plan = Plan(exp, store, episodes, total, swept, [], 0, limit, manifest, None)
    if chunk_size is None:
        chunk_size = manifest.layout.chunk_size if manifest else default_chunk_size(plan)
    plan.chunk_size = chunk_size
    plan.chunks = make_chunks(episodes, chunk_size)
    _check_traces(plan, max_trace_gb)
    _check_worker_memory(plan)
    if manifest is None:
        return plan
    plan.conflict = _conflict(manifest, plan)
    if plan.conflict is None:
        for cid, info in manifest.chunks.items():
            if info.state is ChunkState.DONE and _part_ok(plan, cid, "runs") and (
                    not info.traces or _part_ok(plan, cid, "traces")):
                plan.stored.add(cid)
            elif info.state is ChunkState.ERROR:
                plan.failed.add(cid)
    return plan


def _part_ok(plan: Plan, chunk_id: str, kind: str) -> bool:
    """Whether a stored part is a readable part of this chunk of this experiment version (a part
    that is missing, damaged or from elsewhere is computed again, not trusted)."""
    meta = st.part_metadata(plan.store.part_path(kind, chunk_id))
    return meta.get("chunk") == chunk_id and meta.get("spec_hash") == plan.exp.spec_hash


def _conflict(manifest: Manifest, plan: Plan) -> str | None:
    """Why stored results cannot be resumed by this plan, or None if they can."""
    if manifest.spec_hash != plan.exp.spec_hash:
        if (manifest.spec_hash == plan.exp.legacy_hash  # see spec.compute_hash
                and manifest.experiment_text == plan.exp.text):
            return ("results were stored by an older vsexp, whose spec hash rounded the base "
                    "poses to 12 decimals; this experiment's base pose holds digits beyond "
                    "them, and is hashed bit for bit now")
        if manifest.engine_version != vsexp.ENGINE_VERSION:
            return (f"results were made by engine version {manifest.engine_version}, "
                    f"this is version {vsexp.ENGINE_VERSION}")
        stored = manifest.overrides or []
        if list(stored) != list(plan.exp.overrides):
            return (f"the experiment changed since its results were stored: they were run "
                    f"with {_overrides(stored)}, this run has {_overrides(plan.exp.overrides)}")
        return (f"the experiment changed since its results were stored (spec hash "
                f"{str(manifest.spec_hash)[:12]} -> {plan.exp.spec_hash[:12]})")
    layout = manifest.layout
    if layout.chunk_size != plan.chunk_size or layout.limit != plan.limit:
        def limit(n: object) -> str:
            return "no --limit" if n is None else f"--limit {n}"

        return (f"results were stored with --chunk-size {layout.chunk_size} and "
                f"{limit(layout.limit)}, this run asks for --chunk-size {plan.chunk_size} "
                f"and {limit(plan.limit)}")
    if set(manifest.chunks) != {c.id for c in plan.chunks}:
        return "the manifest's chunks do not match the experiment's (was it edited?)"
    return None


def describe(plan: Plan, discarding: bool = False) -> str:
    """One sentence saying what a run of `plan` will do (`discarding`: --force removed results)."""
    todo = plan.todo()
    n_todo = sum(c.size for c in todo)
    if plan.manifest is None:
        head = "--force: discarded stored results; " if discarding else "new run: "
        return (f"{head}{counted(len(plan.episodes), 'episode')} in "
                f"{counted(len(plan.chunks), 'chunk')} ({counted(plan.groups, 'group')})")
    if not todo:
        return f"nothing to do: all {len(plan.chunks)} chunks are stored"
    rerun = len([c for c in todo if c.id in plan.failed])
    return (f"resuming: {len(plan.stored)} of {len(plan.chunks)} chunks stored, running "
            f"{len(todo)} ({n_todo} episodes" + (f", {rerun} that failed before" if rerun else "")
            + ")")


def stored_experiment(manifest: Manifest) -> Any:
    """The experiment a manifest was run from, rebuilt from the file text and overrides it keeps
    (so `vsexp check` judges stored results by the expectations they were run with)."""
    import tempfile

    from vsexp.config.spec import load_experiment

    name = Path(str(manifest.experiment_file or "experiment.toml")).name
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / name
        path.write_text(manifest.experiment_text or "")
        try:
            return load_experiment(path, manifest.overrides or [])
        except VsexpError as e:
            # the message names the temporary copy, gone once this returns: name the stored one
            where = f"{manifest.experiment_file or name} (as stored)"
            raise VsexpError(f"the experiment stored in the manifest of {manifest.name} "
                             f"no longer loads: {str(e).replace(str(path), where)}") from None


def _overrides(sets: Sequence[str]) -> str:
    return " ".join(f"--set {x}" for x in sets) if sets else "no --set"
