"""The manifest's journal (`Store.record_chunk`, `chunks.jsonl`): a run records each chunk by
appending one line instead of rewriting the whole manifest, so what a chunk costs the store
does not grow with the chunks already recorded; readers apply the lines of the manifest's own
token, skip a torn last line (a kill mid-append), and a manifest without a journal (version 2
and older) reads as written."""

from __future__ import annotations

import json
import os

import pytest
from runner_helpers import write_sweep

from vsexp.common.errors import VsexpError
from vsexp.config.spec import load_experiment
from vsexp.run import runner
from vsexp.run.progress import Progress
from vsexp.store import store as st
from vsexp.store.manifest import ChunkRecord, ChunkState, Layout, Manifest, RunState


class _Watch(Progress):
    """After each chunk is recorded: the bytes the store wrote for it, from the files on disk
    (a manifest replaced counts whole, the journal by what it grew)."""

    def __init__(self, store: st.Store) -> None:
        super().__init__(quiet=True)
        self.store, self.per_chunk, self.replaced = store, [], 0
        self.last: tuple[int, int] | None = None

    def _state(self) -> tuple[int, int]:
        journal = self.store.journal_path
        return (os.stat(self.store.manifest_path).st_ino,
                journal.stat().st_size if journal.exists() else 0)

    def start(self, *a, **kw) -> None:
        super().start(*a, **kw)
        self.last = self._state()  # the manifest the run starts with: written whole

    def advance(self, n: int) -> None:
        super().advance(n)
        (ino, size), (ino0, size0) = self._state(), self.last
        written = size - size0
        if ino != ino0:
            self.replaced += 1
            written += self.store.manifest_path.stat().st_size
        self.per_chunk.append(written)
        self.last = (ino, size)


def _run_watched(tmp_path, chunk_size: int) -> _Watch:
    exp = load_experiment(write_sweep(tmp_path, name="t_journal", niter=5, repeats=6))
    watch = _Watch(st.Store(tmp_path / "results", exp.name))
    res = runner.run(exp, tmp_path / "results", chunk_size=chunk_size, workers=None,
                     progress=watch)  # small: in this process, as a worker runs a chunk
    assert res.ok and res.ran == 24
    return watch


def test_a_chunk_costs_the_store_the_same_bytes_however_many_are_recorded(tmp_path):
    watch = _run_watched(tmp_path, chunk_size=1)
    sizes = watch.per_chunk
    assert len(sizes) == 24 and watch.replaced == 0  # the manifest is never rewritten per chunk
    # one line each: the same length but for the digits of the seconds and the counts
    assert max(sizes) - min(sizes) < 24 and max(sizes) < 400, sizes
    # the last chunk costs what the first did, though the manifest then records 23 more
    assert sizes[-1] <= sizes[0] + 8, sizes
    m = json.loads(watch.store.manifest_path.read_text())  # written whole when the run ends
    assert m["state"] == "complete" and all(c["state"] == "done" for c in m["chunks"].values())
    assert m["sessions"][-1]["ran"] == 24 and not watch.store.journal_path.exists()


def _manifest(chunks: int = 3) -> Manifest:
    return Manifest(name="t_j", spec_hash="h", state=RunState.RUNNING, episodes=chunks,
                    layout=Layout(1), sessions=[{"ran": 0, "failed": 0}],
                    chunks={f"000-{i:05d}": ChunkRecord(None, 1, i, i, ChunkState.PENDING)
                            for i in range(chunks)})


def _done(m: Manifest, cid: str, ran: int) -> None:
    m.chunks[cid].state, m.chunks[cid].seconds = ChunkState.DONE, 0.5
    m.sessions[-1]["ran"] = ran


def test_readers_apply_the_journal_skip_a_torn_line_and_other_tokens(tmp_path):
    s = st.Store(tmp_path, "t_j")
    m = _manifest()
    s.write_manifest(m)
    _done(m, "000-00000", 1)
    s.record_chunk(m, "000-00000")
    seen = s.read_manifest()
    assert seen.chunks["000-00000"].state is ChunkState.DONE
    assert seen.chunks["000-00000"].seconds == 0.5 and seen.sessions[-1]["ran"] == 1
    assert seen.chunks["000-00001"].state is ChunkState.PENDING and seen.state is RunState.RUNNING

    _done(m, "000-00001", 2)
    s.record_chunk(m, "000-00001")
    whole = s.journal_path.read_bytes()
    s.journal_path.write_bytes(whole[:-7])  # a kill mid-append: the last line torn
    seen = s.read_manifest()
    assert seen.chunks["000-00000"].state is ChunkState.DONE
    assert seen.chunks["000-00001"].state is ChunkState.PENDING  # computed again on resume
    assert seen.sessions[-1]["ran"] == 1

    # another manifest's lines (a kill after the manifest was rewritten, before the journal
    # was removed) are not applied; nor to a manifest that has no journal (version 2)
    s.journal_path.write_bytes(whole)
    line = json.loads(whole.splitlines()[0])
    s.journal_path.write_bytes(json.dumps({**line, "journal": "another"}).encode() + b"\n")
    assert s.read_manifest().chunks["000-00000"].state is ChunkState.PENDING
    old = {k: v for k, v in json.loads(s.manifest_path.read_text()).items() if k != "journal"}
    s.manifest_path.write_text(json.dumps({**old, "manifest_version": 2}, indent=2))
    s.journal_path.write_bytes(whole)
    seen = s.read_manifest()
    assert seen.manifest_version == 2 and seen.journal is None
    assert seen.chunks["000-00000"].state is ChunkState.PENDING


