"""Position-based visual servoing (Sect. 15.1): batched pose estimation and the fractional move.

The goal's pose relative to the camera is estimated from the observed points every step by
Gauss–Newton on the reprojection error, warm-started from the previous step's estimate (the first
step starts from OpenCV's `solvePnP`, the reference estimator). The camera then moves a fraction
λ of the remaining motion ξ_Δ = ᶜξ_G ⊖ ᶜ*ξ_G, by SE(3) interpolation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from vsexp import se3
from vsexp.camera import CentralCamera, point_jacobian
from vsexp.control.solve import pinv_apply

Array = NDArray[np.float64]


def solvepnp(P_g: Array, uv: Array, K: Array) -> Array:
    """OpenCV's iterative PnP for each episode: T_c_g (B, 4, 4) from P_g (B, N, 3), uv (B, N, 2).

    A per-episode loop: used only to initialise an episode, never inside the servo loop. Where
    OpenCV cannot solve (degenerate geometry), that episode's pose is NaN rather than an error.
    """
    import cv2  # here, not at the top: most sweeps never estimate a pose, and it costs start-up

    T = np.full((len(uv), 4, 4), np.nan)
    for i in range(len(uv)):
        try:
            ok, rvec, tvec = cv2.solvePnP(P_g[i], uv[i], K[i], None,
                                          flags=cv2.SOLVEPNP_ITERATIVE)
        except cv2.error:
            continue
        if ok:
            T[i] = se3.from_rt(cv2.Rodrigues(rvec)[0], tvec[:, 0])
    return T


def refine_pose(T_c_g: Array, P_g: Array, uv: Array, cam: CentralCamera, iters: int = 3) -> Array:
    """Gauss–Newton steps on the reprojection error from the estimates T_c_g (B, 4, 4).

    Moving the camera by δ changes the predicted projections by J δ (Eq. 15.6), and the camera
    moving by δ maps the goal pose to exp(-δ) T_c_g.
    """
    for _ in range(iters):
        P_c = P_g @ np.swapaxes(T_c_g[:, :3, :3], -1, -2) + T_c_g[:, None, :3, 3]
        uv_hat, _ = cam.project_camera(P_c)
        J = point_jacobian(uv_hat, 1.0 / P_c[..., 2], cam.fpix, cam.u0, cam.v0)
        delta, _ = pinv_apply(J, (uv - uv_hat).reshape(len(uv), -1))
        T_c_g = se3.exp(-delta) @ T_c_g
    return T_c_g


def pbvs_motion(T_c_g: Array, T_cd_g: Array, gain: Array) -> tuple[Array, Array, Array]:
    """The step's camera motion (B, 4, 4), the remaining-motion twist ξ_Δ (B, 6), and the
    motion's own twist (the commanded velocity over one step).

    gain (B,) is the fraction λ of the remaining motion taken this step: the motion turns by
    λ times ξ_Δ's rotation vector, which both twists reuse instead of converting again (where
    that turn exceeds π, λ > 1, the motion's own rotation vector is the folded one, converted).
    """
    T_delta = T_c_g @ se3.inv(T_cd_g)
    xi = se3.log(T_delta)
    motion = se3.interp(T_delta, gain, w=xi[:, 3:])
    w = gain[:, None] * xi[:, 3:]
    folded = gain * np.sqrt(np.sum(xi[:, 3:] ** 2, axis=1)) > np.pi
    if np.any(folded):
        w[folded] = se3.rotvec(motion[folded])
    return motion, xi, se3.log(motion, w=w)
