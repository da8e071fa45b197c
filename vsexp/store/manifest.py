"""The manifest of a stored experiment, typed: what was run, how it was cut into chunks and how
far each chunk got. `Manifest.from_json` reads one (checked field by field against `MANIFEST`)
and `Manifest.to_json` writes one; `Store.read_manifest` and `Store.write_manifest` are the only
callers that touch the file, and every other module reads the fields of a `Manifest`.

Versions (`manifest_version`, `MANIFEST_VERSION`): 1, the manifests written before the field
existed (a manifest without it is version 1); 2, the same fields, with `manifest_version`; 3,
`journal`: the token of the lines of the journal `chunks.jsonl` that continue the manifest's
chunk records (`Store.record_chunk`), which a reader of version 2 would not apply. A manifest
of a later version than this code knows is refused (written by a newer vsexp).
Fields a later version adds are kept (`extra`) and written back as they were read.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Any

from vsexp.store.shapes import (
    BOOL,
    COUNT,
    INT,
    NUMBER,
    OBJECT,
    POSITIVE,
    STR,
    VERSION,
    ShapeError,
    list_of,
    map_of,
    optional,
    record,
)

MANIFEST_VERSION = 3
"""The version this code writes (module docstring)."""

CHUNK_ID = re.compile(r"^[0-9]+-[0-9]+$")
"""How the runner names chunks (`<group>-<chunk>`); parts are `<chunk id>.parquet`."""


class RunState(StrEnum):
    """Where a run of the experiment got: `running` until it ends, then `complete` (every chunk
    done), `partial` (chunks left to do), `failed` (a chunk in error, or the run stopped by an
    error) or `interrupted` (Ctrl-C)."""

    RUNNING = "running"
    COMPLETE = "complete"
    PARTIAL = "partial"
    FAILED = "failed"
    INTERRUPTED = "interrupted"


class ChunkState(StrEnum):
    """Where a chunk got: `pending` (to run), `done` (its parts stored) or `error` (its episodes
    stored with status error and the message)."""

    PENDING = "pending"
    DONE = "done"
    ERROR = "error"


CHUNK = record({"state": STR, "episodes": COUNT}, {
    "group": STR, "first_index": COUNT, "last_index": COUNT, "message": optional(STR),
    "detail": optional(STR), "traces": BOOL, "seconds": NUMBER, "peak_mib": optional(NUMBER)})
MANIFEST = record({
    "name": STR, "spec_hash": STR, "state": STR, "episodes": COUNT,
    "layout": record({"chunk_size": POSITIVE}, {"limit": optional(POSITIVE)}),
    "chunks": map_of(CHUNK, keys=CHUNK_ID),
}, {
    "manifest_version": POSITIVE,
    "schema_version": INT, "analysis": STR, "description": optional(STR),
    "experiment_file": optional(STR), "experiment_text": STR, "overrides": list_of(STR),
    "resolved": OBJECT, "expect": OBJECT, "engine_version": VERSION,
    "vsexp_version": optional(STR), "master_seed": INT,
    "git": record({}, {"commit": optional(STR), "dirty": optional(BOOL)}),
    "packages": map_of(optional(STR)), "python": STR, "host": STR, "started": optional(STR),
    "ended": optional(STR), "message": optional(STR), "total_episodes": COUNT,
    "swept": list_of(STR), "group_by": list_of(STR), "sessions": list_of(OBJECT),
    "journal": optional(STR),
})
"""The shape of every manifest field the code reads; `Manifest.from_json` checks it."""


_ORDER = ("manifest_version", "schema_version", "name", "analysis", "description",
          "experiment_file", "experiment_text", "overrides", "resolved", "expect", "spec_hash",
          "engine_version", "vsexp_version", "master_seed", "git", "packages", "python", "host",
          "started", "ended", "state", "message", "episodes", "total_episodes", "swept",
          "group_by", "layout", "journal", "chunks", "sessions")
"""The order of a manifest's keys in the file (as vsexp has always written them); what a later
version added comes after them."""


def _check_state(enum: type[StrEnum], value: str, at: str) -> StrEnum:
    try:
        return enum(value)
    except ValueError:
        raise ShapeError(at, f"expected one of {', '.join(e.value for e in enum)}, got "
                             f"{value!r}") from None


def _split(data: dict[str, Any], cls: type) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the keys that are fields of dataclass cls, the others), each in the file's order."""
    known = {f.name for f in fields(cls)} - {"extra"}
    return ({k: v for k, v in data.items() if k in known},
            {k: v for k, v in data.items() if k not in known})


def _written(obj: Any, always: frozenset[str]) -> dict[str, Any]:
    """A record's fields as JSON keys in field order: a None left out unless named in `always`
    (as vsexp has always written it), then what a later version added (`extra`)."""
    out = {f.name: getattr(obj, f.name) for f in fields(obj) if f.name != "extra"}
    out = {k: (v.value if isinstance(v, StrEnum) else v) for k, v in out.items()
           if v is not None or k in always}
    return {**out, **obj.extra}


