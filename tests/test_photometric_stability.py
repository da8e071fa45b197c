"""Why photometric IBVS with a wide gradient kernel fails (ex10_photometric and
ex10_photometric_kernel): the local stability of the desired pose, from the interaction matrix
the law uses and central differences of the rendered image (the true one, up to the
differencing). The linearised loop moves the velocity by v <- (I - lambda L_hat^+ L) v; the goal
is stable where every eigenvalue of lambda L_hat^+ L lies inside the unit circle about one.
`ex10_photometric_kernel` checks by running the loop from next to the goal what this computes
at it."""

from __future__ import annotations

import numpy as np
import pytest

from vsexp.control.engine import observe
from vsexp.geometry import se3
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import IBVSPhotometric

GAIN = 0.3  # ex10's
GOAL = se3.trans(0, 0, -1.0)  # the desired camera: the textured plane 1 m ahead


def spectral_radius(n: int, sigma: float, depth: float | str, pad: int = 0) -> float:
    """The largest |1 - GAIN mu| over the eigenvalues mu of L_hat^+ L at the goal, for an n x n
    grid over the image's central half and kernel `sigma` (samples). `pad` > 0 takes the
    gradients on an image `pad` samples larger on every side (the same samples in the middle),
    so that no kernel reaches the grid's edge: the loop without the edge handling."""
    N = n + 2 * pad
    depth_option = {} if depth == "true" else {"depth": depth}
    servo = IBVSPhotometric(CentralCamera(), pose0=GOAL, grid=N, sigma=sigma,
                            region=0.5 * (N - 1) / (n - 1), **depth_option)
    ep, f = servo.episodes, servo.law.features
    inner = np.zeros((N, N), bool)
    inner[pad:pad + n, pad:pad + n] = True
    inner = inner.ravel()

    def measure(T):
        obs = observe(ep, T, 0, False)[0]
        return f.measure(obs, ep.cam_model), obs

    meas, obs = measure(ep.T0)
    Z = f.depth_true(obs) if depth == "true" else f.depth_constant(np.array([depth], float))
    L_hat = f.interaction(meas, Z, ep.cam_model)[0][inner]
    L = np.empty_like(L_hat)
    h = 1e-6
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        L[:, j] = ((measure(ep.T0 @ se3.exp(d))[0].s - measure(ep.T0 @ se3.exp(-d))[0].s)[0]
                   / (2 * h))[inner]
    mu = np.linalg.eigvals(np.linalg.pinv(L_hat) @ L)
    return float(np.max(np.abs(1 - GAIN * mu)))


@pytest.mark.parametrize("n, sigma", [(24, 4.0), (48, 8.0)])  # the same kernel in pixels
def test_the_wide_kernel_makes_the_goal_unstable_but_for_the_desired_depth(n, sigma):
    assert spectral_radius(n, sigma, "true") < 1
    assert spectral_radius(n, sigma, 1.0) < 1
    for depth in (0.5, 0.7, 1.5, 2.0):
        assert spectral_radius(n, sigma, depth) > 1, depth


def test_the_narrower_kernel_keeps_the_goal_stable_up_to_an_overestimated_depth():
    for depth in ("true", 0.5, 0.7, 1.0, 1.5):
        assert spectral_radius(24, 2.0, depth) < 1, depth
    assert spectral_radius(24, 2.0, 2.0) > 1


def test_the_edge_handling_moves_the_margins():
    # the gradient filter replicates the grid's edge samples; on a padded image instead, the
    # true depth with the wide kernel is unstable and an underestimated one stable
    assert spectral_radius(24, 4.0, "true", pad=16) > 1
    assert spectral_radius(24, 4.0, 0.7, pad=16) < 1
