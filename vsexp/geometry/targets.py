"""Goal geometry: world points of the objects the camera servoes on.

All constructors return points as rows (N, 3) in the world frame. A `pose` places the object
(its own frame is centred on it, lying in its xy-plane). `goal_points` is the one constructor of
an experiment's target (its `target.*` settings): the engine's batches, the spec's checks, plan's
warnings and the report's drawings all call it. `is_planar` is the one test of planarity.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


DESIRED_POSE = "SE3(0,0,1)"
"""The default `desired.pose`, Cd_T_G: the goal seen from the desired camera, 1 m straight ahead
(the chapter's `pose_d`). Not a world-from-camera pose: SE3(0,0,-1) would put it behind."""


def place(P: Array, pose: ArrayLike | None) -> Array:
    """Points (..., N, 3) given in an object's frame, in the frame where the object sits at
    `pose` (4, 4) or (..., 4, 4): R p + t per point; `P` itself for None."""
    if pose is None:
        return P
    T = np.asarray(pose, dtype=float)
    return P @ np.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]


def goal_points(kind: str, n: int = 2, side: ArrayLike = 0.5, radius: ArrayLike = 0.5,
                points: ArrayLike | None = None, pose: ArrayLike | None = None) -> Array:
    """The target's points, as the engine builds them: the one constructor of `target.*`.

    kind "grid": an n × n `mkgrid` of the given side; "circle": n points of a `circle` of the
    given radius, both centred on the goal frame's origin in its xy-plane; "points": `points`
    (N, 3) as given in the goal frame. `side` and `radius` may be per episode (B,) and `pose`
    (the goal's pose, world-from-goal) (4, 4) or (B, 4, 4); None keeps the goal frame. Returns
    (N, 3), or (B, N, 3) when any of them is batched: the unit shape times the size, so an
    episode's points are the same bits in any batch.
    """
    if kind == "grid":
        unit, size = mkgrid(int(n), 1.0), side
    elif kind == "circle":
        unit, size = circle([0.0, 0.0, 0.0], 1.0, int(n)), radius
    elif kind == "points":
        unit, size = np.asarray(points, dtype=float).reshape(-1, 3), None
    else:
        raise ValueError(f"target.type = {kind!r}; expected 'grid', 'circle' or 'points'")
    batch = np.broadcast_shapes(np.shape(side), np.shape(radius),
                                np.shape(pose)[:-2] if pose is not None else ())
    if size is None:
        P = np.broadcast_to(unit, (*batch, *unit.shape)).copy()
    else:
        P = np.broadcast_to(unit * np.asarray(size, dtype=float)[..., None, None],
                            (*batch, *unit.shape)).copy()
    return place(P, pose)


TARGET_KEYS = ("target.type", "target.n", "target.side", "target.radius", "target.points")


def goal_points_of(params: Mapping[str, Any], pose: ArrayLike | None = None) -> Array:
    """`goal_points` of a parameter set (its `target.*` keys; side and radius may be (B,))."""
    return goal_points(params["target.type"], params["target.n"], params["target.side"],
                       params["target.radius"], params["target.points"], pose)


def mkgrid(n: int, side: float, pose: ArrayLike | None = None) -> Array:
    """An n × n grid of points spanning a square of the given side, in the object's xy-plane.

    Points are ordered as the toolbox orders `mkgrid(2, s)`: (-,-), (-,+), (+,+), (+,-) for n = 2,
    so that consecutive points go round the square.
    """
    c = np.linspace(-side / 2, side / 2, n)
    if n == 2:
        xy = np.array([[c[0], c[0]], [c[0], c[1]], [c[1], c[1]], [c[1], c[0]]])
    else:
        X, Y = np.meshgrid(c, c, indexing="ij")
        xy = np.stack([X.ravel(), Y.ravel()], axis=-1)
    P = np.column_stack([xy, np.zeros(len(xy))])
    return place(P, pose)


