"""The result database on disk: one folder per experiment, Parquet parts, a manifest and a lock.

Layout of `results/<experiment>/`:

- `manifest.json`: what was run (the experiment as written and resolved, hashes, versions, git
  commit, host, command line, times) and the state of every chunk;
- `runs/<chunk>.parquet`: one row per episode (episode_id, episode_index (its row in the full
  sweep table), seed, group, each swept parameter as its own column, the summary metrics, and
  `message` for episodes whose chunk failed);
- `traces/<chunk>.parquet`: the per-step history in long form, keyed by episode_id and step;
- `.lock`: present while a run writes the folder.

Every file is written to a temporary name in its own folder and renamed into place, so a killed run
leaves either the old file or the new one, never half of one. The Parquet schemas are declared
here and versioned: a later version may only add columns, so old parts stay readable. This module
stores and reads; it does not interpret what the numbers mean.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from vsexp.errors import VsexpError

SCHEMA_VERSION = 1
"""Version of the runs and traces schemas; bump when adding columns (never remove or retype)."""

METADATA_KEY = b"vsexp"

# Columns every runs part starts with, then the swept parameters, then these metrics.
RUN_KEYS: list[tuple[str, pa.DataType]] = [
    ("episode_id", pa.string()),
    ("episode_index", pa.int64()),
    ("seed", pa.uint64()),
    ("group", pa.string()),
]
RUN_METRICS: list[tuple[str, pa.DataType]] = [
    ("status", pa.string()),
    ("steps", pa.int64()),
    ("final_enorm", pa.float64()),
    ("final_err_px", pa.float64()),
    ("pose_err_t", pa.float64()),
    ("pose_err_r", pa.float64()),
    ("path_length", pa.float64()),
    ("retreat", pa.float64()),
    ("min_depth", pa.float64()),
    ("max_jcond", pa.float64()),
    ("first_left_image", pa.int64()),
    ("message", pa.string()),
]
TRACE_SCALARS = ("enorm", "jcond", "vx", "vy", "vz", "wx", "wy", "wz",
                 "x", "y", "z", "roll", "pitch", "yaw",
                 "est_x", "est_y", "est_z", "est_roll", "est_pitch", "est_yaw")
TRACE_LISTS = ("u", "v", "z_true", "z_est", "s")

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def traces_schema() -> pa.Schema:
    """The declared schema of a traces part."""
    fields = [pa.field("episode_id", pa.string()), pa.field("step", pa.int64())]
    fields += [pa.field(c, pa.float64()) for c in TRACE_SCALARS]
    fields += [pa.field(c, pa.list_(pa.float64())) for c in TRACE_LISTS]
    return pa.schema(fields)


def runs_schema(swept: dict[str, pa.DataType]) -> pa.Schema:
    """The declared schema of a runs part for an experiment sweeping `swept` (name -> type)."""
    fields = [pa.field(n, t) for n, t in RUN_KEYS]
    fields += [pa.field(n, t) for n, t in swept.items()]
    fields += [pa.field(n, t) for n, t in RUN_METRICS]
    return pa.schema(fields)


def swept_types(episodes: pd.DataFrame, keys: list[str]) -> dict[str, pa.DataType]:
    """One Arrow type per swept column, decided once from the whole episode table's dtypes.

    Deciding from the whole table (not per chunk) keeps every part of an experiment on one schema.
    Boolean, integer and float columns keep their kind; anything else (strings, lists, poses) is a
    string, and `encode_swept` writes non-strings as JSON.
    """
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
    out = episodes.copy()
    for k, t in types.items():
        if t == pa.string():
            out[k] = [v if isinstance(v, str) else json.dumps(_plain(v)) for v in out[k]]
    return out


def _plain(v: Any) -> Any:
    """`v` with numpy scalars and arrays turned into JSON-able Python values."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {str(a): _plain(b) for a, b in v.items()}
    return v


def jsonable(v: Any) -> Any:
    """`v` made safe for `json.dumps` (numpy values, tuples, non-finite floats as strings)."""
    v = _plain(v)
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, list):
        return [jsonable(x) for x in v]
    if isinstance(v, dict):
        return {a: jsonable(b) for a, b in v.items()}
    return v


def with_metadata(table: pa.Table, meta: dict[str, Any]) -> pa.Table:
    """`table` carrying vsexp's metadata (schema version and the caller's keys) in its schema."""
    info = {"schema_version": SCHEMA_VERSION, **meta}
    return table.replace_schema_metadata({METADATA_KEY: json.dumps(info).encode()})


