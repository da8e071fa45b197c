"""The result database on disk: one folder per experiment, Parquet parts, a manifest and a lock.

Layout of `results/<experiment>/`:

- `manifest.json` (`store.manifest.Manifest`): what was run (the experiment as written and
  resolved, hashes, versions, git commit, host, command line, times) and the state of every
  chunk;
- `chunks.jsonl`: the manifest's journal while a run writes: one line per chunk stored since
  the manifest was last written whole (a run writes it whole when it starts and ends), so
  recording a chunk costs the same however many are recorded; readers apply it
  (`Store.read_manifest`);
- `runs/<chunk>.parquet`: one row per episode (episode_id, episode_index (its row in the full
  sweep table), seed, group, each swept parameter as its own column, the summary metrics, and
  `message` for episodes whose chunk failed);
- `traces/<chunk>.parquet`: the per-step history in long form, keyed by episode_id and step;
- `.lock`: present while a run writes the folder.

Every file is written to a temporary name in its own folder and renamed into place, so a killed run
leaves either the old file or the new one, never half of one. The Parquet schemas are declared
here and versioned: a later version may only add columns, so old parts stay readable. This module
stores and reads; it does not interpret what the numbers mean.

What is read back is not trusted: the manifest is the one truth about what is stored (readers read
exactly the parts it records), its shape is validated field by field (`manifest.MANIFEST`), the
store never follows a symbolic link inside an experiment folder, and it only ever deletes files
named as it names them.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import re
import socket
import stat
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vsexp.common.errors import VsexpError
from vsexp.common.metrics import GOAL, METRICS
from vsexp.common.values import jsonable, plain
from vsexp.store.manifest import CHUNK, CHUNK_ID, ChunkRecord, ChunkState, Manifest
from vsexp.store.shapes import (
    INT,
    OBJECT,
    POSITIVE,
    STR,
    VERSION,
    ShapeError,
    got,
    optional,
    record,
)

if TYPE_CHECKING:  # imported where used: `vsexp ls` reads manifests alone, without them
    import pandas as pd
    import pyarrow as pa

    from vsexp.store.columns import Columns

SCHEMA_VERSION = 6
"""Version of the runs and traces schemas; bump when adding columns (never remove or retype).
3: the image-path, overshoot, velocity-jitter, excursion and depth-estimate metrics.
4: the goal columns (`metrics.GOAL`): the desired camera pose's parts and image points.
5: path_deviation and camera_path_ratio, the camera path's largest distance from the straight
   line to the goal and its length over that line's; the tracking metrics of a moving goal
   (track_err_t, track_err_r, track_err_px).
6: the arm's metrics (joint_path, min_manipulability, max_joint_speed); a part of an
   older version reads NaN there, as for every column it lacks; and the traces' frame and
   frame_goal columns, the rendered frames kept with the trace and each episode's desired
   image at its first kept one (`record.frames`: PNG bytes, null where none)."""

METADATA_KEY = b"vsexp"

@functools.cache
def _run_columns() -> tuple[list[tuple[str, pa.DataType]], list[tuple[str, pa.DataType]]]:
    """(RUN_KEYS, RUN_METRICS), built on first use. RUN_KEYS: the columns every runs part
    starts with, then come the swept parameters, then RUN_METRICS: the status, every metric of
    `vsexp.common.metrics` (in its order), a failed chunk's message, and the goal columns
    (`metrics.GOAL`)."""
    import numpy as np
    import pyarrow as pa

    keys = [("episode_id", pa.string()), ("episode_index", pa.int64()),
            ("seed", pa.uint64()), ("group", pa.string())]
    metrics = [
        ("status", pa.string()),
        *((m.name, pa.from_numpy_dtype(np.dtype(m.dtype))) for m in METRICS),
        ("message", pa.string()),
        *((c.name, pa.list_(pa.float64()) if c.dtype.startswith("list") else pa.float64())
          for c in GOAL),
    ]
    return keys, metrics


def __getattr__(name: str) -> Any:
    if name in ("RUN_KEYS", "RUN_METRICS"):
        return _run_columns()[name == "RUN_METRICS"]
    raise AttributeError(f"module 'vsexp.store.store' has no attribute {name!r}")

TRACE_SCALARS = ("enorm", "jcond", "vx", "vy", "vz", "wx", "wy", "wz",
                 "x", "y", "z", "roll", "pitch", "yaw",
                 "est_x", "est_y", "est_z", "est_roll", "est_pitch", "est_yaw")
TRACE_LISTS = ("u", "v", "z_true", "z_est", "s")

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
RESERVED = frozenset({"figures", "plots", "index.html"})  # what `report` and `plot` write there
_PART_FILE = re.compile(r"^[0-9]+-[0-9]+\.parquet$")
_PART_TMP = re.compile(r"^\.[0-9]+-[0-9]+\.parquet\.[0-9]+\.tmp$")
_MANIFEST_TMP = re.compile(r"^\.manifest\.json\.[0-9]+\.tmp$")
_LOCK_TMP = re.compile(r"^\.lock\.([0-9]+)\.tmp$")
KINDS = ("runs", "traces")
JOURNAL = "chunks.jsonl"
"""The manifest's journal: one JSON line per chunk recorded since the manifest was last
written whole (`Store.record_chunk`), each bearing that manifest's `journal` token."""
MANIFEST_LIMIT = 64 * 2**20
"""Largest manifest read (bytes): far above what any sweep writes, far below exhausting memory."""
LOCK_GRACE = 5.0
"""Seconds after which an unreadable lock (a run killed while creating it) is judged stale."""


