"""Loading experiments: layout, defaults, overrides, hashing, and the malformed-input corpus."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import vsexp
from vsexp.common.errors import SpecError, VsexpError
from vsexp.config.params import PARAMS
from vsexp.config.poses import parse_pose
from vsexp.config.spec import load_experiment
from vsexp.config.sweep import expand

MALFORMED = Path(__file__).parent / "malformed"


def write(tmp_path: Path, text: str, name: str = "exp.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# --------------------------------------------------------------------------- the corpus


def _case(path: Path) -> tuple[list[str], str]:
    """Overrides (`# set:` lines) and the expected message fragment (`# error:` line)."""
    sets, error = [], None
    for line in path.read_bytes().decode("latin-1").splitlines():
        if line.startswith("# set:"):
            sets.append(line.removeprefix("# set:").strip())
        elif line.startswith("# error:"):
            error = line.removeprefix("# error:").strip()
    assert error, f"{path.name} has no '# error:' line"
    return sets, error


CASES = sorted(MALFORMED.glob("*.toml"))


def test_corpus_is_large_enough() -> None:
    assert len(CASES) >= 25
    assert sum(bool(_case(p)[0]) for p in CASES) >= 10  # override cases among them


@pytest.mark.parametrize("path", CASES, ids=[p.stem for p in CASES])
def test_malformed(path: Path, tmp_path: Path) -> None:
    marker = Path("/tmp/vsexp_pwned")
    marker.unlink(missing_ok=True)
    sets, fragment = _case(path)
    with pytest.raises(SpecError) as info:
        load_experiment(path, sets)
    e = info.value
    text = str(e)
    assert isinstance(e, VsexpError)
    assert "\n" not in text
    assert fragment in text, f"\nexpected: {fragment}\n     got: {text}"
    # one message naming its origin: the file, or --set for a bad override
    assert e.file in (str(path), "--set")
    assert text.startswith(f"{e.file}: ")
    if e.key is not None:
        assert text.startswith(f"{e.file}: {e.key}: ")
    assert not marker.exists()


# --------------------------------------------------------------------------- good files


def test_minimal_file_fills_defaults(tmp_path: Path) -> None:
    exp = load_experiment(write(tmp_path, "", "my-run.toml"))
    assert exp.name == "my-run"
    assert exp.seed == 0 and exp.description == ""
    assert set(exp.base) == set(PARAMS)
    assert exp.base == {k: p.default for k, p in PARAMS.items()}
    assert len(exp.sweep) == 1 and len(exp.expect) == 0
    assert exp.text == ""


def test_layout_and_values(tmp_path: Path) -> None:
    text = """