def circle(centre: ArrayLike, radius: float, n: int, pose: ArrayLike | None = None) -> Array:
    """n points equally spaced on a circle of the given radius, in a plane z = centre[2]."""
    theta = np.arange(n) * 2 * np.pi / n
    c = np.asarray(centre, dtype=float)
    P = np.column_stack([c[0] + radius * np.cos(theta), c[1] + radius * np.sin(theta),
                         np.full(n, c[2])])
    return place(P, pose)


def line_pairs(n_points: int) -> Array:
    """Index pairs (n, 2) of the lines through consecutive points of a closed set: 0-1, 1-2, ..."""
    i = np.arange(n_points)
    return np.stack([i, (i + 1) % n_points], axis=-1)


PLANAR_TOL = 1e-9
"""Points lie in one plane when their smallest singular value about the centroid is at most
PLANAR_TOL times the largest (or times 1 m, for a set smaller than that), and not on one line
when the middle one exceeds it: far above the round-off of coordinates written to 12 digits
or moved by a pose, far below any real out-of-plane offset (1 nm in a 1 m target)."""


def is_planar(P: ArrayLike, tol: float = PLANAR_TOL) -> bool:
    """Whether points (N, 3), N >= 3, finite and not all on a line, lie in one plane
    (`PLANAR_TOL`): `planes_of` of the one set, so the spec and the engine share one test."""
    P = np.asarray(P, dtype=float).reshape(-1, 3)
    return bool(np.isfinite(planes_of(P[None], tol)[0, 0]))


def transform_plane(plane: ArrayLike, T: ArrayLike) -> Array:
    """A plane (..., 4) = (a, b, c, d) given in frame B, expressed in frame A, where T (..., 4, 4)
    is B's pose in A: n_A = R n_B, d_A = d_B - n_A · t."""
    plane, T = np.asarray(plane, dtype=float), np.asarray(T, dtype=float)
    n = np.einsum("...ij,...j->...i", T[..., :3, :3], plane[..., :3])
    d = plane[..., 3] - np.einsum("...i,...i->...", n, T[..., :3, 3])
    return np.concatenate([n, d[..., None]], axis=-1)


def plane_of(P: ArrayLike) -> Array:
    """Plane (a, b, c, d) with aX + bY + cZ + d = 0 best fitting points (N, 3), normal unit."""
    P = np.asarray(P, dtype=float)
    centroid = P.mean(axis=0)
    _, _, Vt = np.linalg.svd(P - centroid)
    normal = Vt[-1]
    return np.append(normal, -normal @ centroid)


def planes_of(P: ArrayLike, tol: float = PLANAR_TOL) -> Array:
    """The plane (a, b, c, d) of each point set (B, N, 3), as `plane_of` fits it: (B, 4), NaN
    where a set is not planar (`is_planar`) or holds a non-finite point, so that one episode's
    target never decides another's."""
    P = np.asarray(P, dtype=float)
    B, N = P.shape[:2]
    finite = np.all(np.isfinite(P), axis=(1, 2))
    Q = np.where(finite[:, None, None], P, 0.0)  # a stand-in for the SVD, masked below
    centroid = Q.mean(axis=1)
    # the thin SVD: U is (B, N, 3), not (B, N, N) (40,000 points would ask for 12 GiB);
    # for N >= 3 its Vt is the full one (3, 3), the same bits
    _, sv, Vt = np.linalg.svd(Q - centroid[:, None], full_matrices=False)
    if N < 3:  # fewer than three points: no plane (ok is False); the normal's shape kept
        Vt = np.concatenate([Vt, np.zeros((B, 3 - N, 3))], axis=1)
    sv = np.concatenate([sv, np.zeros((B, 3 - sv.shape[1]))], axis=1)  # N < 3: zeros
    scale = tol * np.maximum(sv[:, 0], 1.0)
    ok = finite & (N >= 3) & (sv[:, 1] > scale) & (sv[:, 2] <= scale)
    n = Vt[:, -1]
    d = -(n[:, 0] * centroid[:, 0] + n[:, 1] * centroid[:, 1] + n[:, 2] * centroid[:, 2])
    return np.where(ok[:, None], np.concatenate([n, d[:, None]], axis=1), np.nan)