def traces_schema() -> pa.Schema:
    """The declared schema of a traces part."""
    import pyarrow as pa

    fields = [pa.field("episode_id", pa.string()), pa.field("step", pa.int64())]
    fields += [pa.field(c, pa.float64()) for c in TRACE_SCALARS]
    fields += [pa.field(c, pa.list_(pa.float64())) for c in TRACE_LISTS]
    fields += [pa.field(c, pa.binary()) for c in ("frame", "frame_goal")]
    return pa.schema(fields)


def runs_schema(swept: dict[str, pa.DataType]) -> pa.Schema:
    """The declared schema of a runs part for an experiment sweeping `swept` (name -> type)."""
    import pyarrow as pa

    keys, metrics = _run_columns()
    fields = [pa.field(n, t) for n, t in keys]
    fields += [pa.field(n, t) for n, t in swept.items()]
    fields += [pa.field(n, t) for n, t in metrics]
    return pa.schema(fields)


def swept_types(episodes: pd.DataFrame, keys: list[str]) -> dict[str, pa.DataType]:
    """One Arrow type per swept column, decided once from the whole episode table's dtypes.

    Deciding from the whole table (not per chunk) keeps every part of an experiment on one schema.
    Boolean, integer and float columns keep their kind; anything else (strings, lists, poses) is a
    string, and `encode_swept` writes non-strings as JSON.
    """
    import pandas as pd
    import pyarrow as pa

    types: dict[str, pa.DataType] = {}
    for k in keys:
        col = episodes[k]
        if pd.api.types.is_bool_dtype(col):
            types[k] = pa.bool_()
        elif pd.api.types.is_integer_dtype(col):
            types[k] = pa.int64()
        elif pd.api.types.is_float_dtype(col):
            types[k] = pa.float64()
        else:
            types[k] = pa.string()
    return types


def encode_swept(episodes: pd.DataFrame, types: dict[str, pa.DataType]) -> pd.DataFrame:
    """A copy of `episodes` whose swept columns hold values of their declared types."""
    import pyarrow as pa

    out = episodes.copy()
    for k, t in types.items():
        if t == pa.string():
            out[k] = [v if isinstance(v, str) else json.dumps(plain(v)) for v in out[k]]
    return out


def with_metadata(table: pa.Table, meta: dict[str, Any]) -> pa.Table:
    """`table` carrying vsexp's metadata (schema version and the caller's keys) in its schema."""
    info = {"schema_version": SCHEMA_VERSION, **meta}
    return table.replace_schema_metadata({METADATA_KEY: json.dumps(info).encode()})


