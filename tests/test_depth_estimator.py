"""The online depth estimator (Eq. 15.13) on its own: exact in the limit of small steps, and
blind to depth when the camera does not translate, which is why the text's "initially zero"
cannot start it (docs/errata.md)."""

import numpy as np

from vsexp import CentralCamera
from vsexp.features.depth_estimate import estimate_inverse_depth
from vsexp.geometry import se3

cam = CentralCamera()
P_W = np.array([[0.3, -0.2, 2.0], [-0.4, 0.1, 3.0], [0.2, 0.5, 4.0], [-0.1, -0.3, 2.5]])
TWIST = np.array([0.05, -0.03, 0.04, 0.02, -0.03, 0.05])


def _views(v: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (1, N, 2) from the camera at the origin and after the motion exp(h v)."""
    uv0, _ = cam.project(P_W, pose=np.eye(4))
    uv1, _ = cam.project(P_W, pose=se3.exp(h * v))
    return np.asarray(uv0, dtype=float)[None], np.asarray(uv1, dtype=float)[None]


def _estimate(v: np.ndarray, h: float, prev: np.ndarray) -> np.ndarray:
    uv0, uv1 = _views(v, h)
    return estimate_inverse_depth(uv0, uv1, (h * v)[None], cam.fpix, cam.u0, cam.v0, prev)[0]


def test_estimate_converges_to_the_true_inverse_depth_as_the_step_shrinks():
    true = 1 / P_W[:, 2]
    prev = np.full((1, 4), 7.0)  # any previous value: a good step replaces it
    errors = [np.abs(_estimate(TWIST, h, prev) / true - 1).max() for h in (1.0, 0.1, 0.01)]
    assert errors[2] < 1e-3
    assert errors[0] > 5 * errors[1] > 25 * errors[2]  # first order: ten times smaller a step


def test_pure_rotation_carries_no_depth_information():
    """With no translation, J_t v = 0: the estimate stays where it was, whatever it was,
    so an estimate started at inverse depth 0 (a depth of infinity) can never leave it."""
    rotation = TWIST * np.array([0, 0, 0, 1, 1, 1])
    for start in (0.0, 0.25):
        prev = np.full((1, 4), start)
        assert np.array_equal(_estimate(rotation, 0.1, prev), prev[0])


def test_an_estimate_behind_the_camera_is_rejected():
    """Flow that contradicts the translation (a negative inverse depth) keeps the old value."""
    translation = 0.1 * TWIST * np.array([1, 1, 1, 0, 0, 0])
    uv0, uv1 = _views(translation, 1.0)
    prev = np.full((1, 4), 0.5)
    assert np.all(estimate_inverse_depth(uv0, uv1, translation[None], cam.fpix, cam.u0, cam.v0,
                                         prev) != prev)  # the true flow is used ...
    backwards = uv0 - (uv1 - uv0)
    got = estimate_inverse_depth(uv0, backwards, translation[None], cam.fpix, cam.u0, cam.v0,
                                 prev)
    assert np.array_equal(got, prev)  # ... the reversed flow is not


def test_a_start_at_inverse_depth_zero_cannot_servo():
    """Started from 1/Z = 0 the Jacobian's translational columns vanish: the stack has rank 3,
    so no translation can be commanded, where the chapter's run needs it. The API therefore
    refuses that start (and a depth of 0) with the spec's message, and a small depth works."""
    import pytest

    from vsexp import IBVS
    from vsexp.common.errors import VsexpError

    uv, _ = cam.project(P_W, pose=np.eye(4))
    J = cam.visjac_p(np.asarray(uv, dtype=float), np.inf)
    assert np.array_equal(J[:, :3], np.zeros((8, 3)))
    assert np.linalg.matrix_rank(J) == 3
    for start, expected in ((np.inf, "expected a finite number"), (0.0, "expected a number > 0")):
        with pytest.raises(VsexpError, match=expected):
            IBVS(cam, depth="estimate", depth0=start)
    assert IBVS(cam, depth="estimate", depth0=0.1).run().status == "converged"