@dataclass
class ChunkRecord:
    """One chunk's record: its state, its episodes (count; first and last `episode_index`), its
    structural group, and what its last run left (error message and detail, whether traces are
    stored, seconds and the worker's peak memory in MiB)."""

    group: str | None
    episodes: int
    first_index: int | None
    last_index: int | None
    state: ChunkState
    message: str | None = None
    detail: str | None = None
    traces: bool | None = None
    seconds: float | None = None
    peak_mib: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_json(cls, data: dict[str, Any], at: str) -> ChunkRecord:
        known, extra = _split(data, cls)
        known.setdefault("group", None)
        known.setdefault("first_index", None)
        known.setdefault("last_index", None)
        known["state"] = _check_state(ChunkState, known["state"], f"{at}.state")
        return cls(**known, extra=extra)

    def to_json(self) -> dict[str, Any]:
        return _written(self, frozenset({"message"}))


@dataclass
class Layout:
    """How the episodes were cut into chunks: chunk_size episodes each, over a --limit subset
    of `limit` episodes (None: every episode)."""

    chunk_size: int
    limit: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return _written(self, frozenset({"limit"}))


@dataclass
class Manifest:
    """A stored experiment's manifest (module docstring); fields as `MANIFEST` names them.

    name, spec_hash (`config.spec`), state, episodes (stored), layout and chunks (by chunk id)
    are in every manifest; the rest records the experiment as written and resolved, the
    versions, machine and sessions that ran it. `analysis` names the analysis of a camera-model
    study (None for servo experiments)."""

    name: str
    spec_hash: str
    state: RunState
    episodes: int
    layout: Layout
    chunks: dict[str, ChunkRecord]
    manifest_version: int = MANIFEST_VERSION
    schema_version: int | None = None
    analysis: str | None = None
    description: str | None = None
    experiment_file: str | None = None
    experiment_text: str | None = None
    overrides: list[str] | None = None
    resolved: dict[str, Any] | None = None
    expect: dict[str, Any] | None = None
    engine_version: str | int | None = None
    vsexp_version: str | None = None
    master_seed: int | None = None
    git: dict[str, Any] | None = None
    packages: dict[str, str | None] | None = None
    python: str | None = None
    host: str | None = None
    started: str | None = None
    ended: str | None = None
    message: str | None = None
    total_episodes: int | None = None
    swept: list[str] | None = None
    group_by: list[str] | None = None
    sessions: list[dict[str, Any]] | None = None
    journal: str | None = None
    """The token the journal's lines of this manifest bear (`Store.record_chunk`)."""
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_json(cls, data: Any) -> Manifest:
        """The manifest a decoded JSON document holds; `ShapeError` if it is not one, or is of
        a version later than `MANIFEST_VERSION`."""
        MANIFEST(data, "")
        version = data.get("manifest_version", 1)
        if version > MANIFEST_VERSION:
            raise ShapeError("manifest_version", f"version {version}, written by a newer vsexp "
                                                 f"(this one reads up to {MANIFEST_VERSION})")
        known, extra = _split(data, cls)
        known["manifest_version"] = version
        known["state"] = _check_state(RunState, known["state"], "state")
        layout, layout_extra = _split(known["layout"], Layout)
        known["layout"] = Layout(**layout, extra=layout_extra)
        known["chunks"] = {cid: ChunkRecord.from_json(c, f"chunks.{cid}")
                           for cid, c in known["chunks"].items()}
        return cls(**known, extra=extra)

    def to_json(self) -> dict[str, Any]:
        """The manifest as the JSON document `Store.write_manifest` writes (this version)."""
        out = _written(self, frozenset({"ended"}))
        out.update(manifest_version=MANIFEST_VERSION, layout=self.layout.to_json(),
                   chunks={cid: c.to_json() for cid, c in self.chunks.items()})
        return {**{k: out.pop(k) for k in _ORDER if k in out}, **out}

    def record(self, written: dict[str, Any]) -> bool:
        """Record fields of the experiment as a run reads it (`runner._as_written`: field ->
        value); whether any of them changed."""
        changed = any(getattr(self, k) != v for k, v in written.items())
        for k, v in written.items():
            setattr(self, k, v)
        return changed

    @property
    def limit(self) -> int | None:
        """The --limit the results were run with (None: every episode)."""
        return self.layout.limit

    @property
    def group_keys(self) -> list[str]:
        """The swept keys summaries group by: `group_by` (those with a finite set of values),
        or every swept key where a manifest does not record it."""
        return list(self.swept or [] if self.group_by is None else self.group_by)

    @property
    def complete(self) -> bool:
        return self.state is RunState.COMPLETE

    def chunk_states(self) -> list[ChunkState]:
        """Every chunk's state, in chunk-id order as stored."""
        return [c.state for c in self.chunks.values()]