def part_metadata(path: str | Path) -> dict[str, Any]:
    """The vsexp metadata stored in one Parquet part, validated (`PART_METADATA`); {} if the file
    is not a readable part or its metadata is not of that shape (the runner then computes the
    chunk again)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        if not _regular(Path(path)):
            return {}
        raw = pq.read_schema(path).metadata or {}
        meta = json.loads(raw.get(METADATA_KEY, b"{}"))
        PART_METADATA(meta, "")
    except (OSError, pa.ArrowException, ValueError, RecursionError, ShapeError):
        return {}
    return meta


_JOURNAL_LINE = record({"journal": STR, "chunk": STR, "entry": CHUNK},
                       {"session": OBJECT})
"""One line of the journal (`Store.record_chunk`)."""

PART_METADATA = record({}, {
    "schema_version": INT, "experiment": STR, "chunk": STR, "spec_hash": STR,
    "vsexp_version": STR, "engine_version": VERSION, "master_seed": INT})
"""The vsexp metadata of a Parquet part."""


def _why(e: BaseException) -> str:
    """What went wrong, short: the system's words for an errno (Arrow's included)."""
    text = " ".join(str(e.strerror if isinstance(e, OSError) and e.strerror else e).split())
    errno = re.search(r"\[errno (\d+)\]", text)
    return os.strerror(int(errno[1])) if errno else text or type(e).__name__


def _regular(path: Path) -> bool:
    """Whether `path` is a regular file (FileNotFoundError if it does not exist): a FIFO or a
    device is never opened, since reading one can block or never end."""
    return stat.S_ISREG(path.stat().st_mode)


def no_link(path: Path) -> Path:
    """`path`, refused if it is a symbolic link: the store never follows one inside an experiment
    folder (a link could make it read, write or delete files anywhere)."""
    if path.is_symlink():
        raise VsexpError(f"{path}: is a symbolic link (to {os.readlink(path)}); vsexp does not "
                         "follow links inside an experiment folder: replace it with a real "
                         "folder or file")
    return path


def experiment_dir(results: str | Path, name: str) -> Path:
    """The folder of experiment `name` under `results`; refuses names that are not one plain path
    component."""
    if not isinstance(name, str) or not _NAME.match(name) or name in (".", ".."):
        raise VsexpError(f"invalid experiment name {name!r}: use letters, digits, '_', '-' and '.'")
    if name.lower() in RESERVED:
        raise VsexpError(f"invalid experiment name {name!r}: {', '.join(sorted(RESERVED))} are "
                         "reserved for the page and the figures beside the experiments")
    return Path(results) / name


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _tmp_name(final: Path) -> Path:
    return final.with_name(f".{final.name}.{os.getpid()}.tmp")


def _write_atomic(final: Path, write: Callable[[Path], None]) -> None:
    """Write `final` by `write(temporary)` and a rename; on any failure the temporary file is
    removed, `final` is left as it was, and an I/O error (a full disk) names `final`."""
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise VsexpError(f"{final.parent}: cannot create the folder ({_why(e)})") from None
    tmp = _tmp_name(final)
    try:
        write(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, final)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        arrow = sys.modules.get("pyarrow")  # not imported: no Arrow error can have been raised
        if isinstance(e, OSError) or (arrow is not None and isinstance(e, arrow.ArrowException)):
            raise VsexpError(f"{final}: could not be written ({_why(e)}); the previous "
                             "version, if any, is unchanged") from None
        raise
    _fsync_dir(final.parent)


def write_bytes_atomic(final: Path, data: bytes) -> None:
    """Write `data` to `final` through a temporary file in the same folder and a rename."""
    _write_atomic(final, lambda tmp: tmp.write_bytes(data))


def write_table_atomic(final: Path, table: pa.Table) -> None:
    """Write a Parquet file to `final` through a temporary file in the same folder and a rename.
    Text columns are dictionary-encoded (ids, groups, statuses: few values, many rows), numbers
    not: their values are mostly distinct, where a dictionary costs a third of the write and
    makes the file larger (a runs part of 8,065 point-IBVS episodes: 19 -> 14 ms, 1.31 -> 1.15
    MB); what is read back is the same table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    texts = [f.name for f in table.schema
             if pa.types.is_string(f.type) or pa.types.is_large_string(f.type)]
    _write_atomic(final, lambda tmp: pq.write_table(table, tmp, compression="zstd",
                                                    use_dictionary=texts))