def test_writing_the_manifest_whole_takes_in_the_journal_and_removes_it(tmp_path):
    s = st.Store(tmp_path, "t_j")
    m = _manifest()
    s.write_manifest(m)
    first = m.journal
    _done(m, "000-00002", 1)
    s.record_chunk(m, "000-00002")
    s.write_manifest(m)
    assert not s.journal_path.exists() and m.journal != first
    on_disk = json.loads(s.manifest_path.read_text())
    assert on_disk["chunks"]["000-00002"]["state"] == "done" and on_disk["journal"] == m.journal
    s.record_chunk(m, "000-00002")
    s.clear()  # --force: the journal goes with the manifest
    assert not s.journal_path.exists() and not s.manifest_path.exists()


def test_a_journal_that_is_a_link_or_not_a_file_is_refused(tmp_path):
    s = st.Store(tmp_path, "t_j")
    m = _manifest()
    s.write_manifest(m)
    outside = tmp_path / "elsewhere.jsonl"
    outside.write_text("")
    s.journal_path.symlink_to(outside)
    with pytest.raises(VsexpError, match="symbolic link"):
        s.read_manifest()
    with pytest.raises(VsexpError, match="symbolic link"):
        s.record_chunk(m, "000-00000")
    assert outside.read_text() == ""
    s.journal_path.unlink()
    os.mkfifo(s.journal_path)
    with pytest.raises(VsexpError, match=r"journal chunks\.jsonl is not a regular file"):
        s.read_manifest()
    with pytest.raises(VsexpError, match="could not be written"):
        s.record_chunk(m, "000-00000")


@pytest.mark.parametrize("history", ["none", "4"])
def test_parts_a_worker_stores_are_the_parts_the_parent_writes(tmp_path, history):
    """`vsexp run -w 2`: each worker stores a summary-only chunk's runs part itself and the
    parent records it (a chunk with a history comes back to the parent, which writes both
    parts); the parts hold the bytes the parent writes from the tables a worker returns (as for
    Dask), and the manifest records whether each chunk has traces."""
    from click.testing import CliRunner

    from vsexp.cli import main
    from vsexp.run.runner.execute import _Tasks
    from vsexp.run.runner.record import _part_meta
    from vsexp.run.runner.worker import execute_chunk, store_parts

    path = write_sweep(tmp_path, name="t_parts", niter=12, repeats=3)
    path.write_text(path.read_text().replace("history = 4", f"history = {history}"
                                             if history != "none" else 'history = "none"'))
    results = tmp_path / "cli"
    r = CliRunner().invoke(main, ["run", str(path), "--results", str(results), "-w", "2", "-q",
                                  "--chunk-size", "2"])
    assert r.exit_code == 0 and "12 episodes run" in r.output, r.output
    store = st.Store(results, "t_parts")
    m = store.read_manifest()
    assert m.sessions[-1]["workers"] == 2 and m.sessions[-1]["ran"] == 12
    assert all(c.state is ChunkState.DONE and c.traces is (history != "none")
               for c in m.chunks.values())
    assert not store.journal_path.exists()

    exp = load_experiment(path)
    plan = runner.make_plan(exp, tmp_path / "parent", chunk_size=2)
    tasks = _Tasks(plan, plan.todo())  # as the Dask executor sends them: tables come back
    assert {c.id for c in plan.todo()} == set(m.chunks)
    first = plan.todo()[0].id  # as a local worker is sent it: it stores a summary-only chunk
    out = execute_chunk(_Tasks(plan, plan.todo(), stores=True).get(first))
    assert out.stored is (history == "none") and (out.runs is None) is out.stored
    assert plan.store.part_path("runs", first).exists() is out.stored
    for chunk in plan.todo():
        out = execute_chunk(tasks.get(chunk.id))
        assert out.error is None and not out.stored
        assert out.steps == sum(out.runs["steps"].to_pylist()) > 0
        assert (out.traces is not None) is (history != "none")
        store_parts(plan.store, chunk.id, out.runs, out.traces, _part_meta(plan, chunk.id))
        for kind in st.KINDS[:1 if history == "none" else 2]:
            mine = plan.store.part_path(kind, chunk.id).read_bytes()
            assert mine == store.part_path(kind, chunk.id).read_bytes(), (kind, chunk.id)


def test_a_part_its_worker_cannot_store_stops_the_run_and_records_nothing_of_it(tmp_path):
    """As when the parent cannot write a part (a full disk): the run stops with the store's one
    line, the manifest says failed, and the chunk is not recorded, so a resume computes it."""
    path = write_sweep(tmp_path, name="t_stop", niter=5, repeats=1)
    path.write_text(path.read_text().replace("history = 4", 'history = "none"'))
    exp = load_experiment(path)
    folder = tmp_path / "results" / "t_stop"
    folder.mkdir(parents=True)
    (folder / "runs").write_text("in the way")  # its parts' folder cannot be made
    with pytest.raises(VsexpError, match=r"runs: cannot create the folder"):
        runner.run(exp, tmp_path / "results", workers=None)  # small: in this process
    m = st.Store(tmp_path / "results", "t_stop").read_manifest()
    assert m.state is RunState.FAILED and "cannot create the folder" in m.message
    assert all(c.state is ChunkState.PENDING for c in m.chunks.values())
    (folder / "runs").unlink()
    res = runner.run(exp, tmp_path / "results", workers=None)
    assert res.ok and res.ran == 4 and res.skipped == 0