def part_metadata(path: str | Path) -> dict[str, Any]:
    """The vsexp metadata stored in one Parquet part; {} if the file is not a readable part."""
    try:
        raw = pq.read_schema(path).metadata or {}
        return json.loads(raw.get(METADATA_KEY, b"{}"))
    except (OSError, pa.ArrowException, ValueError):
        return {}


def experiment_dir(results: str | Path, name: str) -> Path:
    """The folder of experiment `name` under `results`; refuses names that are not one plain path
    component."""
    if not isinstance(name, str) or not _NAME.match(name) or name in (".", ".."):
        raise VsexpError(f"invalid experiment name {name!r}: use letters, digits, '_', '-' and '.'")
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


def write_bytes_atomic(final: Path, data: bytes) -> None:
    """Write `data` to `final` through a temporary file in the same folder and a rename."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(final)
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, final)
    _fsync_dir(final.parent)


def write_table_atomic(final: Path, table: pa.Table) -> None:
    """Write a Parquet file to `final` through a temporary file in the same folder and a rename."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_name(final)
    pq.write_table(table, tmp, compression="zstd")
    with open(tmp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(tmp, final)


class Store:
    """The folder of one experiment: its manifest, its Parquet parts and its lock."""

    def __init__(self, results: str | Path, name: str) -> None:
        self.name = name
        self.root = experiment_dir(results, name)

    @property
    def manifest_path(self) -> Path:
        return self.root / "manifest.json"

    def part_path(self, kind: str, chunk_id: str) -> Path:
        """Where the `kind` ("runs" or "traces") part of one chunk lives."""
        return self.root / kind / f"{chunk_id}.parquet"

    def exists(self) -> bool:
        return self.manifest_path.exists()

    def read_manifest(self) -> dict[str, Any] | None:
        """The manifest, or None when the experiment has never been run here."""
        try:
            text = self.manifest_path.read_text()
        except FileNotFoundError:
            return None
        try:
            return json.loads(text)
        except json.JSONDecodeError as e:
            raise VsexpError(f"{self.manifest_path}: not a valid manifest ({e}); "
                             "rerun with --force to start afresh") from None

    def write_manifest(self, manifest: dict[str, Any]) -> None:
        """Replace the manifest atomically."""
        data = json.dumps(jsonable(manifest), indent=2, sort_keys=False).encode() + b"\n"
        write_bytes_atomic(self.manifest_path, data)

    def write_part(self, kind: str, chunk_id: str, table: pa.Table) -> Path:
        """Store one chunk's part atomically, replacing an older one of the same chunk."""
        path = self.part_path(kind, chunk_id)
        write_table_atomic(path, table)
        return path

    def remove_part(self, kind: str, chunk_id: str) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.part_path(kind, chunk_id).unlink()

    def part_ids(self, kind: str) -> set[str]:
        """Chunk ids that have a `kind` part on disk."""
        folder = self.root / kind
        return {p.stem for p in folder.glob("*.parquet")} if folder.is_dir() else set()

    def tidy(self, keep: set[str]) -> None:
        """Remove temporary files left by a killed run and parts of chunks not in `keep`."""
        for kind in ("runs", "traces"):
            folder = self.root / kind
            if not folder.is_dir():
                continue
            for p in folder.iterdir():
                if p.name.endswith(".tmp") or (p.suffix == ".parquet" and p.stem not in keep):
                    p.unlink()
        for p in self.root.glob(".*.tmp"):
            p.unlink()

    def clear(self) -> None:
        """Delete every stored part and the manifest (for --force); the lock stays."""
        for kind in ("runs", "traces"):
            folder = self.root / kind
            if folder.is_dir():
                for p in folder.iterdir():
                    p.unlink()
        with contextlib.suppress(FileNotFoundError):
            self.manifest_path.unlink()

    def lock(self) -> ExperimentLock:
        return ExperimentLock(self.root / ".lock")

    def load_runs(self) -> pd.DataFrame:
        """Every stored episode, in sweep-table order."""
        df = _read_parts(self.root / "runs")
        if df.empty:
            return df
        return df.sort_values("episode_index", kind="stable", ignore_index=True)

    def load_traces(self, runs: pd.DataFrame | None = None) -> pd.DataFrame:
        """Every stored step, ordered as the episodes of `runs` (loaded if not given), then step."""
        df = _read_parts(self.root / "traces")
        if df.empty:
            return traces_schema().empty_table().to_pandas() if not len(df.columns) else df
        runs = self.load_runs() if runs is None else runs
        position = dict(zip(runs["episode_id"], runs["episode_index"], strict=True))
        df["_order"] = df["episode_id"].map(position)
        df = df.sort_values(["_order", "episode_id", "step"], kind="stable", ignore_index=True)
        return df.drop(columns="_order")


def _read_parts(folder: Path) -> pd.DataFrame:
    """All parts of one folder as one DataFrame (older parts lack newer columns: NaN there)."""
    files = sorted(folder.glob("*.parquet")) if folder.is_dir() else []
    if not files:
        return pd.DataFrame()
    frames = []
    for f in files:
        try:
            frames.append(pq.read_table(f).to_pandas())
        except (OSError, pa.ArrowException) as e:
            raise VsexpError(f"{f}: not a readable Parquet part ({' '.join(str(e).split())}); "
                             "run the experiment again to replace it") from None
    return pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]


