"""The result database on disk: atomic parts, declared schemas, load, and the experiment lock."""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from vsexp.common.errors import VsexpError
from vsexp.store import store as st
from vsexp.store.manifest import Manifest


def _runs_table(ids: list[int], swept: dict | None = None) -> pa.Table:
    swept = swept or {}
    types = {k: pa.float64() for k in swept}
    df = pd.DataFrame({"episode_id": [f"rep={i}" for i in ids], "episode_index": ids,
                       "seed": [i + 100 for i in ids], "group": "g", **swept})
    for name, _ in st.RUN_METRICS:
        df[name] = None
    df["status"] = "converged"
    df["steps"] = 10
    schema = st.runs_schema(types)
    return pa.Table.from_pandas(df[schema.names], schema=schema, preserve_index=False)


def _manifest_json(chunks: dict[str, int], state: str = "done") -> dict:
    """The smallest valid manifest document recording these chunks (id -> episodes), all in
    `state`."""
    return {"name": "exp", "spec_hash": "h", "state": "complete", "episodes": sum(chunks.values()),
            "layout": {"chunk_size": 2, "limit": None},
            "chunks": {c: {"state": state, "episodes": n, "traces": False}
                       for c, n in chunks.items()}}


def _manifest(chunks: dict[str, int], state: str = "done") -> Manifest:
    return Manifest.from_json(_manifest_json(chunks, state))


def test_part_written_atomically_with_metadata(tmp_path):
    s = st.Store(tmp_path, "exp")
    path = s.write_part("runs", "000-00000", st.with_metadata(_runs_table([0, 1]), {"x": 1}))
    assert path.name == "000-00000.parquet"
    assert not list(path.parent.glob("*.tmp")) and not list(path.parent.glob(".*"))
    meta = st.part_metadata(path)
    assert meta == {"schema_version": st.SCHEMA_VERSION, "x": 1}


def test_load_sorts_parts_and_reads_older_parts_with_fewer_columns(tmp_path):
    s = st.Store(tmp_path, "exp")
    s.write_part("runs", "000-00001", st.with_metadata(
        _runs_table([2, 3], {"controller.gain": [0.1, 0.2]}), {"chunk": "000-00001"}))
    s.write_part("runs", "000-00000",  # an older part: no swept column
                 st.with_metadata(_runs_table([0, 1]), {"chunk": "000-00000"}))
    s.write_manifest(_manifest({"000-00000": 2, "000-00001": 2}))
    runs, traces = st.load("exp", results=tmp_path)
    assert list(runs["episode_index"]) == [0, 1, 2, 3]
    assert runs["controller.gain"].isna().tolist() == [True, True, False, False]
    assert list(traces.columns) == st.traces_schema().names and traces.empty


def test_load_unknown_experiment_is_a_clean_error(tmp_path):
    with pytest.raises(VsexpError, match="no experiment 'nope'"):
        st.load("nope", results=tmp_path)


@pytest.mark.parametrize("name", ["../x", "a/b", "", ".", ".hidden"])
def test_experiment_names_must_be_one_path_component(tmp_path, name):
    with pytest.raises(VsexpError, match="invalid experiment name"):
        st.Store(tmp_path, name)


def test_swept_types_are_decided_over_the_whole_table():
    df = pd.DataFrame({"a": [1, 2], "b": [1, 2.5], "c": ["true", 3.0], "d": [[1, 2], [3, 4]],
                       "e": [True, False]})
    types = st.swept_types(df, ["a", "b", "c", "d", "e"])
    assert types == {"a": pa.int64(), "b": pa.float64(), "c": pa.string(), "d": pa.string(),
                     "e": pa.bool_()}
    enc = st.encode_swept(df, types)
    assert list(enc["c"]) == ["true", "3.0"] and json.loads(enc["d"][1]) == [3, 4]


def test_manifest_is_strict_json_and_replaced_atomically(tmp_path):
    s = st.Store(tmp_path, "exp")
    m = _manifest({"000-00000": 1})
    m.extra.update(vmax=float("inf"), n=np.int64(3), t=(1, 2))
    s.write_manifest(m)
    written = json.loads(s.manifest_path.read_text())
    assert {k: written[k] for k in ("vmax", "n", "t")} == {"vmax": "inf", "n": 3, "t": [1, 2]}
    s.manifest_path.write_text("{broken")
    with pytest.raises(VsexpError, match="not a valid manifest"):
        s.read_manifest()


def test_tidy_removes_temporaries_and_unknown_parts(tmp_path):
    s = st.Store(tmp_path, "exp")
    s.write_part("runs", "000-00000", _runs_table([0]))
    s.write_part("runs", "000-00001", _runs_table([1]))
    (s.root / "runs" / ".000-00002.parquet.123.tmp").write_bytes(b"half")
    s.tidy(keep={"000-00000"})
    assert sorted(p.name for p in (s.root / "runs").iterdir()) == ["000-00000.parquet"]


def test_lock_refuses_a_live_holder_and_releases(tmp_path):
    s = st.Store(tmp_path, "exp")
    with s.lock():
        with pytest.raises(VsexpError, match="another run"):
            s.lock().acquire()
        assert s.lock().holder()["pid"] is not None
    assert s.lock().holder() is None
    assert not (s.root / ".lock").exists()


def test_stale_lock_of_a_dead_process_is_taken_over(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    s = st.Store(tmp_path, "exp")
    s.root.mkdir(parents=True)
    (s.root / ".lock").write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname()}))
    with s.lock() as lock:
        assert lock.held


def test_lock_of_another_host_is_not_judged_stale(tmp_path):
    s = st.Store(tmp_path, "exp")
    s.root.mkdir(parents=True)
    (s.root / ".lock").write_text(json.dumps({"pid": 1, "host": "elsewhere.invalid"}))
    with pytest.raises(VsexpError, match=r"elsewhere\.invalid"):
        s.lock().acquire()
