"""The contract every registered feature type and every control law keeps.

Runs over `vsexp.features.registry.FEATURES` (and PBVS), so a feature type gets these tests by
being registered: its interaction matrix against central differences of its own `measure`, a
batch against one-by-one runs and bit identity across batch cuts, NaN safety (a NaN episode
ends alone, the others as without it), and every depth source it declares.
"""

from types import SimpleNamespace

import numpy as np
import pytest

from vsexp import se3, targets
from vsexp.camera import CentralCamera
from vsexp.engine import observe
from vsexp.features.registry import FEATURES
from vsexp.servo import build

cam = CentralCamera()
# a planar target (the circle of radius 0.3 at Z = 0 of the goal frame, 10 points: enough for
# every type's fewest points) and starts near the desired view, 1 m in front of it
TARGET = targets.circle([0, 0, 0], 0.3, 10)
STARTS = np.stack([se3.trans(0.05, -0.03, -1.2) @ se3.rpy(0.05, -0.04, 0.1),
                   se3.trans(-0.04, 0.02, -1.1) @ se3.rpy(-0.03, 0.02, -0.08),
                   se3.trans(0.02, 0.05, -1.25) @ se3.rpy(0.02, 0.03, 0.05)])
LAWS = [*FEATURES, "pbvs"]


def _servo(law: str, starts=STARTS, **options):
    options.setdefault("niter", 60)
    options.setdefault("record", "none")
    return build(law, cam, TARGET, starts, seed=np.arange(len(starts)), **options)


def _same(a, b) -> None:
    """Two engine results, metric by metric and pose by pose, bit for bit (NaN equals NaN)."""
    assert list(a.status) == list(b.status)
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)
    np.testing.assert_array_equal(a.pose, b.pose)


def _concat(results) -> SimpleNamespace:
    """Engine results one after the other, as one."""
    return SimpleNamespace(
        status=np.concatenate([r.status for r in results]),
        metrics={n: np.concatenate([r.metrics[n] for r in results]) for n in results[0].metrics},
        pose=np.concatenate([r.pose for r in results]))


@pytest.mark.parametrize("name", FEATURES)
def test_interaction_matrix_is_the_central_difference_of_its_own_measure(name):
    servo = _servo(name)
    ep, features = servo.episodes, servo.law.features

    def measure(T):
        obs = observe(ep, T, 0, False)[0]
        return features.measure(obs, ep.cam_model), obs

    s, obs = measure(ep.T0)
    L = features.interaction(s, features.depth_true(obs), ep.cam_model)
    assert L.shape == (len(STARTS), features.size, 6)
    h = 1e-6
    fd = np.empty_like(L)
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        plus, minus = measure(ep.T0 @ se3.exp(d))[0], measure(ep.T0 @ se3.exp(-d))[0]
        fd[..., j] = features.error(plus, minus) / (2 * h)  # error: angles wrap
    scale = np.linalg.norm(fd, axis=1) if FEATURES[name].fd_tolerance > 1e-3 else \
        np.abs(fd).max(axis=(1, 2))[:, None]
    assert np.all(np.linalg.norm(L - fd, axis=1) <= FEATURES[name].fd_tolerance * scale)


@pytest.mark.parametrize("law", LAWS)
def test_a_batch_is_its_episodes_one_by_one_and_any_cut_of_it(law):
    whole = _servo(law).run().engine
    _same(whole, _concat([_servo(law, STARTS[i:i + 1]).run().engine for i in range(3)]))
    _same(whole, _concat([_servo(law, STARTS[:2]).run().engine,
                          _servo(law, STARTS[2:]).run().engine]))


@pytest.mark.parametrize("law", LAWS)
def test_a_nan_episode_ends_alone(law):
    starts = STARTS.copy()
    starts[1, 0, 3] = np.nan
    broken = _servo(law, starts).run().engine
    assert broken.status_names[1] != "converged"
    _same(_concat([_servo(law, STARTS[:1]).run().engine, _servo(law, STARTS[2:]).run().engine]),
          _concat([_servo(law, starts[:1]).run().engine, _servo(law, starts[2:]).run().engine]))
    for name in broken.metrics:  # the NaN episode changes no other episode's numbers
        np.testing.assert_array_equal(broken.metrics[name][[0, 2]],
                                      _servo(law).run().engine.metrics[name][[0, 2]])


DEPTH_VALUES = {"true": "true", "constant": 1.1, "estimate": "estimate"}


@pytest.mark.parametrize("name,mode", [(n, m) for n, f in FEATURES.items()
                                       for m in f.depth_sources])
def test_every_declared_depth_source_servoes_to_the_goal(name, mode):
    r = _servo(name, depth=DEPTH_VALUES[mode], niter=400).run()
    assert list(r.status) == ["converged"] * len(STARTS)
    assert np.all(r.summary.pose_err_t < 0.01)


def test_a_chunk_is_batched_by_every_structural_setting():
    # every structural setting, each feature type's own among them, splits a chunk into engine
    # batches: a new type's structural settings are honoured by being registered
    from vsexp.batch import _structure, run_chunk
    from vsexp.params import STRUCTURAL_KEYS, defaults

    own = {p.key for f in FEATURES.values() for p in f.settings if p.structural}
    assert own and own <= set(STRUCTURAL_KEYS)
    e = defaults()
    for key in STRUCTURAL_KEYS:
        assert _structure({**e, key: object()}) != _structure(e), key
    # target.points is one of them: two point lists of different lengths in one chunk
    square = targets.mkgrid(2, 0.5).tolist()
    e4 = {**e, "target.type": "points", "target.points": square}
    e5 = {**e4, "target.points": [*square, [0.0, 0.0, 0.0]]}
    runs = run_chunk([e4, e5], [0, 1]).runs
    assert list(runs.status) == ["converged", "converged"]
    assert [len(u) for u in runs.star_u] == [4, 5]
    np.testing.assert_array_equal(runs.final_err_px[1], run_chunk([e5], [1]).runs.final_err_px[0])