def load(name: str, results: str | Path = "results") -> tuple[pd.DataFrame, pd.DataFrame]:
    """The stored runs (one row per episode) and traces (one row per recorded step) of experiment
    `name`, as pandas DataFrames in sweep-table order (and step order); for notebooks.

    >>> runs, traces = load("ibvs_depth")          # doctest: +SKIP
    >>> runs.groupby("controller.depth").steps.median()  # doctest: +SKIP
    """
    store = Store(results, name)
    if not store.exists():
        raise VsexpError(f"no experiment {name!r} in {results}/ (see `vsexp ls`)")
    runs = store.load_runs()
    return runs, store.load_traces(runs)


def list_experiments(results: str | Path) -> list[tuple[str, dict[str, Any] | None]]:
    """(name, manifest) of every experiment folder under `results`, sorted by name."""
    root = Path(results)
    if not root.is_dir():
        return []
    out = []
    for d in sorted(p for p in root.iterdir() if p.is_dir() and (p / "manifest.json").exists()):
        try:
            out.append((d.name, Store(results, d.name).read_manifest()))
        except VsexpError:
            out.append((d.name, None))
    return out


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
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 2] != "Z"
    return True


class ExperimentLock:
    """An exclusive lock on one experiment folder: a file created with O_EXCL holding pid and host.

    A lock whose process no longer runs on this host is stale and taken over; a lock held by a live
    process, or by another host (whose processes cannot be checked), refuses the run.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.held = False

    def holder(self) -> dict[str, Any] | None:
        """Who holds the lock, or None if nobody holds it (or only a stale holder)."""
        info = self._read()
        if info is None or self._stale(info):
            return None
        return info

    def _read(self) -> dict[str, Any] | None:
        try:
            return json.loads(self.path.read_text() or "{}")
        except FileNotFoundError:
            return None
        except (json.JSONDecodeError, UnicodeDecodeError):
            return {}

    @staticmethod
    def _stale(info: dict[str, Any]) -> bool:
        if info.get("host") != socket.gethostname():
            return False
        pid = info.get("pid")
        return not isinstance(pid, int) or not _pid_alive(pid)

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = {"pid": os.getpid(), "host": socket.gethostname(),
              "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                info = self._read()
                if info is None:
                    continue
                if not self._stale(info):
                    raise VsexpError(
                        f"{self.path.parent.name}: another run (pid {info.get('pid')} on "
                        f"{info.get('host')}, since {info.get('since')}) is writing this "
                        f"experiment; wait for it, or delete {self.path} if it is gone") from None
                with contextlib.suppress(FileNotFoundError):
                    self.path.unlink()
                continue
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            self.held = True
            return
        raise VsexpError(f"could not take the lock {self.path}")

    def release(self) -> None:
        if self.held:
            info = self._read()
            if info and info.get("pid") == os.getpid():
                with contextlib.suppress(FileNotFoundError):
                    self.path.unlink()
            self.held = False

    def __enter__(self) -> ExperimentLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def iter_part_files(results: str | Path, kind: str) -> Iterator[tuple[str, list[Path]]]:
    """(experiment, its `kind` part files) for every experiment under `results` that has any."""
    for name, _ in list_experiments(results):
        files = sorted((Path(results) / name / kind).glob("*.parquet"))
        if files:
            yield name, files
