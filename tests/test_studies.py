"""The exercise studies (experiments/exercises/): every file loads, states its answer as claimed
expectations, and runs through the real CLI on a small `--limit` subset; where a study's answer
holds on that subset too, its expectations must hold there (`make studies` runs them whole)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from click.testing import CliRunner
from runner_helpers import ROOT

from vsexp.cli import main
from vsexp.config import expect
from vsexp.config.spec import load_experiment
from vsexp.store import store

STUDIES = sorted((ROOT / "experiments" / "exercises").glob("*.toml"))
LIMIT = 12
# files another part of the project owns: they must load and carry expectations, and will take
# claims when their owners add them
NOT_YET_CLAIMED: set[str] = set()
# studies whose answer is structural, so it holds on the small subset as on the whole sweep:
# every start ends at the same compromise (4f, 4g), the
# gain's stable range and the diagonal gains (4a), the velocity limit (4b) and the ellipse (9a)
# (the Gans et al. studies, five laws on four tasks, are not whole at this size)
HOLD_ON_SUBSET = {"ex4a_ibvs_gain", "ex4b_ibvs_vmax", "ex4f_rectangle", "ex4g_unreachable",
                  "ex9a_ellipse",
                  # the camera-model analyses whose every row shows the answer (a flow field's
                  # claims are over whole fields: a --limit subset holds a few of its points)
                  "ex2_flow_ambiguity", "ex3_nullspace", "ex6_pinv_identity",
                  # the block diagram's episodes are the engine's on any subset (1b)
                  "ex1b_block_diagram",
                  # every start of the fixed camera's laws ends alike (7a, 7c)
                  "ex7a_eye_to_hand_pbvs", "ex7c_eye_to_hand_ibvs"}
# camera-model analyses (`vsexp.analysis`): --limit computes that many rows of their table
ANALYSES = {"ex2_flow_ambiguity", "ex2a_flow_focal", "ex2b_flow_composite", "ex3_nullspace",
            "ex6_pinv_identity"}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, tuple[int, str, Path]]:
    """Every study run once through the CLI on its `--limit` subset: exit code, output, results."""
    out = tmp_path_factory.mktemp("studies")
    done = {}
    for path in STUDIES:
        r = CliRunner().invoke(main, ["run", str(path), "--results", str(out), "--limit",
                                      str(LIMIT), "--quiet"])
        done[path.stem] = (r.exit_code, r.output, out)
    return done


def test_the_studies_exist() -> None:
    names = {p.stem for p in STUDIES}
    for need in ("ex1a_pbvs_params", "ex4h_ibvs_vs_pbvs_calibration", "ex4a_ibvs_gain",
                 "ex4b_ibvs_vmax", "ex4c_ibvs_noise", "ex4d_ibvs_domain", "ex4f_rectangle",
                 "ex4g_unreachable", "ex4i_second_order", "ex8_lines", "ex9a_ellipse",
                 "gans2003_ideal", "ex2a_flow_focal", "ex2b_flow_composite",
                 "ex2_flow_ambiguity", "ex3_nullspace", "ex6_pinv_identity",
                 "ex7a_eye_to_hand_pbvs", "ex7b_eye_to_hand_pbvs_calibration",
                 "ex7c_eye_to_hand_ibvs", "ex7d_eye_to_hand_ibvs_calibration"):
        assert need in names, need
    assert names >= HOLD_ON_SUBSET


@pytest.mark.parametrize("path", STUDIES, ids=[p.stem for p in STUDIES])
def test_each_study_loads_with_claimed_expectations(path: Path) -> None:
    exp = load_experiment(path)
    assert exp.name == path.stem
    assert len(exp.expect) > 0, "a study encodes its answer in [expect]"
    assert exp.description.strip()
    if path.stem in NOT_YET_CLAIMED:
        return
    unclaimed = [c.name for c in exp.expect.checks if not c.claim] + \
        [c.metric for c in exp.expect.compares if not c.claim]
    assert not unclaimed, f"expectations without a claim: {unclaimed}"
    if path.stem.startswith("ex"):  # the exercise is cited by number in the description
        number = path.stem.split("_")[0].removeprefix("ex")
        assert f"Exercise {number}" in exp.description


def test_a_stated_episode_count_is_the_sweeps_size() -> None:
    """A description that sizes its sweep ("2808 episodes") says what the sweep runs."""
    stated = 0
    for path in STUDIES:
        exp = load_experiment(path)
        for n in re.findall(r"\b(\d+) episodes\b", exp.description):
            assert int(n) == len(exp.sweep), f"{path.stem}: {n} episodes stated, " \
                f"{len(exp.sweep)} swept"
            stated += 1
    assert stated >= 2  # ex4d and ex10 size their sweeps


def test_each_study_runs_through_the_cli(runs) -> None:
    for name, (code, output, results) in runs.items():
        assert code in (0, 1), f"{name}: exit {code}\n{output}"
        # exit 1 means an expectation failed on the subset, and then the output says which
        assert (code == 1) == ("FAIL" in output), f"{name}: exit {code}\n{output}"
        manifest = json.loads((results / name / "manifest.json").read_text())
        rows = min(LIMIT, manifest["total_episodes"])  # a study smaller than the limit runs whole
        if name in ANALYSES:
            assert manifest["analysis"] and manifest["state"] == "complete", manifest
            assert f"{rows} configurations computed, 0 already stored" in output, output
            stored = store.Store(results, name).load_runs()
            assert len(stored) == rows and stored["episode_index"].is_unique, stored
        else:
            episodes = f"{rows} episode" + ("s" if rows != 1 else "")
            assert f"{episodes} run, 0 already stored, 0 chunks failed" in output, output
        assert "expectations hold" in output, f"{name}: no expectations checked\n{output}"
        claims = [c["claim"] for c in manifest["resolved"]["expect"]["checks"]]
        assert name in NOT_YET_CLAIMED or all(claims), f"{name}: the manifest lost a claim"


@pytest.mark.parametrize("name", sorted(HOLD_ON_SUBSET))
def test_the_answer_holds_on_the_subset(runs, name: str) -> None:
    code, output, _ = runs[name]
    assert code == 0 and "FAIL" not in output, output


def test_each_study_answers_in_sentences_from_its_stored_numbers(runs) -> None:
    """What the page states: one sentence per expectation, its claim and its verdict."""
    for path in STUDIES:
        exp = load_experiment(path)
        stored = store.Store(runs[path.stem][2], path.stem).load_runs()
        said = expect.sentences(expect.check(exp.expect, stored))
        assert len(said) == len(exp.expect), path.stem
        claims = [c.claim for c in (*exp.expect.checks, *exp.expect.compares)]
        for sentence, claim in zip(said, claims, strict=True):
            assert re.search(r" — (holds|holds in all \d+|does not hold)\.$", sentence) or \
                re.search(r" — does not hold (at|in \d+ of|in any of) ", sentence), sentence
            assert not claim or sentence.startswith(claim[0].upper() + claim[1:] + ": ")
