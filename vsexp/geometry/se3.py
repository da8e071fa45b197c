"""Batched rigid-body motion on plain arrays.

Poses are homogeneous matrices of shape (..., 4, 4); twists are (..., 6) ordered (v, ω) =
(vx, vy, vz, wx, wy, wz). Compose with `@`. Functions validate nothing: they sit on the hot path,
and the boundary (`poses`, `spec`) checks what users write. Rotation conversions go through
`scipy.spatial.transform.Rotation`, imported where a conversion first runs: scipy's import costs
more than a command such as `vsexp check` takes without it. A large batch of roll-pitch-yaw
rotations is composed by scipy's own arithmetic compiled (`rpy`, `COMPILED_RPY_FROM`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

Array = NDArray[np.float64]


def _from_matrix(R: Array) -> Rotation:
    """scipy Rotation of matrices (M, 3, 3); a non-finite matrix (a failed episode) becomes
    the identity here, and callers put NaN back with `_finite`, so one bad episode never stops
    the batch (scipy's SVD raises on NaN)."""
    from scipy.spatial.transform import Rotation

    finite = np.all(np.isfinite(R), axis=(-2, -1))
    return Rotation.from_matrix(np.where(finite[:, None, None], R, np.eye(3)))


def _finite(x: Array, R: Array) -> Array:
    """x (..., k) with NaN where the rotation R (..., 3, 3) it came from was not finite."""
    return np.where(np.all(np.isfinite(R), axis=(-2, -1))[..., None], x, np.nan)


def from_rt(R: ArrayLike, t: ArrayLike) -> Array:
    """Pose from rotation (..., 3, 3) and translation (..., 3)."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    shape = R.shape[:-2] if R.shape[:-2] == t.shape[:-1] else \
        np.broadcast_shapes(R.shape[:-2], t.shape[:-1])  # (numpy's is slow on a step's path)
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def trans(x: ArrayLike = 0.0, y: ArrayLike = 0.0, z: ArrayLike = 0.0) -> Array:
    """Pure translation; arguments broadcast to a batch."""
    t = np.stack(np.broadcast_arrays(*(np.asarray(c, dtype=float) for c in (x, y, z))), -1)
    return from_rt(np.eye(3), t)


def _rot(axis: str, theta: ArrayLike) -> Array:
    from scipy.spatial.transform import Rotation

    theta = np.asarray(theta, dtype=float)
    R = Rotation.from_euler(axis, theta.reshape(-1)).as_matrix().reshape(*theta.shape, 3, 3)
    return from_rt(R, np.zeros(3))


def rx(theta: ArrayLike) -> Array:
    """Rotation about x by theta (rad)."""
    return _rot("x", theta)


def ry(theta: ArrayLike) -> Array:
    """Rotation about y by theta (rad)."""
    return _rot("y", theta)


def rz(theta: ArrayLike) -> Array:
    """Rotation about z by theta (rad)."""
    return _rot("z", theta)


COMPILED_RPY_FROM = 1 << 17
"""Rotations in one `rpy` call from which they are composed by `kernels.rpy_matrices`, scipy's
arithmetic compiled (the same bits), rather than by scipy (1.5 µs a rotation): where that
saves more than numba's start-up, about 0.4 s the first time a process calls a kernel (a plan
of 10^7 random starts composes them all for its advice)."""


def rpy(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> Array:
    """Roll-pitch-yaw rotation R = Rz(yaw) Ry(pitch) Rx(roll), the toolbox's default order."""
    r, p, y = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (roll, pitch, yaw)))
    angles = np.stack([y, p, r], -1).reshape(-1, 3)
    if len(angles) >= COMPILED_RPY_FROM:
        from vsexp.geometry import kernels

        R = np.empty((len(angles), 3, 3))
        kernels.rpy_matrices(angles, R)
    else:
        from scipy.spatial.transform import Rotation

        R = Rotation.from_euler("ZYX", angles).as_matrix()
    return from_rt(R.reshape(*r.shape, 3, 3), np.zeros(3))


