"""Settings no episode reads are refused, and the table that says so (`Param.used_by`,
`Param.used_when`) is true to the engine: a setting it calls unread changes no result."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from vsexp.common.errors import Source, SpecError
from vsexp.common.setting import Param, check_number
from vsexp.config.keys import check_value
from vsexp.config.params import CONTROLLER_TYPES, PARAMS, defaults, reads
from vsexp.config.spec import load_experiment
from vsexp.control.law import LawType
from vsexp.control.registry import LAWS, implied_law
from vsexp.features.base import FeatureType
from vsexp.features.registry import FEATURES
from vsexp.run.batch import run_chunk
from vsexp.testing.scene import CAM, NEAR, T_GOAL, target_of

EXPERIMENTS = sorted((Path(__file__).parent.parent / "experiments").glob("*/*.toml"))


def setups(features: dict[str, FeatureType] = FEATURES,
           laws: dict[str, LawType] = LAWS) -> dict[str, dict]:
    """One short working episode per controller type and law, from the registries: the
    defaults; each feature type on the target the contract gives it (`vsexp.testing`), from a
    near start, with the settings its contract runs it with (a smaller rendered image, say), and
    with desired image points where it servoes on the target points' pixels;
    each law without features; each law with features that no `controller.type` implies, on
    the first feature type (`controller.law`)."""
    out: dict[str, dict] = {"defaults": {}}
    for name, kind in features.items():
        P = target_of(kind)
        own = {"controller.type": name, "target.type": "points", "target.points": P.tolist(),
               "initial.pose": NEAR[0], **kind.contract_settings}
        out[name] = own
        if kind.image_points:
            pstar = CAM.project(P, pose=T_GOAL)[0]
            out[f"{name}_pstar"] = {**own, "desired.pstar": pstar.tolist()}
    first = next(iter(features))
    for name, law in laws.items():
        if not law.features:
            out[name] = {"controller.type": name}
        elif law is not laws[implied_law(first)]:
            out[f"{name}_{first}"] = {**out[first], "controller.law": name}
    return out


def other_value(p: Param) -> Any:
    """A valid value of a setting other than its default: another choice, or a number within
    its bounds (the first of a few candidates `check_number` accepts); None for a kind this
    cannot make (OTHER names those)."""
    if p.choices:
        return next((c for c in p.choices if c != p.default), None)
    if p.kind not in ("int", "float"):
        return None
    d = 1 if p.default is None else p.default
    for x in (2 * d, d + 1, d / 2, d - 1, 1, 0.5):
        x = int(x) if p.kind == "int" else float(x)
        try:
            check_number(p, x, p.key, Source("test"))
        except SpecError:
            continue
        if x != p.default:
            return x
    return None


def _photo_file() -> str:
    import skimage.data

    return str(Path(skimage.data.data_dir) / "camera.png")


# another valid value of every core key, different enough to change a result that reads it;
# the rows each type adds (`FeatureType.settings`) get one from `other_value`
CORE_OTHER = {
    "camera.f": 9e-3, "camera.rho": 11e-6, "camera.width": 1000, "camera.height": 1000,
    "camera.u0": 500.0, "camera.v0": 520.0, "model.f": 9e-3, "model.u0": 520.0,
    "model.v0": 500.0, "target.type": "circle", "target.n": 3, "target.side": 0.6,
    "target.radius": 0.6, "target.points": [[0, 0, 0], [0.5, 0, 0], [0, 0.5, 0], [0.5, 0.5, 0]],
    "target.pose": "SE3(0.1,0,0)", "target.subset": "random", "target.subset_size": 4,
    "controller.type": "pbvs", "controller.gain": 0.2,
    "controller.depth": 2.0, "controller.depth0": 3.0, "controller.jacobian": "mean",
    "controller.vmax": 0.01, "controller.eterm": 50.0, "controller.niter": 3,
    "controller.motion": "delta", "controller.fov": "fail", "controller.cond_limit": 1.0,
    "controller.diverge_limit": 0.5, "initial.pose": "SE3(1,0,-2)",
    "desired.pose": "SE3(0,0,2)", "desired.pstar": [[400, 400], [400, 600], [600, 600],
                                                    [600, 400]],
    "noise.sigma": 2.0, "record.history": "full",
    "goal.twist": [0.001, 0.0, 0.0, 0.0, 0.0, 0.001], "goal.amplitude": [0.05, 0.0, 0.0],
    "goal.phase": [0.5, 0.0, 0.0],
    # the renderer's (features.luminance): a patch, and a photograph scikit-image ships as a file
    "render.occluder": [10.0, 10.0, 20.0, 20.0], "render.file": _photo_file(),
    "controller.axes": ["vx", "vy", "vz", "wx", "wy"],
    # an arm's (control.arm_law): a Puma 560 configuration, a camera ahead of the flange
    "robot.q0": [0.0, 0.7, -3.0, 0.1, 0.7, 0.1], "robot.flange": "SE3(0,0,0.05)",
    # a camera fixed in the world's (control.eye_to_hand): moved, its model wrong, a smaller
    # square on the end-effector
    "eyetohand.camera": "SE3(0.4,0.5,-5)", "eyetohand.camera_error": "SE3(0.01,0,0)",
    "eyetohand.points": [[-0.05, -0.05, 0], [0.05, -0.05, 0], [0.05, 0.05, 0], [-0.05, 0.05, 0]],
    # a camera rig's (control.rig_ibvs): two cameras with their own focal lengths and sizes
    "rig.mounts": [[0.1, 0, 0, 0, 0, 0], [-0.1, 0, 0, 0, 0, 0]], "rig.f": [9e-3, 7e-3],
    "rig.width": [1000.0, 900.0], "rig.height": [1000.0, 900.0],
}


def other_values(params: dict[str, Param]) -> dict[str, Any]:
    """Another valid value of every key of `params` that has one: CORE_OTHER's, else
    `other_value`'s."""
    out = {k: CORE_OTHER[k] if k in CORE_OTHER else other_value(p) for k, p in params.items()}
    return {k: v for k, v in out.items() if v is not None}