name = "chapter-ibvs"
description = "Fig 15.9"
seed = 42
[camera]
f = 0.008
width = 1024
[controller]
gain = [0.1, 0.1, 0.1, 0, 0, 0.2]
depth = true
niter = 300
[initial]
pose = "SE3(1,1,-3)*SE3.Rz(0.6)"
[target]
pose = { t = [0, 0, 0] }
"""
    path = write(tmp_path, text)
    exp = load_experiment(path)
    assert (exp.name, exp.description, exp.seed) == ("chapter-ibvs", "Fig 15.9", 42)
    assert exp.path == path and exp.text == text
    assert exp.base["controller.gain"] == [0.1, 0.1, 0.1, 0.0, 0.0, 0.2]
    assert exp.base["controller.depth"] == "true"  # TOML boolean accepted as the word
    assert exp.base["controller.niter"] == 300
    assert exp.base["initial.pose"] == "SE3(1,1,-3)*SE3.Rz(0.6)"  # kept as written
    assert exp.base["target.pose"] == {"t": [0, 0, 0]}
    assert isinstance(exp.base["camera.f"], float)


def test_nested_and_quoted_keys_are_one(tmp_path: Path) -> None:
    a = load_experiment(write(tmp_path, '[controller]\ngain = 0.1\n[noise]\nsigma = 1', "a.toml"))
    b = load_experiment(write(tmp_path, '"controller.gain" = 0.1\nnoise.sigma = 1', "b.toml"))
    c = load_experiment(write(tmp_path, '[controller]\n"gain" = 0.1\n[noise]\n"sigma" = 1',
                              "c.toml"))
    assert a.base == b.base == c.base
    assert a.spec_hash == b.spec_hash == c.spec_hash


def test_overrides(tmp_path: Path) -> None:
    path = write(tmp_path, "[controller]\ngain = 0.1\n[sweep.grid]\n\"noise.sigma\" = [0, 1]\n")
    exp = load_experiment(path, [
        "controller.gain=0.2",
        "initial.pose=SE3(0,0,-2)*SE3.Rz(1)",         # bare string: not valid TOML
        'controller.depth="estimate"',
        "seed=9",
        "name=renamed",
        "sweep.repeats=2",
        "sweep.grid.controller.niter=[100, 200]",
        "sweep.zip.controller.eterm={ linspace = [0.1, 0.3, 3] }",
        "sweep.zip.controller.depth0=[1, 2, 3]",
        "expect.converged_fraction={min = 0.5}",
        "expect.median_steps.max=150",
        "expect.median_steps.by=noise.sigma",
    ])
    assert exp.base["controller.gain"] == 0.2
    assert exp.base["initial.pose"] == "SE3(0,0,-2)*SE3.Rz(1)"
    assert exp.base["controller.depth"] == "estimate"
    assert (exp.seed, exp.name) == (9, "renamed")
    assert exp.sweep.repeats == 2
    assert exp.sweep.grid == {"noise.sigma": [0.0, 1.0], "controller.niter": [100, 200]}
    assert exp.sweep.zip["controller.depth0"] == [1.0, 2.0, 3.0]
    assert len(exp.sweep) == 2 * 2 * 3 * 2
    checks = {c.name: c for c in exp.expect.checks}
    assert checks["converged_fraction"].min == 0.5
    assert checks["median_steps"].max == 150 and checks["median_steps"].by == ("noise.sigma",)
    assert exp.overrides[0] == "controller.gain=0.2"


def test_override_creates_a_sweep(tmp_path: Path) -> None:
    exp = load_experiment(write(tmp_path, ""), ["sweep.controller.gain=[0.1, 0.2, 0.4]"])
    assert exp.sweep.grid == {"controller.gain": [0.1, 0.2, 0.4]}
    assert len(expand(exp)) == 3


def test_override_errors_blame_set(tmp_path: Path) -> None:
    path = write(tmp_path, "[camera]\nf = 0.008\n")
    with pytest.raises(SpecError) as info:
        load_experiment(path, ["camera.f=0"])
    assert (info.value.file, info.value.key) == ("--set", "camera.f")
    with pytest.raises(SpecError) as info:  # the same mistake in the file blames the file
        load_experiment(write(tmp_path, "[camera]\nf = 0\n"))
    assert info.value.file == str(path)


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(SpecError, match="no such experiment file"):
        load_experiment(tmp_path / "absent.toml")
    with pytest.raises(SpecError, match="is a directory"):
        load_experiment(tmp_path)


def test_hash_tracks_results_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    base = 'name = "h"\n[initial]\npose = "SE3(1,1,-3)*SE3.Rz(0.6)"\n'
    h = load_experiment(write(tmp_path, base)).spec_hash
    assert len(h) == 64 and h == load_experiment(write(tmp_path, base)).spec_hash
    # the same pose written another way: same results, same hash
    other = 'name = "h"\n[initial]\npose = { t = [1, 1, -3], rpy = [0, 0, 0.6] }\n'
    assert load_experiment(write(tmp_path, other)).spec_hash == h
    # description and expectations do not change stored numbers
    edited = 'description = "x"\n' + base + "[expect]\nconverged_fraction = {min = 0.5}\n"
    assert load_experiment(write(tmp_path, edited)).spec_hash == h
    # a value, the master seed, the sweep, the engine version do
    assert load_experiment(write(tmp_path, base), ["controller.gain=0.1"]).spec_hash != h
    assert load_experiment(write(tmp_path, base), ["seed=1"]).spec_hash != h
    assert load_experiment(write(tmp_path, base), ["sweep.repeats=2"]).spec_hash != h
    monkeypatch.setattr(vsexp, "ENGINE_VERSION", "999")
    assert load_experiment(write(tmp_path, base)).spec_hash != h


def test_resolved_is_strict_json(tmp_path: Path) -> None:
    text = """
