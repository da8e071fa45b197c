"""The typed manifest (`store.manifest`): a manifest written before versions existed (version 1,
as the runner wrote it until then: `tests/manifests/v1_smoke_ibvs_depth.json`, from a run of
`experiments/smoke/ibvs_depth.toml`) reads into typed records, and reading and writing a
manifest gives back the same document, with its version."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vsexp.common.errors import VsexpError
from vsexp.store import store as st
from vsexp.store.manifest import (
    MANIFEST_VERSION,
    ChunkRecord,
    ChunkState,
    Layout,
    Manifest,
    RunState,
)

V1 = Path(__file__).parent / "manifests" / "v1_smoke_ibvs_depth.json"


def _stored(tmp_path: Path, document: dict) -> st.Store:
    s = st.Store(tmp_path, "smoke_ibvs_depth")
    s.root.mkdir(parents=True)
    s.manifest_path.write_text(json.dumps(document, indent=2))
    return s


def test_a_version_1_manifest_reads_into_typed_records(tmp_path):
    document = json.loads(V1.read_text())
    assert "manifest_version" not in document
    m = _stored(tmp_path, document).read_manifest()
    assert m.manifest_version == 1 and m.state is RunState.COMPLETE and m.complete
    assert m.layout == Layout(chunk_size=256, limit=None) and m.limit is None
    (cid, chunk), = m.chunks.items()
    assert cid == "000-00000" and chunk == ChunkRecord(
        group="633f96f392", episodes=6, first_index=0, last_index=5, state=ChunkState.DONE,
        message=None, traces=False, seconds=0.435, peak_mib=136.2)
    assert m.chunk_states() == [ChunkState.DONE] and m.group_keys == ["controller.depth"]
    assert m.resolved["base"]["controller.gain"] == 0.08 and m.sessions[0]["ran"] == 6
    assert m.experiment_text.startswith('name = "smoke_ibvs_depth"') and m.extra == {}


def test_a_manifest_written_back_is_the_same_document_with_its_version(tmp_path):
    document = json.loads(V1.read_text())
    s = _stored(tmp_path, document)
    m = s.read_manifest()
    s.write_manifest(m)
    written = json.loads(s.manifest_path.read_text())
    assert isinstance(written.pop("journal"), str)  # the token of its journal's lines
    assert written == {"manifest_version": MANIFEST_VERSION, **document}
    assert list(written) == ["manifest_version", *document]  # the order the runner writes
    again = s.read_manifest()
    assert again.manifest_version == MANIFEST_VERSION
    assert again == Manifest(**{**vars(m), "manifest_version": MANIFEST_VERSION})


def test_fields_a_later_version_adds_are_kept(tmp_path):
    document = json.loads(V1.read_text())
    document["chunks"]["000-00000"]["gpu"] = "none"
    document["layout"]["order"] = "sweep"
    document["annotations"] = {"by": "a later vsexp"}
    s = _stored(tmp_path, {**document, "manifest_version": MANIFEST_VERSION})
    m = s.read_manifest()
    assert m.extra == {"annotations": {"by": "a later vsexp"}}
    assert m.chunks["000-00000"].extra == {"gpu": "none"} and m.layout.extra == {"order": "sweep"}
    s.write_manifest(m)
    written = json.loads(s.manifest_path.read_text())
    assert written.pop("journal") == m.journal
    assert written == {**document, "manifest_version": MANIFEST_VERSION}


@pytest.mark.parametrize("change, what", [
    ({"manifest_version": MANIFEST_VERSION + 1}, "written by a newer vsexp"),
    ({"manifest_version": 0}, "manifest_version: expected a positive integer"),
    ({"state": "finished"}, "state: expected one of running, complete, partial, failed, "
                            "interrupted, got 'finished'"),
    ({"chunks": {"000-00000": {"state": "half", "episodes": 6}}},
     "chunks.000-00000.state: expected one of pending, done, error, got 'half'"),
])
def test_a_manifest_of_an_unknown_version_or_state_is_one_clear_error(tmp_path, change, what):
    s = _stored(tmp_path, {**json.loads(V1.read_text()), **change})
    with pytest.raises(VsexpError, match="not a valid manifest") as e:
        s.read_manifest()
    assert what in str(e.value) and str(s.manifest_path) in str(e.value)


def test_a_version_1_store_resumes_with_nothing_to_do(tmp_path):
    """A store written by the version-1 code (its manifest as it was) is resumed as stored: the
    runner reads its chunks' states and layout from the typed manifest."""
    from vsexp.config.spec import load_experiment
    from vsexp.run import runner

    path = Path(__file__).parents[1] / "experiments" / "smoke" / "ibvs_depth.toml"
    exp = load_experiment(path)
    assert runner.run(exp, tmp_path).ok  # small: runs in this process
    s = st.Store(tmp_path, exp.name)
    document = json.loads(s.manifest_path.read_text())
    del document["manifest_version"]  # as version 1 wrote it
    s.manifest_path.write_text(json.dumps(document, indent=2))
    plan = runner.make_plan(exp, tmp_path)
    assert plan.conflict is None and plan.stored == set(document["chunks"])
    assert runner.describe(plan).startswith("nothing to do")
