"""End-point open-loop IBVS (exercise 7c): a camera fixed in the world servoes the end-effector.

The configuration of the chapter's Fig. 15.1b: the camera sits at `eyetohand.camera` (T_w_c,
world-from-camera, fixed) and sees points on the end-effector (`eyetohand.points`, in its frame
{E}) and the goal object (the target: `target.*`, at `target.pose`). The controlled frame is the
end-effector: `initial.pose` is its start T_w_e, `desired.pose` the goal seen from the desired
end-effector, ᴱ*T_G, and the law commands the end-effector's twist ν_e = (v, ω) in its own frame
(T_w_e ← T_w_e · exp(ν_e)). The PBVS law of the same configuration (exercise 7a) is
`control.eye_to_hand_pbvs`; both share this module's geometry.

How the engine runs it, unchanged: the engine moves "a camera" relative to "a target" in "a
world". Here its world is the end-effector's frame {E}, its target the end-effector's points
P_e, and its camera the fixed camera, at T = ᴱT_C = T_w_e⁻¹ · T_w_c (`frame`). Every image
metric, the stopping rule and the statuses then read what the fixed camera sees of the
end-effector, noise included (the engine's own noise stream); `uv_star` is the true view of the
end-effector's points at the desired pose. An end-effector motion D_e moves the fixed camera in
{E} by D_C = T⁻¹ · D_e⁻¹ · T (`EyeToHandLaw.motion`), which the engine applies as any law's own
motion. The final pose error (pose_err_t, pose_err_r) is the end-effector's, T_w_e = T_w_c · T⁻¹
against T_w_e* (`controlled_pose`), i.e. the error of the relative pose ᴳT_E. The camera-path
metrics (path_length, path_deviation, camera_path_ratio, retreat) are the fixed camera's path
relative to the end-effector, and the stored goal columns (goal_x ... goal_yaw) the fixed
camera's pose in the desired end-effector's frame.

The interaction matrix. A point of the end-effector seen by the fixed camera moves in the image
as the camera moves relative to the end-effector. The end-effector moving by exp(ν_e δ) moves
the camera in {E} by exp(−ν_e δ) · ᴱT_C = ᴱT_C · exp(−Ad(ᶜT_E) ν_e δ), so the camera's twist in
its own frame is −Ad(ᶜT_E) ν_e and the points' image velocity

    ṗ = L_p · (−Ad(ᶜT_E)) · ν_e = L_eth ν_e,   L_eth = −L_p Ad(ᶜT_E),
    Ad(T) = [[R, [t]× R], [0, R]] for T = (R, t),

with L_p the points' interaction matrix (Eq. 15.6, 2N × 6). The law is ν_e = λ L_eth⁺ (p* − p).
ᶜT_E is the controller's: the robot's kinematics (T_w_e, exact) seen through its model of the
camera's pose, T̂_w_c = T_w_c · `eyetohand.camera_error`, so ᶜT̂_E = E⁻¹ · ᶜT_E. Its depths
are the true depths of the end-effector's points in the fixed camera (`controller.depth` =
"true"), or a constant (a number: every end-effector point at that depth; a list: one per
point of `eyetohand.points`), as for eye-in-hand IBVS: the chapter's approximation (Sect.
15.2.3), here of the camera-to-end-effector distance, a few metres for a camera across the
workspace.
`tests/test_eye_to_hand.py` proves L_eth by central differences of the real projection.

The desired image p* is the goal object's image turned into where the end-effector's points
should appear: the goal's pose ᶜT̂_G is estimated from its image at the start (`solvepnp`,
refined by Gauss–Newton to round-off, with the controller's camera model; pixel noise on the
goal's image from the episode's own stream), and p* = π̂(ᶜT̂_G · (ᴱ*T_G)⁻¹ · P_e) with the
model's projection π̂. With the true model p* is the true desired image; a wrong focal length
or principal point moves p*, and with it the end-effector's final pose, while the extrinsics
error enters the Jacobian alone (its convergence, not where it ends). A wrong model's p* is in
general no view the real camera can have of the end-effector's rigid points (a non-planar set
projected through another camera): the error then settles at its least-squares pose, pixels
above zero, and a small `controller.eterm` ends such runs at the step limit (max_iter). The
camera and the goal are fixed, so p* is fixed for the episode.

No compiled steps: the generic step, with a history or not. The ideal loop with a static goal
alone, no arm, no first-order motion (`eye_to_hand_problem`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vsexp.common.setting import Param
from vsexp.control.ibvs import Current, IBVSLaw, IBVSState
from vsexp.control.law import LawType, singularity
from vsexp.features.base import Observation, Setup
from vsexp.features.depth import Batch
from vsexp.geometry import se3

Array = NDArray[np.float64]

LAWS = ("eye_to_hand", "eye_to_hand_pbvs")
"""The two end-point open-loop laws (this module's IBVS, `control.eye_to_hand_pbvs`)."""
USED_BY = ("ibvs", "eye_to_hand_pbvs")
"""The controller types their episodes have (the IBVS law servoes on the point features)."""
GOAL_NOISE_STREAM = 21
"""The episode's random stream of the pixel noise on the goal object's image (the engine's
stream 1 is the end-effector's points')."""
SQUARE = [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]
"""The default end-effector points: a 0.2 m square in the end-effector's xy-plane."""

_BOTH = {"used_by": USED_BY, "laws": LAWS}
SETTINGS = (
    Param("eyetohand.camera", "pose", "SE3(0.5,0.5,-5)",
          "end-point open-loop (controller.law = 'eye_to_hand', controller.type = "
          "'eye_to_hand_pbvs'): the fixed camera's pose in the world, world-from-camera T_w_c; "
          "initial.pose is then the end-effector's pose T_w_e and desired.pose the goal seen "
          "from the desired end-effector", extra={"unit": "m, rad"}, **_BOTH),
    Param("eyetohand.points", "points", SQUARE,
          "end-point open-loop: the points on the end-effector (N, 3) in its own frame, which "
          "the fixed camera sees (at least 4, and planar or at least 6 for the pose estimate, "
          "OpenCV's iterative PnP; default a 0.2 m square in its xy-plane, which a distant "
          "camera sees nearly alike turned two ways: the studies use a cube's corners)",
          structural=True, extra={"columns": 3, "unit": "m"},
          **_BOTH),
    Param("eyetohand.camera_error", "pose", "SE3()",
          "end-point open-loop IBVS: the error of the controller's model of the fixed camera's "
          "pose, T_w_c_model = T_w_c * camera_error (extrinsics error), which its interaction "
          "matrix's adjoint reads (PBVS estimates both poses in the camera's frame and never "
          "reads the camera's pose)", extra={"unit": "m, rad"},
          used_by=("ibvs",), laws=("eye_to_hand",)),
)


def adjoint(T: Array) -> Array:
    """Ad(T) (B, 6, 6) for T (B, 4, 4): the twist (v, ω) in frame b as a twist in frame a, for
    T = ᵃT_b = (R, t): [[R, [t]× R], [0, R]]; elementwise (no batched products)."""
    R, t = T[:, :3, :3], T[:, :3, 3]
    A = np.zeros((len(T), 6, 6))
    A[:, :3, :3] = R
    A[:, 3:, 3:] = R
    S = se3.skew(t)
    for i in range(3):
        for j in range(3):
            A[:, i, 3 + j] = S[:, i, 0] * R[:, 0, j] + S[:, i, 1] * R[:, 1, j] \
                + S[:, i, 2] * R[:, 2, j]
    return A


def eye_to_hand_jacobian(L: Array, T_c_e: Array) -> Array:
    """L_eth = −L_p Ad(ᶜT_E) (B, m, 6) for the points' interaction matrix L (B, m, 6) and the
    end-effector's pose in the camera frame ᶜT_E (B, 4, 4) (the module docstring)."""
    from vsexp.control.pan_tilt import image_jacobian

    return -image_jacobian(L, adjoint(T_c_e))


def transform_twist(A: Array, v: Array) -> Array:
    """A v (B, 6) for A (B, 6, 6) and twists v (B, 6), summed in a fixed order (an episode's
    numbers never depend on its batch)."""
    out = A[:, :, 0] * v[:, 0, None]
    for j in range(1, 6):
        out = out + A[:, :, j] * v[:, j, None]
    return out


def camera_motion(T: Array, v: Array) -> Array:
    """The fixed camera's motion in the end-effector's frame (B, 4, 4) for the engine's pose
    T = ᴱT_C (B, 4, 4) and the end-effector's motion exp(v) (v (B, 6) in its own frame):
    T⁻¹ · exp(v)⁻¹ · T = exp(−Ad(ᶜT_E) v). As the exponential of a twist it is a rigid motion
    to round-off whatever T's own rounding (the product of T, its inverse and T would feed
    T's drift from a rotation back into T, which then grows step by step)."""
    return se3.exp(-transform_twist(adjoint(se3.inv(T)), v))


@dataclass
class EyeToHandParams(Batch):
    """Per episode (`Episodes.law_params`): the fixed camera's true pose T_w_c and the
    controller's model of it T_w_c_model (B, 4, 4); the goal object's points in its own frame
    P_o (B, M, 3) and their true, noise-free image uv_goal (B, M, 2); the goal seen from the
    desired end-effector T_e_g (B, 4, 4, `desired.pose`); the end-effector's points P_e
    (B, N, 3); the desired image of those p* (B, N, 2, `desired_image`; PBVS does not read it)."""

    T_w_c: Array
    T_w_c_model: Array
    P_o: Array
    uv_goal: Array
    T_e_g: Array
    P_e: Array
    uv_des: Array | None = None


def frame(table: Any, ep: Any, P_g: Array, T_cd_g: Array, poses: Callable[..., Array]
          ) -> tuple[Any, Array, Array]:
    """The assembled episodes (the camera the controlled frame, `run.assembly`) re-framed for
    the engine (the module docstring): its world the end-effector's frame, its target the
    end-effector's points, its camera the fixed camera. Returns the episodes, the engine's
    target points in their own frame (the end-effector's points, (B, N, 3)) and the goal (that
    frame) seen from the desired camera (B, 4, 4); the law's parameters are on the episodes.
    `poses(column, key)`: the assembly's per-row pose parser (`run.assembly.poses`)."""
    from vsexp.geometry import targets

    B = ep.size
    T_w_c = poses(table["eyetohand.camera"], "eyetohand.camera")
    error = poses(table["eyetohand.camera_error"], "eyetohand.camera_error") \
        if "eyetohand.camera_error" in table else np.broadcast_to(np.eye(4), (B, 4, 4))
    P_e = np.stack([np.asarray(p, dtype=float).reshape(-1, 3) for p in table["eyetohand.points"]])
    T_w_e0, T_w_o = ep.T0, ep.T_w_g
    T_w_ed = T_w_o @ se3.inv(T_cd_g)  # the desired end-effector: ep.T_w_goal
    T0, T_goal = se3.inv(T_w_e0) @ T_w_c, se3.inv(T_w_ed) @ T_w_c
    uv_goal = ep.cam.project(ep.P_w, pose=T_w_c)[0]
    planes = targets.planes_of(P_e)
    ep.P_w, ep.T0, ep.T_w_goal = P_e, T0, T_goal
    ep.plane_w = None if np.all(np.isnan(planes)) else planes
    ep.T_w_g = np.broadcast_to(np.eye(4), (B, 4, 4)).copy()
    ep.uv_star = ep.cam.project(P_e, pose=T_goal)[0]
    ep.law_params = EyeToHandParams(T_w_c, T_w_c @ error, P_g, uv_goal, T_cd_g, P_e)
    return ep, P_e, se3.inv(T_goal)


def controlled_pose(ep: Any, T: Array) -> Array:
    """The end-effector's pose in the world T_w_e = T_w_c · T⁻¹ (B, 4, 4) of the engine's
    camera poses T = ᴱT_C (B, 4, 4): what the final pose error compares (`control.engine`)."""
    return ep.law_params.T_w_c @ se3.inv(T)


def goal_image(ep: Any, k: int) -> Array:
    """The goal object's image at step k (B, M, 2): true, plus each episode's pixel noise from
    its own stream (`GOAL_NOISE_STREAM`) where σ > 0."""
    from vsexp.geometry import rng

    p = ep.law_params
    if not np.any(ep.sigma > 0):
        return p.uv_goal
    noise = rng.normal(ep.seeds, k, p.uv_goal.shape[1:], stream=GOAL_NOISE_STREAM)
    return p.uv_goal + ep.sigma[:, None, None] * noise


def desired_image(ep: Any) -> Array:
    """p* (B, N, 2): the end-effector's points where the goal's image, seen through the
    controller's camera model, puts them at the desired relative pose (the module docstring)."""
    from vsexp.control.pbvs import refine_pose, solvepnp

    p, cm = ep.law_params, ep.cam_model
    uv = goal_image(ep, 0)
    T_c_g = refine_pose(solvepnp(p.P_o, uv, cm.K), p.P_o, uv, cm)[0]  # to round-off
    return cm.project(p.P_e, pose=se3.inv(T_c_g @ se3.inv(p.T_e_g)))[0]


@dataclass
class EyeToHandState(IBVSState):
    """IBVS's state, and per episode the engine's pose T = ᴱT_C (B, 4, 4) (carried through each
    step's motion as the engine carries it), the desired features s_star (B, 2N) and this step's
    end-effector motion D_e (B, 4, 4)."""

    T: Array | None = None
    s_star: Array | None = None
    D_e: Array | None = None


class EyeToHandLaw(IBVSLaw):
    """IBVS of the end-effector's twist from its points seen by a fixed camera (the module
    docstring); its `L` is L_eth (B, 2N, 6)."""

    def start(self, ep, look) -> EyeToHandState:
        state = super().start(ep, look)
        uv = desired_image(ep)
        s_star = self.features.measure(Observation(uv, np.zeros((*uv.shape[:2], 3)), None),
                                       ep.cam_model).s
        return EyeToHandState(**vars(state), T=ep.T0.copy(), s_star=s_star)

    def error(self, state: EyeToHandState, ep, obs: Observation, k: int) -> Array:
        from vsexp.geometry.linalg import norm

        state.meas = self.features.measure(obs, ep.cam_model)
        state.e = self.features.error(state.s_star, state.meas.s)
        return norm(state.e)

    def command(self, state: EyeToHandState, ep, obs: Observation, exact: bool):
        from vsexp.geometry.linalg import pinv_apply

        depth = self.depth.current(self.features, obs, ep, state.depth)
        L = self.features.interaction(state.meas, depth, ep.cam_model)
        p = ep.law_params
        T_c_e = se3.inv(p.T_w_c_model) @ p.T_w_c @ se3.inv(state.T)  # kinematics, model pose
        J = eye_to_hand_jacobian(L, T_c_e)
        v, ratio = pinv_apply(J, state.e)
        v *= ep.gain
        state.L = J
        singular, jcond = singularity(ratio, ep.cond_limit, exact, J)
        return v, singular, jcond

    def condition(self, state: EyeToHandState, rows: NDArray) -> Array:
        from vsexp.geometry.linalg import condition_number

        return condition_number(state.L[rows])

    def motion(self, state: EyeToHandState, v: Array, moving: NDArray, clipped) -> Array:
        """The fixed camera's motion in {E} for the end-effector's exp(ν_e) (the identity
        where it does not move)."""
        return camera_motion(state.T, np.where(moving[:, None], v, 0.0))

    def moved(self, state: EyeToHandState, obs: Observation, v: Array, D, cam) -> None:
        state.T = state.T @ D  # as the engine moves its camera
        super().moved(state, obs, v, D, cam)

    def controlled_pose(self, ep, T: Array) -> Array:
        return controlled_pose(ep, T)


def is_eye_to_hand(settings: dict[str, Any]) -> bool:
    """Whether an episode with these settings runs an end-point open-loop law."""
    return settings.get("controller.law") in LAWS or settings.get("controller.type") in LAWS


def depth_points(settings: dict[str, Any], n_target: int) -> int:
    """How many points a constant `controller.depth` of these settings (the Python API's,
    `run.servo`: per-episode lists) gives one depth each: the end-effector's points where an
    end-point open-loop law runs, else the target's `n_target`."""
    if not is_eye_to_hand(settings):
        return n_target
    points = settings.get("eyetohand.points")
    return len(SQUARE) if points is None else len(np.asarray(points[0], dtype=float).reshape(
        -1, 3))


def _pose(x: Any, default: str, parse_pose: Callable[[str], Array]) -> Array:
    if x is None or (isinstance(x, float) and np.isnan(x)):
        x = default
    return parse_pose(x) if isinstance(x, str) else np.asarray(x, dtype=float)


def eye_to_hand_problem(settings: dict[str, Any],
                        parse_pose: Callable[[str], Array] | None = None
                        ) -> tuple[str, str] | None:
    """(key, why) for settings an end-point open-loop law cannot run with, or None: its motion
    is its own end-effector's (no first-order motion, sampled loop, moving goal or arm), and,
    with `parse_pose` (the spec's pose parser, `config.poses`: an experiment's settings, one
    episode's poses among them), the fixed
    camera must see the end-effector's points and the goal in front of it at the start and at
    the desired pose."""
    from vsexp.geometry import targets

    if not is_eye_to_hand(settings):
        return None
    if settings.get("desired.pstar") is not None or settings.get("target.subset") not in (
            None, "all"):
        return "controller.law", ("the end-point open-loop laws servo the end-effector's "
                                  "points to where desired.pose puts them; remove "
                                  "desired.pstar and target.subset")
    if settings.get("controller.motion") == "delta":
        return "controller.motion", ("the end-point open-loop laws move the end-effector by "
                                     "the exponential of its twist; remove controller.motion "
                                     "= 'delta'")
    if settings.get("loop.latency") or any(settings.get(k) not in (None, 0.0) for k in
                                           ("robot.tau", "robot.wn")) \
            or settings.get("goal.motion") not in (None, "static") \
            or settings.get("loop.simulator") not in (None, "engine"):
        return "controller.law", ("the end-point open-loop laws run in the ideal loop on the "
                                  "engine with a static goal (no loop.latency, robot.tau, "
                                  "robot.wn, goal.motion or loop.simulator = 'bdsim')")
    if parse_pose is None:
        return None
    points = settings.get("eyetohand.points")
    P_e = np.asarray(SQUARE if points is None else points, dtype=float)
    if P_e.ndim != 2 or P_e.shape[1] != 3 or len(P_e) < 4:
        return "eyetohand.points", (f"got {len(P_e)} points; expected at least 4 [x, y, z] "
                                    "rows (the end-effector's points, in its frame)")
    if len(P_e) < 6 and not targets.is_planar(P_e):
        return "eyetohand.points", (f"{len(P_e)} points off one plane; the pose estimate "
                                    "(OpenCV's iterative PnP) needs them planar or at least 6")
    depth = settings.get("controller.depth")
    if isinstance(depth, list) and len(depth) != len(P_e):
        return "controller.depth", (f"{len(depth)} depths given; expected one number, or "
                                    f"{len(P_e)}, one per end-effector point (eyetohand.points)")
    T_w_c = _pose(settings.get("eyetohand.camera"), SETTINGS[0].default, parse_pose)
    T_w_o = _pose(settings.get("target.pose"), "SE3()", parse_pose)
    T_e_g = _pose(settings.get("desired.pose"), targets.DESIRED_POSE, parse_pose)
    T_w_e0 = _pose(settings.get("initial.pose"), "SE3(1,1,-3)*SE3.Rz(0.6)", parse_pose)
    T_c_w = se3.inv(T_w_c)
    where = {"the end-effector's point": (T_c_w @ T_w_e0, P_e, "initial.pose"),
             "the end-effector's point at the desired pose":
                 (T_c_w @ T_w_o @ se3.inv(T_e_g), P_e, "desired.pose"),
             "the goal's point": (T_c_w @ T_w_o, targets.goal_points_of(settings), "target.pose")}
    for what, (T, P, key) in where.items():
        Z = (P @ T[:3, :3].T + T[:3, 3])[:, 2]
        if np.any(~(Z > 0)):
            i = int(np.argmax(~(Z > 0)))
            return key, (f"{what} {i} is behind the fixed camera (Z = {Z[i]:.3g} m); expected "
                         "every point in front of eyetohand.camera (world-from-camera)")
    return None


def _build(setup: Setup) -> EyeToHandLaw:
    return EyeToHandLaw(setup.features, "current", setup.feature.depth_source(setup.depth_mode))


def _params(setup: Setup) -> EyeToHandParams:
    """The parameters `frame` put on the episodes, with the desired image p* (IBVS's)."""
    return setup.episodes.law_params


LAW = LawType(
    name="eye_to_hand", rank=9, build=_build, params=_params, settings=SETTINGS,
    feature_types=("ibvs",), jacobians={"current": Current}, frame=frame,
    min_points=(4, "the end-effector's and the goal's poses need 4 points each"),
    # the end-effector's points' depths in the fixed camera: true, or a constant (one number,
    # or one per end-effector point: `eye_to_hand_problem`)
    depth_modes=("true", "constant"),
    doc="end-point open-loop IBVS: a fixed camera servoes the end-effector's points onto where "
        "the goal's image puts them, L_eth = -L_p Ad(C_T_E) (exercise 7c)")