[sweep.grid]
"initial.pose" = ["SE3(1,1,-3)*SE3.Rz(0.6)", { t = [0, 0, -2] }]
[sweep.random]
count = 3
"noise.sigma" = { uniform = [0, 1] }
[expect]
converged_fraction = { min = 0.9 }
"""
    exp = load_experiment(write(tmp_path, text))
    r = exp.resolved()
    back = json.loads(json.dumps(r, allow_nan=False))
    assert back == r
    assert r["base"]["controller.vmax"] == "inf"
    assert r["base"]["initial.pose"] == "SE3(1,1,-3)*SE3.RPY(0,0,0.6)"
    assert r["sweep"]["grid"]["initial.pose"] == ["SE3(1,1,-3)*SE3.RPY(0,0,0.6)", "SE3(0,0,-2)"]
    assert r["sweep"]["random"]["noise.sigma"] == {"dist": "uniform", "uniform": [0.0, 1.0]}
    assert r["expect"]["checks"][0]["min"] == 0.9


def test_chapter_experiments_load(tmp_path: Path) -> None:
    """The chapter's runs as files: PBVS, IBVS with pstar, the rotation cases, the circle."""
    files = {
        "pbvs.toml": '[controller]\ntype = "pbvs"\nmotion = "delta"\n'
                     '[initial]\npose = "SE3(-2.1, 0, -3)*SE3.Rz(5*pi/4)"\n',
        "ibvs.toml": "[desired]\npstar = [[412, 412], [412, 612], [612, 612], [612, 412]]\n",
        "rot.toml": '[sweep.grid]\n"initial.pose" = ["SE3(0,0,-1)*SE3.Rz(1)", '
                    '"SE3(0,0,-1)*SE3.Rz(pi)"]\n',
        "ellipse.toml": '[controller]\ntype = "ibvs_ellipse"\n[target]\ntype = "circle"\n'
                        'n = 10\npose = "SE3(0,0,3)"\n[initial]\npose = "SE3(0.5, 0.5, 0)"\n',
        "points.toml": '[target]\ntype = "points"\npoints = [[0,0,0], [1,0,0], [0,1,0]]\n',
    }
    # what each resolves to: the keys it sets (as canonical text), every other key at the
    # default, the sweep, the episodes, and poses that parse to the poses written
    default = load_experiment(write(tmp_path, "", "default.toml")).resolved()["base"]
    sets = {
        "pbvs.toml": {"controller.type": "pbvs", "controller.motion": "delta",
                      "initial.pose": "SE3(-2.1,0,-3)*SE3.RPY(0,0,-2.356194490192)"},
        "ibvs.toml": {"desired.pstar": [[412.0, 412.0], [412.0, 612.0], [612.0, 612.0],
                                        [612.0, 412.0]]},
        "rot.toml": {},
        "ellipse.toml": {"controller.type": "ibvs_ellipse", "target.type": "circle",
                         "target.n": 10, "target.pose": "SE3(0,0,3)",
                         "initial.pose": "SE3(0.5,0.5,0)"},
        "points.toml": {"target.type": "points",
                        "target.points": [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]},
    }
    rot = ["SE3(0,0,-1)*SE3.RPY(0,0,1)", "SE3(0,0,-1)*SE3.RPY(0,0,3.14159265359)"]
    written = {"pbvs.toml": "SE3(-2.1, 0, -3)*SE3.Rz(5*pi/4)", "ellipse.toml": "SE3(0.5, 0.5, 0)"}
    for name, text in files.items():
        exp = load_experiment(write(tmp_path, text, name))
        assert exp.name == name.removesuffix(".toml")
        resolved = exp.resolved()
        assert resolved["base"] == {**default, **sets[name]}, name
        grid = {"initial.pose": rot} if name == "rot.toml" else {}
        assert resolved["sweep"] == {"repeats": 1, "grid": grid, "zip": {}, "random": {}}, name
        episodes = expand(exp)
        assert len(episodes) == (2 if name == "rot.toml" else 1), name
        if name in written:
            np.testing.assert_allclose(parse_pose(resolved["base"]["initial.pose"]),
                                       parse_pose(written[name]), atol=1e-11)
    for text, want in zip(rot, ["SE3(0,0,-1)*SE3.Rz(1)", "SE3(0,0,-1)*SE3.Rz(pi)"], strict=True):
        np.testing.assert_allclose(parse_pose(text), parse_pose(want), atol=1e-11)


