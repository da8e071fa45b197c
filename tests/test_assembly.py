"""The one assembly: the runner's chunks (list of dicts or a DataFrame with pose strings or
4 x 4 arrays) and the notebook API give the same engine numbers; the stored goal columns."""

import numpy as np
import pandas as pd
import pytest

from vsexp.common.metrics import GOAL_NAMES, NAMES
from vsexp.config.params import defaults
from vsexp.config.poses import parse_pose
from vsexp.geometry import se3
from vsexp.geometry.camera import CentralCamera
from vsexp.run import batch
from vsexp.run.servo import IBVS, ArgumentError, IBVSEllipse, IBVSLines

cam = CentralCamera()
EPISODES = [{**defaults(), "controller.niter": 40, "initial.pose": p, "noise.sigma": s}
            for p, s in [("SE3(1,1,-3)*SE3.Rz(0.6)", 0.0), ("SE3(0.2,0,-2)*SE3.Rz(0.2)", 0.5),
                         ("SE3(0,0.3,-2.5)", 0.0)]]


def _equal(a: pd.DataFrame, b: pd.DataFrame) -> None:
    assert list(a.columns) == list(b.columns)
    for name in a.columns:
        if name in ("star_u", "star_v"):
            np.testing.assert_array_equal(np.stack(a[name]), np.stack(b[name]))
        else:
            np.testing.assert_array_equal(a[name].to_numpy(), b[name].to_numpy(), err_msg=name)


@pytest.mark.parametrize("law", ["ibvs", "pbvs"])
def test_a_dataframe_chunk_with_pose_matrices_runs_as_the_list_of_dicts(law):
    eps = [{**e, "controller.type": law} for e in EPISODES]
    seeds = [3, 4, 5]
    listed = batch.run_chunk(eps, seeds).runs
    table = pd.DataFrame(eps)
    table["initial.pose"] = [parse_pose(p) for p in table["initial.pose"]]
    table["target.pose"] = [parse_pose(p) for p in table["target.pose"]]
    _equal(listed, batch.run_chunk(table, seeds).runs)
    # a DataFrame holding only some keys: the rest are the defaults
    few = pd.DataFrame({"controller.type": [law] * 3, "controller.niter": [40] * 3,
                        "initial.pose": [e["initial.pose"] for e in eps],
                        "noise.sigma": [e["noise.sigma"] for e in eps]})
    _equal(listed, batch.run_chunk(few, seeds).runs)


def test_the_notebook_api_and_the_runner_give_the_same_numbers():
    e = {**defaults(), "controller.niter": 150, "record.history": "none"}
    runner = batch.run_chunk([e], [0]).runs
    api = IBVS(cam, posef=se3.trans(0, 0, 1), niter=150, record="none").run().summary
    for name in NAMES:
        np.testing.assert_array_equal(runner[name].to_numpy(), api[name].to_numpy(), err_msg=name)


def test_the_runs_hold_the_goal_pose_and_desired_image_points():
    e = {**defaults(), "controller.niter": 2, "desired.pose": "SE3(0.1,0,1.5)"}
    runs = batch.run_chunk([e], [0]).runs
    assert set(GOAL_NAMES) <= set(runs.columns)
    goal = se3.inv(parse_pose("SE3(0.1,0,1.5)"))  # T_w_goal for the goal frame at the origin
    np.testing.assert_allclose(runs.iloc[0][["goal_x", "goal_y", "goal_z"]].to_numpy(float),
                               goal[:3, 3], atol=1e-12)
    P = np.array([[-0.25, -0.25, 0], [-0.25, 0.25, 0], [0.25, 0.25, 0], [0.25, -0.25, 0]])
    uv = cam.project(P, pose=goal)[0]
    np.testing.assert_allclose(sorted(runs.star_u[0]), sorted(uv[:, 0]), atol=1e-9)
    np.testing.assert_allclose(sorted(runs.star_v[0]), sorted(uv[:, 1]), atol=1e-9)
    pstar = [[312, 312], [312, 712], [712, 712], [712, 312]]
    given = batch.run_chunk([{**e, "desired.pose": None, "desired.pstar": pstar}], [0]).runs
    np.testing.assert_array_equal(given.star_u[0], [p[0] for p in pstar])
    np.testing.assert_array_equal(given.star_v[0], [p[1] for p in pstar])


@pytest.mark.parametrize("api", [IBVSLines, IBVSEllipse])
def test_the_point_depth_estimator_is_refused_for_other_features(api):
    # the registry says which depth sources a feature supports: refused, never run
    with pytest.raises(ArgumentError, match=r"controller\.depth"):
        api(cam, depth="estimate")


def _fields(a) -> dict[str, np.ndarray]:
    """Every array of the episodes, of their cameras and of the law's and feature type's
    parameter batches (nested, by dotted name)."""
    def arrays(obj, prefix: str = "") -> dict[str, np.ndarray]:
        out = {}
        for k, v in vars(obj).items():
            if isinstance(v, np.ndarray):
                out[prefix + k] = v
            elif hasattr(v, "__dict__") and not callable(v):
                out |= arrays(v, f"{prefix}{k}.")
        return out

    return arrays(a.episodes)


@pytest.mark.parametrize("law", ["ibvs", "pbvs"])
def test_a_batch_assembles_row_for_row_as_each_row_alone(law):
    """Columns of mixed cells (numbers, None, NaN, per-axis gains, pose strings, matrices, unset
    poses), converted a column at a time: each row's values are those the row gets alone (where
    every column holds one object, converted once)."""
    from vsexp.run.assembly import assemble

    T = parse_pose("SE3(0.2,0,-2)*SE3.Rz(0.2)")
    cells = {
        "controller.gain": [None, 0.1, float("nan"), [0.1, 0.1, 0.2, 0.05, 0.05, 0.05], 0.2, None],
        "controller.eterm": [None, 1e-3, float("nan"), 0.2, None, 0.0],
        "controller.vmax": [None, 0.5, float("nan"), 1.0, 2, None],
        "noise.sigma": [0.0, 0.5, 1, 0.0, 0.25, 0.0],
        "camera.u0": [None, 500.0, float("nan"), 512, None, 400.0],
        "initial.pose": ["SE3(1,1,-3)*SE3.Rz(0.6)", T, "SE3(0,0.3,-2.5)", T.tolist(),
                         "SE3(1,1,-3)*SE3.RPY(0,0,0.6)", T],
        "desired.pose": [None, "SE3(0,0,1.2)", None, se3.trans(0.1, 0, 1), float("nan"),
                         "SE3(0,0,1)"],
    }
    rows = [{**defaults(), "controller.type": law, **{k: v[i] for k, v in cells.items()}}
            for i in range(6)]
    seeds = np.arange(6, dtype=np.uint64) + 11
    whole = _fields(assemble(batch._table(rows), seeds))
    assert whole["gain"].shape == (6, 6) and not np.isnan(whole["eterm"]).any()
    for i in range(6):
        alone = _fields(assemble(batch._table(rows[i:i + 1]), seeds[i:i + 1]))
        assert alone.keys() == whole.keys()
        for k, v in alone.items():
            np.testing.assert_array_equal(whole[k][i:i + 1], v, err_msg=f"row {i}: {k}")