def angle_axis(theta: ArrayLike, axis: ArrayLike) -> Array:
    """Rotation by theta (rad) about a (not necessarily unit) axis (..., 3)."""
    from scipy.spatial.transform import Rotation

    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    rv = np.asarray(theta, dtype=float)[..., None] * axis
    R = Rotation.from_rotvec(rv.reshape(-1, 3)).as_matrix().reshape(*rv.shape[:-1], 3, 3)
    return from_rt(R, np.zeros(3))


def inv(T: ArrayLike) -> Array:
    """Inverse of a rigid motion, exploiting R^-1 = R^T."""
    T = np.asarray(T, dtype=float)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return from_rt(Rt, -(Rt @ T[..., :3, 3:4])[..., 0])


def skew(w: ArrayLike) -> Array:
    """Skew-symmetric matrices (..., 3, 3) of vectors (..., 3): skew(a) @ b = a × b."""
    w = np.asarray(w, dtype=float)
    S = np.zeros((*w.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2] = -w[..., 2], w[..., 1]
    S[..., 1, 0], S[..., 1, 2] = w[..., 2], -w[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -w[..., 1], w[..., 0]
    return S


SMALL_ANGLE = 1e-4
"""rad: below it the rotation coefficients come from their Taylor series, whose first omitted
term (θ⁴/120 relative) is below 1e-18 there, while the closed forms lose digits to
cancellation ((1 - cos θ)/θ² keeps about 8 at θ = 1e-4). `kernels.compose_exp` uses the same."""


def _rotation_coefficients(theta: Array) -> tuple[Array, Array, Array]:
    """sin(θ)/θ, (1-cos θ)/θ², (θ - sin θ)/θ³, with Taylor series near θ = 0."""
    theta = np.asarray(theta, dtype=float)
    small = theta < SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    sin, cos, t2 = np.sin(t), np.cos(t), t * t
    a, b, c = sin / t, (1.0 - cos) / t2, (t - sin) / (t2 * t)
    if np.any(small):
        s2 = theta * theta
        a = np.where(small, 1 - s2 / 6, a)
        b = np.where(small, 0.5 - s2 / 24, b)
        c = np.where(small, 1 / 6 - s2 / 120, c)
    return a, b, c


def exp(twist: ArrayLike) -> Array:
    """SE(3) exponential of a twist (..., 6) = (v, ω): the motion of a unit-time constant velocity.

    R = I + a K + b K² (Rodrigues, K = [ω]×) and t = v + b ω × v + c ω × (ω × v) (the left
    Jacobian applied to v), written entry by entry on contiguous episode vectors: this runs
    every servo step, where scipy's quaternion round trip and 3 × 3 matmuls cost several times
    more.
    """
    twist = np.asarray(twist, dtype=float)
    batch = twist.shape[:-1]
    vx, vy, vz, wx, wy, wz = np.ascontiguousarray(twist.reshape(-1, 6).T)
    xx, yy, zz = wx * wx, wy * wy, wz * wz
    a, b, c = _rotation_coefficients(np.sqrt(xx + yy + zz))
    xy, xz, yz = b * wx * wy, b * wx * wz, b * wy * wz
    ax, ay, az = a * wx, a * wy, a * wz
    # ω × v and ω × (ω × v)
    px, py, pz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx
    qx, qy, qz = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px
    T = np.empty((4, 4, len(vx)))
    T[0] = 1.0 - b * (yy + zz), xy - az, xz + ay, vx + b * px + c * qx
    T[1] = xy + az, 1.0 - b * (xx + zz), yz - ax, vy + b * py + c * qy
    T[2] = xz - ay, yz + ax, 1.0 - b * (xx + yy), vz + b * pz + c * qz
    T[3, :3], T[3, 3] = 0.0, 1.0
    return np.ascontiguousarray(T.transpose(2, 0, 1)).reshape(*batch, 4, 4)


def log(T: ArrayLike, w: ArrayLike | None = None) -> Array:
    """SE(3) logarithm: the twist (..., 6) whose exponential is T (rotation angle in [0, π]).

    `w`, if given, is T's rotation vector already known (`rotvec(T)`).
    """
    T = np.asarray(T, dtype=float)
    w = rotvec(T) if w is None else np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)
    a, b, _ = _rotation_coefficients(theta)
    # V^-1 = I - K/2 + (1 - a / (2 b)) / θ² K², with its series 1/12 near zero
    small = theta < SMALL_ANGLE
    t = np.where(small, 1.0, theta)
    d = np.where(small, 1 / 12 + theta**2 / 720, (1 - a / (2 * b)) / (t * t))
    K = skew(w)
    Vinv = np.eye(3) - 0.5 * K + d[..., None, None] * (K @ K)
    v = (Vinv @ T[..., :3, 3:4])[..., 0]
    return np.concatenate([v, w], axis=-1)


def trnorm(T: ArrayLike) -> Array:
    """Project onto SE(3) as the toolbox's `trnorm` does: n = o × a, o = a × n, columns unit."""
    T = np.asarray(T, dtype=float)
    o, a = T[..., :3, 1], T[..., :3, 2]
    n = np.cross(o, a)
    o = np.cross(a, n)
    R = np.stack([n, o, a], axis=-1)
    R = R / np.linalg.norm(R, axis=-2, keepdims=True)
    return from_rt(R, T[..., :3, 3])


def delta(twist: ArrayLike) -> Array:
    """The toolbox's first-order update `delta2tr`: trnorm(I + [skew(ω) v; 0 0]) ."""
    twist = np.asarray(twist, dtype=float)
    T = from_rt(np.eye(3) + skew(twist[..., 3:]), twist[..., :3])
    return trnorm(T)


def rotvec(T: ArrayLike) -> Array:
    """Rotation vector (..., 3) of the rotation part of poses (..., 4, 4) (angle in [0, π]);
    NaN where the rotation is not finite."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    return _finite(_from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(*T.shape[:-2], 3), R)


def interp(T: ArrayLike, s: ArrayLike, w: ArrayLike | None = None) -> Array:
    """A fraction s of the motion T from the identity: translation s·t, rotation slerp(I, R, s).

    This is the toolbox's `SE3.interp(s)` (translation and rotation interpolated apart), which PBVS
    uses to move a fraction λ of the way to the goal each step. `w`, if given, is `rotvec(T)`
    already computed (PBVS needs it for the log too).
    """
    T = np.asarray(T, dtype=float)
    s = np.asarray(s, dtype=float)[..., None]
    w = rotvec(T) if w is None else np.asarray(w, dtype=float)
    rotation = exp(np.concatenate([np.zeros_like(w), s * w], axis=-1))
    rotation[..., :3, 3] = s * T[..., :3, 3]
    return rotation


def to_xyzrpy(T: ArrayLike) -> Array:
    """(..., 6) translation and roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    T = np.asarray(T, dtype=float)
    batch = T.shape[:-2]
    R = T[..., :3, :3]
    ypr = _from_matrix(R.reshape(-1, 3, 3)).as_euler("ZYX")
    rpy_ = _finite(ypr[:, ::-1].reshape(*batch, 3), R)
    return np.concatenate([T[..., :3, 3], rpy_], axis=-1)


def from_xyzrpy(x: ArrayLike) -> Array:
    """Inverse of `to_xyzrpy`."""
    x = np.asarray(x, dtype=float)
    T = rpy(x[..., 3], x[..., 4], x[..., 5])
    T[..., :3, 3] = x[..., :3]
    return T


def rotation_angle(T: ArrayLike) -> Array:
    """Angle (rad, in [0, π]) of the rotation part, from the trace (clipped for round-off)."""
    T = np.asarray(T, dtype=float)
    c = (np.trace(T[..., :3, :3], axis1=-2, axis2=-1) - 1) / 2
    return np.arccos(np.clip(c, -1.0, 1.0))