SETUPS = setups()
OTHER = other_values(PARAMS)


def write(tmp_path: Path, text: str, name: str = "exp.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _results(episodes: list[dict]) -> list[pd.DataFrame]:
    """Each episode's summary row and its full trace in one table, every value as its bytes.
    The episodes run as one chunk, each with seed 7: an episode's results are its own, whatever
    shares its chunk (tests/test_chunk_independence.py), so a setup's hundred variants cost an
    engine batch per structure, not a chunk each."""
    out = run_chunk(episodes, [7] * len(episodes))
    traces = out.traces
    tables = []
    for i in range(len(episodes)):
        mine = traces[traces["episode"] == i].assign(episode=0).reset_index(drop=True)
        both = pd.concat([out.runs.iloc[[i]].reset_index(drop=True), mine],
                         keys=["runs", "traces"])
        tables.append(both.map(lambda x: np.asarray(x).tobytes() if not isinstance(x, str)
                               else x))
    return tables


def test_every_key_declares_who_reads_it() -> None:
    src = Source("params.py")
    for key, p in PARAMS.items():
        assert p.used_by and set(p.used_by) <= set(CONTROLLER_TYPES), key
        for cond, admissible in p.used_when.items():
            assert cond in PARAMS and cond != key, key
            for v in admissible:  # each admissible value is one the condition key can take
                assert (v is None and PARAMS[cond].default is None) or \
                    check_value(cond, v, src) == v, (key, cond, v)
    assert set(OTHER) == set(PARAMS), f"no other value for {set(PARAMS) - set(OTHER)}: " \
        "add it to CORE_OTHER"  # the test below can change every key
    for key, value in OTHER.items():  # valid, and not the default
        default = PARAMS[key].default
        assert default is None or check_value(key, value, src) != check_value(key, default, src), \
            key


@pytest.mark.parametrize("setup", SETUPS, ids=list(SETUPS))
def test_a_setting_declared_unread_changes_no_result(setup: str) -> None:
    """Run the real engine with each unread key changed: the results are identical."""
    base = {**defaults(), "controller.niter": 4, "record.history": "full", **SETUPS[setup]}
    [reference] = _results([base])
    # desired.pstar outside point IBVS never reaches the engine: check_combination refuses it
    unread = [k for k in PARAMS if not reads(k, base) and k not in ("controller.type",
                                                                   "desired.pstar")]
    assert unread  # every setup leaves some keys unread
    changed = _results([{**base, key: OTHER[key]} for key in unread])
    for key, got in zip(unread, changed, strict=True):
        if not got.equals(reference):  # (the quick test first; this names what differs)
            pd.testing.assert_frame_equal(got, reference, obj=f"{setup} with {key} changed")


def test_declared_table_matches_the_messages_examples() -> None:
    ibvs, pbvs = {**defaults()}, {**defaults(), "controller.type": "pbvs"}
    assert reads("controller.jacobian", ibvs) and not reads("controller.jacobian", pbvs)
    assert not reads("photometric.grid", ibvs)
    assert reads("photometric.grid", {**ibvs, "controller.type": "ibvs_photometric"})
    assert reads("noise.sigma", {**ibvs, "controller.type": "ibvs_photometric"})
    assert not reads("controller.depth0", ibvs)
    assert reads("controller.depth0", {**ibvs, "controller.depth": "estimate"})
    assert not reads("desired.pose", {**ibvs, "desired.pstar": [[0, 0]] * 4})


@pytest.mark.parametrize("text, overrides, message", [
    ('[controller]\ntype = "pbvs"\njacobian = "mean"\n', [],
     f"controller.jacobian: not used by controller.type = 'pbvs' (used by {', '.join(FEATURES)}"
     "); remove it"),
    ("[photometric]\ngrid = 16\n", [],
     "photometric.grid: not used by controller.type = 'ibvs' (used by ibvs_photometric)"),
    ("[controller]\ndepth0 = 2.0\n", [],
     "controller.depth0: not used with controller.depth = 'true' (used only with "
     "controller.depth in 'estimate', 'filtered'); remove it"),
    ('[controller]\ntype = "pbvs"\n', ["controller.jacobian=current"],  # even the default
     "--set: controller.jacobian: not used by controller.type = 'pbvs'"),
    ('[controller]\ntype = "pbvs"\n[sweep.grid]\n"controller.cond_limit" = [1e4, 1e8]\n', [],
     "sweep.grid.controller.cond_limit: not used by controller.type = 'pbvs'"),
    ('[controller]\njacobian = "mean"\n', ['sweep.grid.controller.type=["pbvs"]'],
     "controller.jacobian: not used by controller.type takes 'pbvs' here"),
    ('[desired]\npose = "SE3(0,0,2)"\npstar = [[412, 412], [412, 612], [612, 612], [612, 412]]\n',
     [], "desired.pose: not used with desired.pstar = [[412.0, 412.0]"),
    ('[target]\ntype = "circle"\nn = 4\nside = 0.3\n', [],
     "target.side: not used with target.type = 'circle' (used only with target.type = 'grid')"),
    ('[target]\ntype = "points"\nn = 4\npoints = [[0,0,0], [0.5,0,0], [0,0.5,0]]\n', [],
     "target.n: not used with target.type = 'points' (used only with target.type in 'grid', "
     "'circle')"),
    ('[controller]\ndepth0 = 2.0\n[sweep.grid]\n"controller.depth" = [1.0, 2.0]\n', [],
     "controller.depth0: not used with controller.depth takes 1.0, 2.0 here"),
])
def test_unread_setting_is_refused(tmp_path: Path, text: str, overrides: list[str],
                                   message: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(SpecError) as info:
        load_experiment(path, overrides)
    assert message in str(info.value), str(info.value)
    assert str(info.value).startswith(f"{info.value.file}: ")


@pytest.mark.parametrize("text", [
    # the type is swept: a setting some episodes read is fine
    '[controller]\njacobian = "mean"\n[sweep.grid]\n"controller.type" = ["ibvs", "pbvs"]\n',
    '[controller]\ntype = "pbvs"\n[sweep.grid]\n"controller.jacobian" = ["current", "mean"]\n'
    '"controller.type" = ["ibvs", "pbvs"]\n',
    # a condition key is swept: depth0 is read by the 'estimate' episodes
    '[controller]\ndepth0 = 2.0\n[sweep.grid]\n"controller.depth" = ["true", "estimate"]\n',
    '[sweep.zip]\n"controller.depth" = ["true", "estimate"]\n"controller.depth0" = [1.0, 2.0]\n',
    '[sweep.random]\ncount = 4\n"controller.type" = { choice = ["ibvs", "pbvs"] }\n'
    '[controller]\njacobian = "mean"\n',
    # explicit defaults the law reads
    '[controller]\ntype = "pbvs"\nvmax = inf\nmotion = "exp"\n[noise]\nsigma = 0.0\n',
    '[controller]\ntype = "ibvs_photometric"\n[photometric]\ngrid = 16\n[noise]\nsigma = 1.0\n'
    '[initial]\npose = "SE3(0.05,-0.05,-1.1)*SE3.Rz(0.1)"\n',
])
def test_setting_read_by_some_episode_is_accepted(tmp_path: Path, text: str) -> None:
    load_experiment(write(tmp_path, text))


@pytest.mark.parametrize("path", EXPERIMENTS, ids=[f"{p.parent.name}/{p.stem}" for p in
                                                   EXPERIMENTS])
def test_every_shipped_experiment_sets_only_what_it_reads(path: Path) -> None:
    load_experiment(path)


def test_a_new_feature_type_gets_a_setup_and_its_settings_other_values(monkeypatch) -> None:
    """The helpers above are built from the registries: a type registered now (with a setting
    of its own, on the asymmetric target, servoing on the target's pixels) gets its setups, and
    its setting a valid other value, and so does a law, with no edit here."""
    from vsexp.features import PointFeature, Stack

    level = Param("extra.level", "int", 3, "a level", minimum=1, maximum=9, structural=True)
    extra = FeatureType(name="ibvs_extra", build=lambda settings, n: Stack([PointFeature(n)]),
                        min_points=(5, "five"), default_gain=0.1, default_eterm=0.5,
                        settings=(level,), image_points=True, target="asymmetric")
    monkeypatch.setitem(FEATURES, "ibvs_extra", extra)
    found = setups()
    assert set(found) == set(SETUPS) | {"ibvs_extra", "ibvs_extra_pstar"}
    P = np.array(found["ibvs_extra"]["target.points"])
    assert len(P) >= 5 and found["ibvs_extra"]["controller.type"] == "ibvs_extra"
    assert np.shape(found["ibvs_extra_pstar"]["desired.pstar"]) == (len(P), 2)
    rows = {**PARAMS, level.key: level}
    assert other_values(rows) == {**OTHER, "extra.level": 6}
    # a law registered now: one without features runs alone, one with them on the first type
    monkeypatch.setitem(LAWS, "pose_law", replace(LAWS["pbvs"], name="pose_law"))
    monkeypatch.setitem(LAWS, "feature_law", replace(LAWS["ibvs"], name="feature_law"))
    found = setups()
    assert found["pose_law"] == {"controller.type": "pose_law"}
    first = next(iter(FEATURES))
    assert found[f"feature_law_{first}"] == {**found[first], "controller.law": "feature_law"}
    # and a kind it cannot make is left to CORE_OTHER, so the coverage test names the key
    assert other_value(Param("extra.pose", "pose", "SE3()", "a pose")) is None