class Store:
    """The folder of one experiment: its manifest, its Parquet parts and its lock.

    Every path it opens, lists or deletes goes through `folder`/`part_path`, which refuse symbolic
    links; readers read exactly the parts the manifest records (`parts`).
    """

    def __init__(self, results: str | Path, name: str) -> None:
        self.name = name
        self.root = experiment_dir(results, name)

    @property
    def manifest_path(self) -> Path:
        return self.root / "manifest.json"

    def folder(self, kind: str) -> Path:
        """The checked folder of `kind` parts ("runs" or "traces"): neither it nor the experiment
        folder may be a symbolic link."""
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, not {kind!r}")
        no_link(self.root)
        return no_link(self.root / kind)

    def part_path(self, kind: str, chunk_id: str) -> Path:
        """Where the `kind` ("runs" or "traces") part of one chunk lives (checked: no links)."""
        if not CHUNK_ID.fullmatch(chunk_id):
            raise ValueError(f"not a chunk id: {chunk_id!r}")
        return no_link(self.folder(kind) / f"{chunk_id}.parquet")

    def exists(self) -> bool:
        return os.path.lexists(self.manifest_path)

    def read_manifest(self) -> Manifest | None:
        """The manifest (`Manifest.from_json`: checked field by field), or None when the
        experiment has never been run here. A damaged one is a `VsexpError` naming the file and
        what is wrong."""
        no_link(self.root)
        data = self._read_bounded(no_link(self.manifest_path), "", "")
        if data is None:
            return None
        try:
            manifest = json.loads(data)
        except RecursionError:
            raise self._damaged("JSON nested too deeply") from None
        except ValueError as e:  # JSONDecodeError, UnicodeDecodeError, huge integers
            raise self._damaged(" ".join(str(e).split())) from None
        try:
            return self._replay(Manifest.from_json(manifest))
        except ShapeError as e:
            raise self._damaged(str(e)) from None

    def _read_bounded(self, path: Path, subject: str, is_: str) -> bytes | None:
        """The bytes of the manifest's file `path` (itself, or its journal: `subject` and `is_`
        name it in the messages), None where it does not exist; a `_damaged` error where it is
        not a regular file, cannot be read or is larger than MANIFEST_LIMIT."""
        try:
            if not _regular(path):
                raise self._damaged(f"{subject}{is_}not a regular file")
            with open(path, "rb") as f:
                data = f.read(MANIFEST_LIMIT + 1)
        except FileNotFoundError:
            return None
        except OSError as e:
            raise self._damaged(f"{subject}cannot be read: {_why(e)}") from None
        if len(data) > MANIFEST_LIMIT:
            raise self._damaged(f"{subject}{is_}larger than {MANIFEST_LIMIT // 2**20} MiB")
        return data

    def _damaged(self, what: str) -> VsexpError:
        return VsexpError(f"{self.manifest_path}: not a valid manifest ({what}); run the "
                          "experiment again with --force to recompute it")

    def write_manifest(self, manifest: Manifest) -> None:
        """Replace the manifest atomically (`Manifest.to_json`, indented by 2: the runner's
        `_mark_failed_in_place` relies on it), under a new journal token: the journal's lines
        are in it now, so the journal is removed (a line left by a kill between the two bears
        the old token, and no reader applies it)."""
        manifest.journal = f"{os.getpid()}-{time.time_ns()}"
        data = json.dumps(jsonable(manifest.to_json()), indent=2, sort_keys=False).encode() + b"\n"
        no_link(self.root)
        write_bytes_atomic(self.manifest_path, data)
        with contextlib.suppress(FileNotFoundError):
            no_link(self.journal_path).unlink()

    @property
    def journal_path(self) -> Path:
        return self.root / JOURNAL

    def record_chunk(self, manifest: Manifest, chunk_id: str) -> int:
        """Record one chunk's entry (and the last session's counts) by appending one line to
        the journal, flushed to disk: a run's cost per chunk that does not grow with the chunks
        already recorded, where rewriting the manifest grew with all of them. The bytes written.

        The manifest must have been written (`write_manifest`) by this process first: the line
        bears its journal token. A kill mid-line leaves a torn last line, which readers skip (the
        chunk is then computed again, as when a kill falls before the manifest's rewrite)."""
        if manifest.journal is None:
            raise ValueError("record_chunk before write_manifest: the manifest has no journal")
        line = {"journal": manifest.journal, "chunk": chunk_id,
                "entry": manifest.chunks[chunk_id].to_json()}
        if manifest.sessions:
            line["session"] = {k: manifest.sessions[-1].get(k) for k in ("ran", "failed")}
        data = json.dumps(jsonable(line), separators=(",", ":")).encode() + b"\n"
        no_link(self.root)
        path = no_link(self.journal_path)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW
                         | os.O_NONBLOCK | os.O_CLOEXEC, 0o644)  # a FIFO: refused, not waited on
            try:
                if not stat.S_ISREG(os.fstat(fd).st_mode):
                    raise OSError(0, "not a regular file")
                os.write(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as e:
            raise VsexpError(f"{path}: could not be written ({_why(e)}); the chunk's part is "
                             "stored but not recorded: a resumed run computes it again") from None
        return len(data)

    def _replay(self, manifest: Manifest) -> Manifest:
        """`manifest` with the journal's lines of its token applied, in order (a line of another
        token, a torn last line or a line naming no chunk of the manifest is not applied)."""
        if manifest.journal is None:
            return manifest
        data = self._read_bounded(no_link(self.journal_path), f"its journal {JOURNAL} ", "is ")
        if data is None:
            return manifest
        for raw in data.split(b"\n"):
            try:
                line = json.loads(raw)
                _JOURNAL_LINE(line, JOURNAL)
                if line["journal"] != manifest.journal or line["chunk"] not in manifest.chunks:
                    continue
                entry = ChunkRecord.from_json(line["entry"], f"{JOURNAL}.{line['chunk']}")
            except (ValueError, RecursionError, ShapeError):
                continue  # a torn line (a kill mid-append), or another's: not applied
            manifest.chunks[line["chunk"]] = entry
            if manifest.sessions and "session" in line:
                manifest.sessions[-1].update(line["session"])
        return manifest

    def write_part(self, kind: str, chunk_id: str, table: pa.Table) -> Path:
        """Store one chunk's part atomically, replacing an older one of the same chunk."""
        path = self.part_path(kind, chunk_id)
        write_table_atomic(path, table)
        return path

    def remove_part(self, kind: str, chunk_id: str) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.part_path(kind, chunk_id).unlink()

    def _files(self, kind: str) -> list[Path]:
        """The entries of one parts folder ([] if there is none)."""
        folder = self.folder(kind)
        return sorted(folder.iterdir()) if folder.is_dir() else []

    def part_ids(self, kind: str) -> set[str]:
        """Chunk ids that have a `kind` part on disk."""
        return {p.name.removesuffix(".parquet") for p in self._files(kind)
                if _PART_FILE.fullmatch(p.name)}

    def parts(self, kind: str, manifest: Manifest) -> list[Path]:
        """Exactly the `kind` parts `manifest` records, in chunk order: runs of chunks `done` or
        `error`, traces of chunks `done` with traces. A recorded part that is missing is an
        error; a part the manifest does not record (a run killed before recording it) is not
        read."""
        out = []
        for cid, chunk in sorted(manifest.chunks.items()):
            recorded = (chunk.state in (ChunkState.DONE, ChunkState.ERROR) if kind == "runs"
                        else chunk.state is ChunkState.DONE and chunk.traces is True)
            if not recorded:
                continue
            path = self.part_path(kind, cid)
            if not path.is_file():
                raise VsexpError(f"{path}: missing, though the manifest records chunk {cid} as "
                                 f"{chunk.state}; run the experiment again to recompute it")
            problem = part_problem(path, kind, cid, chunk, manifest)
            if problem:
                raise VsexpError(f"{path}: {problem}; it is not the part the manifest records: "
                                 "run the experiment again with --force to recompute it")
            out.append(path)
        self._fit_together(kind, out)
        return out

    def _fit_together(self, kind: str, files: list[Path]) -> None:
        """Refuse parts whose columns no cast reconciles (a column stored with two types),
        from their footers, before any reader reads only some of their columns."""
        if len(files) < 2:
            return
        import pyarrow as pa

        try:
            pa.unify_schemas([read_part_schema(f) for f in files], promote_options="permissive")
        except pa.ArrowException as e:
            raise VsexpError(f"{self.folder(kind)}: parts that do not fit together "
                             f"({_why(e)}); run the experiment again with --force") from None

    def tidy(self, keep: set[str]) -> None:
        """Remove temporary files left by a killed run and parts of chunks not in `keep` (only
        files named as vsexp names them)."""
        for kind in KINDS:
            for p in self._files(kind):
                part = _PART_FILE.fullmatch(p.name)
                if _PART_TMP.fullmatch(p.name) or (part and p.stem not in keep):
                    p.unlink()
        self._remove_root_temporaries()

    def _remove_root_temporaries(self) -> None:
        if not no_link(self.root).is_dir():
            return
        for p in self.root.iterdir():
            lock_tmp = _LOCK_TMP.fullmatch(p.name)
            if _MANIFEST_TMP.fullmatch(p.name) or (lock_tmp and not _pid_alive(int(lock_tmp[1]))):
                p.unlink()

    def clear(self) -> None:
        """Delete every stored part and the manifest (for --force): only files named as vsexp
        names them; the lock stays."""
        for kind in KINDS:
            for p in self._files(kind):
                if _PART_FILE.fullmatch(p.name) or _PART_TMP.fullmatch(p.name):
                    p.unlink()
        self._remove_root_temporaries()
        with contextlib.suppress(FileNotFoundError):
            no_link(self.root)
            self.manifest_path.unlink()
        with contextlib.suppress(FileNotFoundError):
            no_link(self.journal_path).unlink()

    def lock(self) -> ExperimentLock:
        no_link(self.root)
        return ExperimentLock(no_link(self.root / ".lock"))

    def run_columns(self, manifest: Manifest) -> list[str]:
        """The names of the runs table's columns (every recorded part's, from their footers,
        in order of first appearance), read without its data."""
        names: dict[str, None] = {}
        for f in self.parts("runs", manifest):
            names.update(dict.fromkeys(read_part_schema(f).names))
        return list(names)

    def read_runs(self, manifest: Manifest | None = None,
                  columns: Sequence[str] | None = None) -> Columns:
        """Every episode the manifest (read if not given) records, in sweep-table order, as
        numpy columns read without pandas (`load_runs` is the same table as a DataFrame; `vsexp
        show` and `check` read a column at a time instead: `scan_runs`). Older parts lack newer
        columns: NaN (or None) there. `columns`: only these (those stored) and episode_index,
        which orders the rows."""
        from vsexp.store.columns import Columns

        manifest = self.read_manifest() if manifest is None else manifest
        files = self.parts("runs", manifest) if manifest is not None else []
        if not files:
            return Columns()
        import numpy as np
        import pyarrow as pa

        try:
            wanted = None if columns is None else ["episode_index", *columns]
            table = pa.concat_tables([_read_part(f, wanted) for f in files],
                                     promote_options="permissive")
        except pa.ArrowException as e:  # a column stored with two types no cast reconciles
            raise VsexpError(f"{self.folder('runs')}: parts that do not fit together "
                             f"({_why(e)}); run the experiment again with --force") from None
        index = Columns(table.select(["episode_index"]))["episode_index"]
        order = np.argsort(index, kind="stable")
        in_order = bool(np.all(order == np.arange(len(order))))  # the parts' own order, mostly
        return Columns(table, None if in_order else order)

    def scan_runs(self, manifest: Manifest) -> Columns:
        """The runs the manifest records, in sweep-table order, as columns read from the parts
        one at a time when used and not kept (`columns.PartColumns`): what `vsexp show` reads
        a store of 10^7 runs by."""
        import numpy as np
        import pyarrow as pa

        from vsexp.store.columns import Columns, PartColumns, to_numpy

        files = self.parts("runs", manifest)
        if not files:
            return Columns()
        schemas = [read_part_schema(f) for f in files]
        unified = pa.unify_schemas(schemas, promote_options="permissive")
        rows = [pq_rows(f) for f in files]

        def read(name: str) -> list[pa.Array]:  # no pa.chunked_array nor cast: both import pandas
            t = unified.field(name).type
            out = []
            for f, schema, n in zip(files, schemas, rows, strict=True):
                chunks = _read_part(f, [name]).column(0).chunks if name in schema.names else []
                if any(c.type != t for c in chunks):
                    chunks = [c.cast(t) for c in chunks]  # an older part's type, promoted
                out += chunks or [pa.nulls(n, t)]
            return out

        index = to_numpy(read("episode_index"))
        order = np.argsort(index, kind="stable")
        in_order = bool(np.all(order == np.arange(len(order))))
        return PartColumns(read, unified.names, int(sum(rows)), None if in_order else order)

    def column_chunks(self, manifest: Manifest, name: str) -> Iterator[pa.Array]:
        """Runs column `name` in the parts' row order (`read_runs` before its `order`), read
        a part at a time and not kept: an older part without it gives nulls."""
        import pyarrow as pa

        for f in self.parts("runs", manifest):
            table = _read_part(f, [name])
            if table.num_columns:
                yield from table.column(0).chunks
            else:
                yield pa.nulls(pq_rows(f), pa.string())

    def load_runs(self, manifest: Manifest | None = None,
                  columns: Sequence[str] | None = None) -> pd.DataFrame:
        """Every episode the manifest (read if not given) records, in sweep-table order, as a
        pandas DataFrame (`read_runs`; only `columns` and episode_index if given), converted
        column by column, each Arrow column freed once converted (the peak is about the frame,
        not the frame and the table)."""
        return self.read_runs(manifest, columns).to_pandas(consume=True)

    def load_traces(self, runs: pd.DataFrame | None = None,
                    manifest: Manifest | None = None) -> pd.DataFrame:
        """Every step the manifest (read if not given) records, ordered as the episodes of `runs`
        (loaded if not given), then step."""
        import pandas as pd

        manifest = self.read_manifest() if manifest is None else manifest
        df = _read_parts(self.parts("traces", manifest)) if manifest else pd.DataFrame()
        if df.empty:
            return traces_schema().empty_table().to_pandas() if not len(df.columns) else df
        runs = self.load_runs(manifest) if runs is None else runs
        position = dict(zip(runs["episode_id"], runs["episode_index"], strict=True))
        df["_order"] = df["episode_id"].map(position)
        df = df.sort_values(["_order", "episode_id", "step"], kind="stable", ignore_index=True)
        return df.drop(columns="_order")


_TEXT = ("string", "large_string")
REQUIRED = {"runs": {"episode_id": _TEXT, "episode_index": ("int64",)},
            "traces": {"episode_id": _TEXT, "step": ("int64",)}}
"""The columns every part of a kind holds, and their Arrow types: what readers key rows by."""


def part_problem(path: Path, kind: str, chunk_id: str, chunk: dict[str, Any],
                 manifest: Manifest) -> str | None:
    """Why the `kind` part at `path` is not the one the manifest records for chunk `chunk_id`
    (its entry `chunk`), or None: its footer alone is read (metadata, row count, schema), as the
    runner checks a part before it resumes. A runs part holds one row per episode of its chunk;
    both kinds name their chunk and the experiment's spec hash, and hold the key columns."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        with pq.ParquetFile(path) as f:
            rows, schema = f.metadata.num_rows, f.schema_arrow
    except (OSError, pa.ArrowException) as e:
        raise _unreadable(path, e) from None
    meta = part_metadata(path)
    if meta.get("chunk") != chunk_id:
        return (f"it holds chunk {got(meta.get('chunk'))}, not {chunk_id}" if meta.get("chunk")
                else "it carries no vsexp chunk id")
    if "spec_hash" in meta and meta["spec_hash"] != manifest.spec_hash:
        return f"it was made by another version of the experiment (spec hash {meta['spec_hash']})"
    for name, kind_of in REQUIRED[kind].items():
        if name not in schema.names:
            return f"it has no {name} column"
        if str(schema.field(name).type) not in kind_of:
            return f"its {name} column is {schema.field(name).type}, not {kind_of[0]}"
    if kind == "runs" and rows != chunk.episodes:
        return f"it holds {rows:,} rows, and its chunk {chunk.episodes:,} episodes"
    return None


def pq_rows(path: Path) -> int:
    """The row count of one part, from its footer."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        with pq.ParquetFile(path) as f:
            return f.metadata.num_rows
    except (OSError, pa.ArrowException) as e:
        raise _unreadable(path, e) from None


def read_part_schema(path: Path) -> pa.Schema:
    """The schema of one part; an unreadable part is a `VsexpError` naming it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        return pq.read_schema(path)
    except (OSError, pa.ArrowException) as e:
        raise _unreadable(path, e) from None


def _unreadable(path: Path, e: BaseException) -> VsexpError:
    return VsexpError(f"{path}: not a readable Parquet part ({_why(e)}); "
                      "run the experiment again to replace it")


def _read_part(path: Path, columns: Sequence[str] | None = None) -> pa.Table:
    """One Parquet part (only `columns`, those it has, if given); an unreadable one is a
    `VsexpError` naming it. (`pq.ParquetFile`, not `pq.read_table`: that one imports pyarrow's
    dataset layer and pandas.)"""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        with pq.ParquetFile(path) as f:
            if columns is None:
                return f.read()
            wanted = set(columns)
            return f.read(columns=[c for c in f.schema_arrow.names if c in wanted])
    except (OSError, pa.ArrowException) as e:
        raise _unreadable(path, e) from None


def _read_parts(files: list[Path]) -> pd.DataFrame:
    """These parts as one DataFrame (older parts lack newer columns: NaN there)."""
    import pandas as pd

    if not files:
        return pd.DataFrame()
    frames = [_read_part(f).to_pandas() for f in files]
    return pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]


def load(name: str, results: str | Path = "results") -> tuple[pd.DataFrame, pd.DataFrame]:
    """The stored runs (one row per episode) and traces (one row per recorded step) of experiment
    `name`, as pandas DataFrames in sweep-table order (and step order); for notebooks. Exactly
    what the manifest records.

    >>> runs, traces = load("ch15_ibvs_depth")     # doctest: +SKIP
    >>> runs.groupby("controller.depth").steps.median()  # doctest: +SKIP
    """
    store = Store(results, name)
    manifest = store.read_manifest()
    if manifest is None:
        raise VsexpError(f"no experiment {name!r} in {results}/ (see `vsexp ls`)")
    runs = store.load_runs(manifest)
    return runs, store.load_traces(runs, manifest)


def scan(results: str | Path) -> list[tuple[str, dict[str, Any] | None, str | None]]:
    """(name, manifest, problem) of every experiment folder under `results`, sorted by name:
    `problem` is None and `manifest` validated, or `manifest` is None and `problem` says in one
    line why the store cannot be read (a damaged manifest, a symbolic link)."""
    root = Path(results)
    if not root.is_dir():
        return []
    out: list[tuple[str, dict[str, Any] | None, str | None]] = []
    for d in sorted(root.iterdir()):
        if not (d.is_dir() and os.path.lexists(d / "manifest.json")):
            continue
        try:
            out.append((d.name, Store(results, d.name).read_manifest(), None))
        except VsexpError as e:
            out.append((d.name, None, str(e)))
    return out


def list_experiments(results: str | Path) -> list[tuple[str, dict[str, Any] | None]]:
    """(name, manifest) of every experiment folder under `results`, sorted by name (manifest None
    if it cannot be read; `scan` says why)."""
    return [(name, manifest) for name, manifest, _ in scan(results)]


# --- the lock -------------------------------------------------------------------------------------


def _pid_alive(pid: int) -> bool:
    """True if process `pid` exists on this host and is not a zombie."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    with contextlib.suppress(OSError, IndexError):
        text = Path(f"/proc/{pid}/stat").read_text()
        return text[text.rindex(")") + 2] != "Z"
    return True


def _stderr(text: str) -> None:
    print(text, file=sys.stderr)


_HELD: set[str] = set()
"""The lock files this process holds: a POSIX lock is the process's, so asking again here (or
opening and closing the file, which drops the lock) must not go through the file."""


class ExperimentLock:
    """An exclusive lock on one experiment folder: a POSIX record lock (`fcntl.lockf`) on the
    file `.lock`, which also holds pid, host and start time for those who ask who writes.

    The kernel arbitrates: of any number of processes that take the lock at once, one gets it,
    and it is released when its process ends however it ends (a kill included), so a stale lock
    is taken over atomically, by taking it; nobody ever removes a lock file another process may
    hold (the holder removes its own, while holding it, and a taker checks that the file it
    locked is still the one in place). A POSIX lock is not inherited by forked workers, so a
    killed run's orphans do not keep it. A lock file without a POSIX lock still refuses the run
    when it names a live process on this host (an older vsexp, which locked by the file alone)
    or another host (whose processes cannot be checked), or is unreadable (not empty) and
    younger than `LOCK_GRACE` seconds; an empty one names nobody and is taken.
    """

    def __init__(self, path: Path, say: Callable[[str], None] = _stderr) -> None:
        self.path = path
        self.held = False
        self.say = say
        self._fd: int | None = None

    def holder(self) -> dict[str, Any] | None:
        """Who holds the lock ({} if it cannot be read yet), or None if nobody holds it (or only
        a stale holder)."""
        import fcntl

        if str(self.path) in _HELD:
            return self._me()
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        except FileNotFoundError:
            return None
        except OSError as e:
            return {} if self._stale(_why(e)) is None else None
        try:
            info = self._content(fd)
            try:
                fcntl.lockf(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            except OSError:  # a live process holds it
                return info if isinstance(info, dict) else {}
        finally:
            os.close(fd)
        if info == "empty" or self._stale(info) is not None:
            return None
        return info if isinstance(info, dict) else {}

    def _me(self) -> dict[str, Any]:
        return {"pid": os.getpid(), "host": socket.gethostname(),
                "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}

    def _content(self, fd: int) -> dict[str, Any] | str | None:
        """The holder written in the open lock file ({pid, host, since}), or why it cannot be
        read ('empty' for an empty file)."""
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                return "not a regular file"
            data = os.pread(fd, 4096, 0)
        except OSError as e:
            return _why(e)
        try:
            info = json.loads(data)
            _LOCK(info, "")
        except (ValueError, RecursionError, ShapeError) as e:
            return "empty" if not data.strip() else " ".join(str(e).split())[:80]
        return info

    def _stale(self, info: dict[str, Any] | str) -> str | None:
        """Why the lock file's content `info` (not locked by any process) is stale, or None if
        it still stands for a holder."""
        if isinstance(info, str):
            try:
                age = time.time() - self.path.stat().st_mtime
            except FileNotFoundError:
                return "it is gone"
            if age < LOCK_GRACE:
                return None
            return f"it is unreadable ({info}) and {age:.0f} s old"
        if info["host"] != socket.gethostname():
            return None
        return None if _pid_alive(info["pid"]) else f"its process {info['pid']} is gone"

    def _refusal(self, info: dict[str, Any] | str) -> VsexpError:
        if isinstance(info, str) or not info:
            what = f"unreadable ({info})" if info else "being written"
            return VsexpError(
                f"{self.path}: the lock is {what} and under {LOCK_GRACE:.0f} s old, so another "
                "run may be starting; try again in a few seconds")
        return VsexpError(
            f"{self.path.parent.name}: another run (pid {info['pid']} on {info['host']}, since "
            f"{info.get('since')}) is writing this experiment; wait for it, or delete "
            f"{self.path} if it is gone")

    def acquire(self) -> None:
        import fcntl

        if str(self.path) in _HELD:
            raise self._refusal(self._me())
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(100):  # each round: the file in place, locked, or its holder refuses
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK
                             | os.O_CLOEXEC, 0o644)
            except OSError as e:
                raise VsexpError(f"{self.path}: cannot open the lock ({_why(e)})") from None
            try:
                try:
                    fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:  # held: say by whom, once the holder has written it
                    info = self._content(fd)
                    for _ in range(40):
                        if isinstance(info, dict):
                            break
                        time.sleep(0.025)
                        info = self._content(fd)
                    raise self._refusal(info if isinstance(info, dict) else "") from None
                try:  # the file locked must be the one in place: its holder may have removed it
                    same = os.path.samestat(os.fstat(fd), os.stat(self.path, follow_symlinks=False))
                except FileNotFoundError:
                    same = False
                if not same:
                    continue
                self._take(fd)
                self._fd, fd = fd, None
                _HELD.add(str(self.path))
                self.held = True
                return
            finally:
                if fd is not None:
                    os.close(fd)
        raise VsexpError(f"could not take the lock {self.path}")

    def _take(self, fd: int) -> None:
        """Write this process into the lock file `fd`, which it has locked, unless the file
        still stands for another holder (`_stale`)."""
        info = self._content(fd)
        if info != "empty":  # an empty file names nobody: created just now, by a taker
            why = self._stale(info)
            if why is None:
                raise self._refusal(info)
            self.say(f"note: taking over the stale lock {self.path}: {why}")
        data = json.dumps(self._me()).encode()
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, data, 0)
            os.fsync(fd)
        except OSError as e:
            raise VsexpError(f"{self.path}: cannot write the lock ({_why(e)})") from None

    def release(self) -> None:
        """Remove the lock file while still holding it, then drop the lock."""
        if self.held and self._fd is not None:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
            _HELD.discard(str(self.path))
            os.close(self._fd)
            self._fd = None
        self.held = False

    def __enter__(self) -> ExperimentLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


_LOCK = record({"pid": POSITIVE, "host": STR}, {"since": optional(STR)})
"""The content of a lock file."""
