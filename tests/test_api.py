"""The Python API's edge cases: it refuses what an experiment file is refused for, with the
spec's own messages, and whatever it accepts, each episode's numbers decide its fate alone."""

from __future__ import annotations

import numpy as np
import pytest

from vsexp.common.errors import SpecError, VsexpError
from vsexp.config.spec import load_experiment
from vsexp.geometry import se3, targets
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import IBVS, PBVS, ArgumentError, IBVSEllipse, IBVSLines, IBVSPhotometric

cam = CentralCamera()
START = se3.trans(1, 1, -3) @ se3.rz(0.6)
LINES_START = se3.trans(0.5, 0.4, -1) @ se3.rz(0.4)


def _spec_message(tmp_path, text: str, overrides: list[str]) -> str:
    path = tmp_path / "exp.toml"
    path.write_text(text)
    with pytest.raises(SpecError) as e:
        load_experiment(path, overrides)
    return e.value.message


@pytest.mark.parametrize("ctor, kwargs, toml, overrides", [
    (IBVS, {"niter": -1}, "", ["controller.niter=-1"]),
    (IBVS, {"niter": 0}, "", ["controller.niter=0"]),
    (IBVS, {"noise": np.nan}, "", ["noise.sigma=nan"]),
    (IBVS, {"noise": -1.0}, "", ["noise.sigma=-1.0"]),
    (IBVS, {"gain": 0.0}, "", ["controller.gain=0.0"]),
    (IBVS, {"gain": np.zeros(6)}, "", ["controller.gain=[0,0,0,0,0,0]"]),
    (IBVS, {"depth": -2.0}, "", ["controller.depth=-2.0"]),
    (IBVS, {"eterm": -1.0}, "", ["controller.eterm=-1.0"]),
    (IBVS, {"vmax": 0.0}, "", ["controller.vmax=0.0"]),
    (IBVS, {"depth0": 0.0}, "", ["controller.depth0=0.0"]),
    (IBVS, {"jacobian": "inverse"}, "", ["controller.jacobian=inverse"]),
    (IBVS, {"pstar": np.zeros((3, 2))}, "", ["desired.pstar=[[0,0],[0,0],[0,0]]"]),
    (IBVSLines, {"depth": "estimate"}, '[controller]\ntype = "ibvs_lines"\n'
     '[target]\ntype = "circle"\nn = 3\n', ["controller.depth=estimate"]),
    (IBVSEllipse, {"depth": "estimate"}, '[controller]\ntype = "ibvs_ellipse"\n'
     '[target]\ntype = "circle"\nn = 10\n', ["controller.depth=estimate"]),
    (PBVS, {"depth": "estimate"}, '[controller]\ntype = "pbvs"\n', ["controller.depth=estimate"]),
    (IBVSPhotometric, {"depth": "estimate"}, '[controller]\ntype = "ibvs_photometric"\n',
     ["controller.depth=estimate"]),
    (PBVS, {"P": targets.mkgrid(2, 0.5)[:3]}, '[controller]\ntype = "pbvs"\n[target]\n'
     'type = "points"\npoints = [[-0.25, -0.25, 0], [-0.25, 0.25, 0], [0.25, 0.25, 0]]\n', []),
    (IBVSEllipse, {"P": targets.circle([0, 0, 0], 0.5, 4)}, '[controller]\n'
     'type = "ibvs_ellipse"\n[target]\ntype = "circle"\nn = 4\n', []),
    (IBVSLines, {"P": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]}, '[controller]\n'
     'type = "ibvs_lines"\n[target]\ntype = "points"\n'
     'points = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]\n', []),
])
def test_the_api_refuses_what_the_spec_refuses_with_its_message(tmp_path, ctor, kwargs, toml,
                                                                overrides):
    with pytest.raises(ArgumentError) as e:
        ctor(cam, **kwargs)
    assert isinstance(e.value, ValueError) and isinstance(e.value, VsexpError)
    assert e.value.message == _spec_message(tmp_path, toml, overrides)


def test_depth_estimate_message_for_other_features_is_the_specs():
    with pytest.raises(ArgumentError, match=r"depth = 'estimate' is the point-feature estimator "
                       r"\(Eq. 15.13\); controller.type = 'ibvs_lines' takes 'true' or a "
                       r"constant"):
        IBVSLines(cam, depth="estimate")


def test_three_points_with_the_default_four_point_pstar_say_so():
    with pytest.raises(ArgumentError, match="4 points given; expected 3, one per target point"):
        IBVS(cam, P=targets.mkgrid(2, 0.5)[:3])
    # with its own pstar, a three-point target runs
    P = targets.mkgrid(2, 0.5)[:3]
    pstar = cam.project(P, pose=se3.trans(0, 0, -1))[0]
    assert IBVS(cam, P=P, pstar=pstar).run().status in ("converged", "max_iter", "singular")


@pytest.mark.parametrize("ctor, base, P", [
    (IBVS, START, targets.mkgrid(2, 0.5)),
    (PBVS, START, targets.mkgrid(2, 0.5)),
    (IBVSLines, LINES_START, targets.circle([0, 0, 0], 0.5, 3)),
    (IBVSEllipse, LINES_START, targets.circle([0, 0, 0], 0.5, 10)),
])
@pytest.mark.parametrize("bad", [0, 4])
def test_a_nan_target_point_ends_only_its_own_episode(ctor, base, P, bad):
    B = 6
    P_g = np.broadcast_to(P, (B, *P.shape)).copy()
    P_g[bad, 0, 0] = np.nan
    poses = np.broadcast_to(base, (B, 4, 4))
    r = ctor(cam, P=P_g, pose0=poses, record="none").run()
    alone = ctor(cam, P=P, pose0=base, record="none").run()
    for i in range(B):
        if i == bad:
            assert r.status[i] == "diverged"
        else:
            assert r.status[i] == alone.status and r.steps[i] == alone.steps


def test_each_episode_servoes_on_its_own_target_plane():
    # per-episode targets at different depths: the line features' plane is each episode's own
    P0 = targets.circle([0, 0, 0], 0.5, 3)
    P_g = np.stack([P0, P0 + np.array([0, 0, 0.5])])
    batch = IBVSLines(cam, P=P_g, pose0=np.broadcast_to(LINES_START, (2, 4, 4)),
                      record="none").run().summary
    alone = IBVSLines(cam, P=P_g[1], pose0=LINES_START, record="none").run().summary
    assert batch.iloc[[1]].reset_index(drop=True).equals(alone)
