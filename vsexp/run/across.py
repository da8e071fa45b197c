"""The variations an experiment's `across` fields ask for, built and run as experiments of their
own in the same results folder (`vsexp.config.expect.across` plans and judges them).

A variation is the study's file with its `--set` options and the variation's
(`across.variation_sets`), without [expect] or [report]: a run of the real runner, stored,
resumed and queried as any other, whose manifest records `across = {base, key, value, where}`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vsexp.common.errors import VsexpError
from vsexp.common.values import counted, jsonable
from vsexp.config.expect import across as ac
from vsexp.store.store import Store, list_experiments


@dataclass(frozen=True)
class Planned:
    """One variation of a study: its name, its experiment, or why it cannot be built."""

    variation: ac.Variation
    name: str
    experiment: Any = None
    problem: str = ""


def _kept(override: str, variation: ac.Variation) -> bool:
    """Whether a `--set` of the study stays in a variation (one of the varied key is replaced)."""
    key = override.partition("=")[0].strip()
    return key != variation.key and not key.startswith(variation.key + ".")


def plan(exp: Any) -> list[Planned]:
    """Every distinct variation of experiment `exp`, each loaded as an experiment (checked as
    any file is) or with the reason it cannot be (a value no episode can start from, say)."""
    from vsexp.config.spec import load_experiment

    resolved = exp.resolved()
    found = ac.variations(exp.expect, lambda k: ac.own_value(k, resolved))
    out = []
    for v in ac.distinct(found):
        name = v.name(exp.name)
        sets = [*(o for o in exp.overrides if _kept(o, v)),
                *ac.variation_sets(v, exp.sweep, exp.name)]
        try:
            built = load_experiment(exp.path, sets, text=exp.text, without=("expect", "report"))
        except VsexpError as e:
            out.append(Planned(v, name, problem=f"{v.label()} makes an experiment that does not "
                                                f"load: {e}"))
            continue
        out.append(Planned(v, name, built))
    return out


def record(results: str | Path, planned: Planned, base: str) -> None:
    """Write into a variation's manifest what it varies (`across`: base, key, value, where)."""
    store = Store(results, planned.name)
    with store.lock():
        m = store.read_manifest()
        if m is None:
            return
        v = planned.variation
        entry = jsonable({"base": base, "key": v.key, "value": v.value,
                          "where": {k: list(x) for k, x in v.where}})
        if m.extra.get("across") != entry:
            m.extra["across"] = entry
            store.write_manifest(m)


def _current(store: Store, exp: Any, limit: int | None) -> bool:
    """Whether `store` holds the complete runs of `exp` (same spec, same --limit)."""
    try:
        m = store.read_manifest()
    except VsexpError:
        return False
    return (m is not None and m.complete and m.spec_hash == exp.spec_hash
            and m.limit == limit)


def discard_stale(results: str | Path, base: str, keep: set[str]) -> list[str]:
    """Remove the stored variations of `base` not in `keep` (for --force, so that no variation of
    an earlier [expect] stays beside the new ones); their names."""
    gone = []
    for name, m in list_experiments(results):
        if name in keep or m is None or not ac.is_variation(m):
            continue
        if m.extra["across"].get("base") == base:
            store = Store(results, name)
            with store.lock():
                store.clear()
            gone.append(name)
    return gone


RunOne = Callable[[Any], Any]
"""Runs one variation's experiment (`runner.run` with the command's options); its result has
`ran`, `skipped`, `failed`, `seconds` and `store`."""


def run_all(exp: Any, results: str | Path, run_one: RunOne, *, force: bool = False,
            limit: int | None = None, say: Callable[[str], None] = lambda s: None
            ) -> dict[str, str]:
    """Run every variation of `exp` not yet stored complete (resuming those begun; `force`:
    discarding them first, and the stale ones), one after the other. A variation that cannot
    be built or run is reported and the others go on: name -> why, for the verdicts."""
    planned = plan(exp)
    if not planned:
        return {}
    problems: dict[str, str] = {}
    if force:
        for name in discard_stale(results, exp.name, {p.name for p in planned}):
            say(f"--force: discarded {name}, a variation the [expect] no longer asks for")
    say(f"{exp.name}: {len(planned)} variation{'s' if len(planned) != 1 else ''} (across)")
    for p in planned:
        if p.problem:
            problems[p.name] = p.problem
            say(f"  {p.name}: not run: {p.problem}")
            continue
        store = Store(results, p.name)
        if not force and _current(store, p.experiment, limit):
            say(f"  {p.name}: stored, complete")
            with contextlib.suppress(VsexpError):
                record(results, p, exp.name)
            continue
        say(f"  {p.name}: {p.variation.label()}")
        try:
            res = run_one(p.experiment)
            say(f"    {counted(res.ran, 'episode')} run, {res.skipped} already stored, "
                f"{counted(len(res.failed), 'chunk')} failed, {res.seconds:.1f} s")
        except VsexpError as e:
            problems[p.name] = f"its run stopped: {e}"
            say(f"    could not be run: {e}")
        finally:
            with contextlib.suppress(VsexpError):  # held by another run: it records it then
                if store.exists():
                    record(results, p, exp.name)
    return problems


def judge(expect: Any, outcomes: Any, base: str, resolved: Any, results: str | Path,
          problems: dict[str, str] | None = None) -> list[ac.Scope]:
    """The scopes of `expect`'s across fields (`across.scopes`), over the stored variations;
    `problems`: why a variation was not run (from `run_all`)."""
    stored = ac.stored_runs(results)
    problems = problems or {}

    def runs_of(name: str) -> Any:
        return problems[name] if name in problems else stored(name)

    return ac.scopes(expect, outcomes, base, resolved, runs_of)
