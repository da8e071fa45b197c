"""The one [expect] parser (`config.expect`): the form an experiment file writes and the form a
manifest records (`Expect.resolved`) are read by the same record readers, and each form still
refuses what it refused when each had a parser of its own, with the same message."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest

from vsexp.common.errors import SpecError, VsexpError
from vsexp.config.expect import from_resolved
from vsexp.config.spec import load_experiment

HEAD = """name = "e"
[sweep.grid]
"controller.gain" = [0.05, 0.1]
"""


def _load(tmp_path: Path, expect: str):
    path = tmp_path / "e.toml"
    path.write_text(HEAD + expect)
    return load_experiment(path)


WRITTEN = {  # an [expect] as written -> the message's key and text
    '[expect]\nmedian_steps = { maxx = 1 }\n':
        "expect.median_steps.maxx: unknown field",
    '[expect]\nmedian_steps = { min = 9, max = 1 }\n':
        "expect.median_steps: min 9 > max 1; expected min <= max",
    '[expect]\nmedian_steps = { by = "controller.gain" }\n':
        "expect.median_steps: no bound; expected min and/or max",
    '[expect]\nmedian_steps = { max = "lots" }\n':
        "expect.median_steps.max: got 'lots'; expected a number",
    '[expect]\nmedian_steps = []\n':
        "expect.median_steps: empty list; expected a bound",
    '[expect]\nmedian_steps = 3\n':
        "expect.median_steps: got 3; expected a table such as {min = 0.9}",
    '[expect]\nmedian_steps = { max = 1, by = "noise.sigma" }\n':
        "expect.median_steps.by: by = 'noise.sigma' is not a swept key",
    '[expect]\nmedian_steps = { max = 1, by = 3 }\n':
        "expect.median_steps.by: got 3; expected a swept key or a list of them",
    '[expect]\nmedian_steps = { max = 1, status = "won" }\n':
        "expect.median_steps.status: status = 'won'",
    '[expect]\nmedian_steps = { max = 1, claim = "at most 1 step" }\n':
        "expect.median_steps.claim: holds the number '1'",
    '[expect]\nmedian_steps = { max = 1, where = { "controller.gain" = 0.3 } }\n':
        "expect.median_steps.where.controller.gain: value 0.3 is not among the swept values",
    '[expect]\n"fraction.retreat" = { max = 1 }\n':
        "expect.fraction.retreat.above: missing",
    '[expect]\nmedian_steps = { max = 1, above = 2 }\n':
        "expect.median_steps.above: only a fraction metric takes a threshold",
    '[expect]\ncompare = 3\n':
        "expect.compare: expected [[expect.compare]] tables",
    '[[expect.compare]]\nmetric = "median_steps"\nincreasing = [0.05, 0.1]\n':
        "expect.compare[0].by: missing",
    '[[expect.compare]]\nby = "controller.gain"\nmetric = "median_stepz"\n'
    'increasing = [0.05, 0.1]\n': "expect.compare[0].metric: unknown metric",
    '[[expect.compare]]\nby = "controller.gain"\nmetric = "median_steps"\nsize = 1\n':
        "expect.compare[0].size: unknown field",
    '[[expect.compare]]\nby = "controller.gain"\nmetric = "median_steps"\n'
    'increasing = [0.05, 0.1]\ndecreasing = [0.1, 0.05]\n':
        "expect.compare[0]: expected exactly one of increasing = [...] or decreasing = [...]",
    '[[expect.compare]]\nby = "controller.gain"\nmetric = "median_steps"\nincreasing = [0.05]\n':
        "expect.compare[0].increasing: got [0.05]; expected a list of at least two values of "
        "controller.gain",
}


@pytest.mark.parametrize("expect", list(WRITTEN), ids=list(WRITTEN.values()))
def test_the_written_form_refuses_as_it_did(tmp_path, expect):
    with pytest.raises(SpecError) as e:
        _load(tmp_path, expect)
    assert WRITTEN[expect] in str(e.value)


def _stored(tmp_path: Path) -> dict:
    exp = _load(tmp_path, '[expect]\nmedian_steps = { max = 100, by = "controller.gain" }\n'
                '"fraction.retreat" = { above = 0.1, max = 0.5 }\n'
                '[[expect.compare]]\nby = "controller.gain"\nmetric = "median_steps"\n'
                'decreasing = [0.05, 0.1]\n')
    return exp.expect.resolved()


def _set(path: tuple, value):
    def change(d):
        d = copy.deepcopy(d)
        *head, last = path
        target = d
        for k in head:
            target = target[k]
        if value is KeyError:
            del target[last]
        else:
            target[last] = value
        return d
    return change


STORED = {  # a change to a recorded [expect] -> the message's key and text
    "not an object": (lambda d: 5, "expect: got 5; expected an object"),
    "no compare": (_set(("compare",), KeyError), "expect: missing key 'compare'"),
    "checks not a list": (_set(("checks",), {}), "expect: expected lists 'checks' and "
                                                 "'compare'"),
    "check without claim": (_set(("checks", 0, "claim"), KeyError),
                            "expect.checks[0]: missing key 'claim'"),
    "check name": (_set(("checks", 0, "name"), "median_stepz"),
                   "expect.checks[0].name: unknown metric"),
    "check by": (_set(("checks", 0, "by"), "controller.gain"),
                 "expect.checks[0].by: got 'controller.gain'; expected a list of strings"),
    "no bound": (_set(("checks", 0, "max"), None),
                 "expect.checks[0]: no bound; expected min and/or max"),
    "bound": (_set(("checks", 0, "max"), "lots"),
              "expect.checks[0].max: got 'lots'; expected a number or null"),
    "status": (_set(("checks", 0, "status"), "won"),
               "expect.checks[0].status: got 'won'; expected one of converged"),
    "claim": (_set(("checks", 0, "claim"), 3), "expect.checks[0].claim: got 3; expected a "
                                               "string"),
    "where": (_set(("checks", 0, "where"), {"controller.gain": []}),
              "expect.checks[0].where: got {'controller.gain': []}; expected an object of "
              "non-empty lists"),
    "above": (_set(("checks", 1, "above"), "x"),
              "expect.checks[1].above: got 'x'; expected a number or null"),
    "compare without values": (_set(("compare", 0, "values"), KeyError),
                               "expect.compare[0]: missing key 'values'"),
    "compare values": (_set(("compare", 0, "values"), [0.05]),
                       "expect.compare[0].values: got [0.05]; expected a list of at least two "
                       "values"),
    "compare direction": (_set(("compare", 0, "increasing"), "yes"),
                          "expect.compare[0].increasing: got 'yes'; expected true or false"),
    "compare metric": (_set(("compare", 0, "metric"), 3),
                       "expect.compare[0].metric: got 3; expected a string"),
    "compare by": (_set(("compare", 0, "by"), ["controller.gain"]),
                   "expect.compare[0].by: got ['controller.gain']; expected a string"),
}


@pytest.mark.parametrize("case", list(STORED))
def test_the_recorded_form_refuses_as_it_did(tmp_path, case):
    change, message = STORED[case]
    with pytest.raises(VsexpError) as e:
        from_resolved(change(_stored(tmp_path)), "M")
    text = str(e.value)
    assert text.startswith("M: not a valid manifest (") and message in text, text
    assert text.endswith("; run the experiment again with --force to recompute it")


def test_both_forms_read_into_the_same_expect(tmp_path):
    exp = _load(tmp_path, '[expect]\nmedian_steps = { max = 100, by = "controller.gain" }\n'
                '"fraction.retreat" = { above = 0.1, max = 0.5, status = "converged" }\n'
                'converged_fraction = [{ min = 0.9, where = { "controller.gain" = 0.05 } }, '
                '{ max = 1, claim = "never more than all" }]\n'
                '[[expect.compare]]\nby = "controller.gain"\nmetric = "median_steps"\n'
                'decreasing = [0.05, 0.1]\n')
    assert len(exp.expect) == 5
    assert from_resolved(exp.expect.resolved(), "M") == exp.expect