def test_behind_camera_for_circle_and_points(tmp_path: Path) -> None:
    text = ('[target]\ntype = "circle"\nn = 4\npose = "SE3(0,0,3)"\n[initial]\n'
            'pose = "SE3(0,0,4)"\n')
    with pytest.raises(SpecError, match="behind the camera"):
        load_experiment(write(tmp_path, text))
    text = '[target]\ntype = "points"\npoints = [[0,0,0], [0.1,0,0], [0,0,-5]]\n'
    with pytest.raises(SpecError, match=r"desired.pose: goal point 2 is behind.*Z = -4 m"):
        load_experiment(write(tmp_path, text))
    text += '[desired]\npose = "SE3(0,0,10)"\n'
    with pytest.raises(SpecError, match=r"initial.pose: goal point 2 is behind.*Z = -2 m"):
        load_experiment(write(tmp_path, text))


def test_spec_error_is_picklable() -> None:
    import pickle

    e = pickle.loads(pickle.dumps(SpecError("f.toml", "camera.f", "bad")))
    assert (e.file, e.key, str(e)) == ("f.toml", "camera.f", "f.toml: camera.f: bad")
    assert str(SpecError("f.toml", None, "two\nlines")) == "f.toml: two lines"


def test_sweep_only_validates_every_episode(tmp_path: Path) -> None:
    # three grid poses, the last behind the camera: the error names the episode
    text = '[sweep.grid]\n"initial.pose" = ["SE3(0,0,-3)", "SE3(0,0,-1)", "SE3(0,0,0.5)"]\n'
    with pytest.raises(SpecError) as info:
        load_experiment(write(tmp_path, text))
    assert info.value.key == "sweep.grid.initial.pose"
    assert "episode initial.pose=SE3(0,0,0.5),rep=0" in str(info.value)


def test_infinite_limits_only_where_meaningful(tmp_path: Path) -> None:
    exp = load_experiment(write(tmp_path, "[controller]\nvmax = inf\ncond_limit = inf\n"))
    assert exp.base["controller.vmax"] == float("inf") == exp.base["controller.cond_limit"]
    with pytest.raises(SpecError, match=r"controller\.niter: got inf; expected an integer"):
        load_experiment(write(tmp_path, "[controller]\nniter = inf\n"))
    with pytest.raises(SpecError, match=r"target\.side: got inf; expected a finite number"):
        load_experiment(write(tmp_path, "[target]\nside = inf\n"))


def test_hash_leaves_defaults_out_so_new_settings_keep_stored_hashes(tmp_path: Path) -> None:
    plain = load_experiment(write(tmp_path, "[controller]\ngain = 0.1\n", "a.toml"))
    explicit = load_experiment(write(tmp_path, "[controller]\ngain = 0.1\nniter = 200\n"
                                     "[camera]\nwidth = 1024\n", "b.toml"))
    changed = load_experiment(write(tmp_path, "[controller]\ngain = 0.1\nniter = 201\n", "c.toml"))
    assert plain.spec_hash == explicit.spec_hash != changed.spec_hash


def test_planar_targets_are_judged_as_the_engine_judges_them(tmp_path: Path) -> None:
    # one test of planarity (targets.is_planar, tolerance targets.PLANAR_TOL): the spec refuses
    # exactly the targets whose plane the engine cannot find (targets.planes_of), collinear
    # ones included, which the spec used to let through to fail in the worker
    from vsexp.geometry import targets

    square = [[0, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0], [0, 0.5, 0]]
    sets = {
        "square": square,
        "far square": [[x + 1000, y + 1000, 3] for x, y, _ in square],
        "tilted": [[0, 0, 0], [0.5, 0, 0.5], [0.5, 0.5, 0.5], [0, 0.5, 0]],
        "bent": [[0, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0.1], [0, 0.5, 0]],
        "collinear": [[0, 0, 0], [0.2, 0, 0], [0.4, 0, 0], [0.6, 0, 0]],
        "bent by 1e-7 far away": [[x + 1000, y, 3 + 1e-7 * (i == 2)]
                                  for i, (x, y, _) in enumerate(square)],
    }
    verdicts = {}
    for name, P in sets.items():
        text = ('[controller]\ntype = "ibvs_lines"\n[target]\ntype = "points"\n'
                f"points = {json.dumps(P)}\n")
        try:
            load_experiment(write(tmp_path, text))
            verdicts[name] = True
        except SpecError as e:
            assert "needs a planar target" in str(e) and "target.points" in str(e)
            verdicts[name] = False
        engine = bool(np.isfinite(targets.planes_of(np.array([P], dtype=float))[0, 0]))
        assert verdicts[name] == engine == targets.is_planar(P), name
    assert verdicts == {"square": True, "far square": True, "tilted": True, "bent": False,
                        "collinear": False, "bent by 1e-7 far away": False}
