"""Sect. 15.2.1 and exercise 3: the null space of the two-point Jacobian, as camera motions.

"For the case of two points the image Jacobian is 4×6 and the null space has two columns. What
camera motions do they correspond to?" With P1, P2 the points in the camera frame and the
camera's velocity (v, ω) moving a world point as Ṗ = −v − ω × P (Eq. 15.1), an image point
stays put when its point moves along its own ray (Ṗ ∥ P). Two motions do that for both points:

- rotation about the line through the two points (the chapter names this one): ω = d, the unit
  vector along P2 − P1, and v = P1 × ω, so neither point moves at all;
- rotation about the axis normal to the plane through the camera centre and both points, which
  passes through the point C of that plane diametrically opposite the camera centre on the circle
  through the centre and both points: ω = n, the unit normal P1 × P2 / |P1 × P2|, and v = C × ω.
  Each point then moves at right angles to P − C, which (Thales) is along its ray: the camera
  centre moves on the circle, seeing the two points under the same angle (the inscribed-angle
  theorem), and turns so that each stays on its ray.

For random point pairs the table checks these against the null space computed from the
Jacobian's SVD: the largest principal angle between the two planes of R⁶ (twists in m/s and
rad/s), and ‖J n‖ / ‖J‖ for each unit motion n.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from vsexp.analysis import Analysis, random_points_settings
from vsexp.analysis.common import RANK_TOL, angle, camera, jacobian, random_points
from vsexp.common.setting import Param

SETTINGS = (
    Param("pairs", "int", 2000, "random point pairs, one row each", minimum=1,
            maximum=1_000_000),
    *random_points_settings(),
)

COLUMNS = {
    "pair": "pair number",
    "u1": "point 1 u (px)", "v1": "point 1 v (px)", "z1": "point 1 depth (m)",
    "u2": "point 2 u (px)", "v2": "point 2 v (px)", "z2": "point 2 depth (m)",
    "separation_deg": "angle between the two points' rays (deg)",
    "rank": "numerical rank of the 4×6 Jacobian",
    "sv_ratio": "smallest over largest non-zero singular value",
    "line_residual": "‖J n‖/‖J‖ for rotation about the line through the points",
    "circle_residual": "‖J n‖/‖J‖ for rotation about the circle's axis",
    "svd_residual": "‖J N‖/‖J‖ for the SVD null space N",
    "angle_deg": "largest principal angle between the SVD null space and the two motions (deg)",
    "between_deg": "angle between the two motions' rotation axes (deg)",
}


def motions(P1: np.ndarray, P2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two null motions (module docstring) as unit twists (B, 6) (v, ω), from camera-frame
    points (B, 3): rotation about the line P1P2, and about the circle's axis."""
    d = P2 - P1
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    line = np.concatenate([np.cross(P1, d), d], axis=-1)
    n = np.cross(P1, P2)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    # C = a P1 + b P2 with (P_i - C) . P_i = 0: the Gram system [P1.P1 P1.P2; P1.P2 P2.P2]
    g11, g12, g22 = (np.sum(x * y, axis=-1) for x, y in ((P1, P1), (P1, P2), (P2, P2)))
    det = g11 * g22 - g12 ** 2
    a, b = (g22 * g11 - g12 * g22) / det, (g11 * g22 - g12 * g11) / det
    C = a[:, None] * P1 + b[:, None] * P2
    circle = np.concatenate([np.cross(C, n), n], axis=-1)
    unit = [m / np.linalg.norm(m, axis=-1, keepdims=True) for m in (line, circle)]
    return unit[0], unit[1]


def draws(settings: dict[str, Any], seed: int) -> tuple[np.ndarray, ...]:
    """Every pair's pixels, depths and camera-frame points, drawn from `seed` in one go (so a
    row's numbers do not depend on which rows are computed)."""
    cam = camera(settings)
    rng = np.random.default_rng([seed, 3])
    return random_points(rng, settings["pairs"], 2, cam, settings["depth_min"],
                         settings["depth_max"])


def compute(settings: dict[str, Any], seed: int, rows: np.ndarray) -> pd.DataFrame:
    uv, Z, P = (x[rows] for x in draws(settings, seed))
    J = jacobian(camera(settings), uv, Z)                        # (B, 4, 6)
    _, s, Vt = np.linalg.svd(J)                                  # s (B, 4), Vt (B, 6, 6)
    N = np.swapaxes(Vt[:, 4:, :], 1, 2)                          # (B, 6, 2): the null space
    line, circle = motions(P[:, 0], P[:, 1])
    A, _ = np.linalg.qr(np.stack([line, circle], axis=-1))       # (B, 6, 2) orthonormal
    # sine of the largest principal angle: the largest singular value of (I - N N^T) A
    off = A - N @ (np.swapaxes(N, 1, 2) @ A)
    sin_max = np.linalg.svd(off, compute_uv=False)[:, 0]
    norm = s[:, 0]
    return pd.DataFrame({
        "pair": rows,
        "u1": uv[:, 0, 0], "v1": uv[:, 0, 1], "z1": Z[:, 0],
        "u2": uv[:, 1, 0], "v2": uv[:, 1, 1], "z2": Z[:, 1],
        "separation_deg": np.degrees(angle(P[:, 0], P[:, 1])),
        "rank": np.sum(s > RANK_TOL * norm[:, None], axis=1),
        "sv_ratio": s[:, 3] / norm,
        "line_residual": np.linalg.norm(J @ line[..., None], axis=(1, 2)) / norm,
        "circle_residual": np.linalg.norm(J @ circle[..., None], axis=(1, 2)) / norm,
        "svd_residual": np.linalg.norm(J @ N, axis=(1, 2)) / norm,
        "angle_deg": np.degrees(np.arcsin(np.minimum(sin_max, 1.0))),
        "between_deg": np.degrees(angle(line[:, 3:], circle[:, 3:])),
    })


FLOOR = 1e-18  # zeros drawn on a log axis


def _sketch(ax: Any, row: pd.Series, settings: dict[str, Any]) -> None:
    """One pair in the plane through the camera centre O and both points: the rays, the line
    P1P2 (the first motion's axis), the circle through O, P1, P2 and the point C opposite O,
    where the second motion's axis pierces the plane."""
    from vsexp.analysis.common import camera as make_camera

    cam = make_camera(settings)
    uv = np.array([[row["u1"], row["v1"]], [row["u2"], row["v2"]]])
    xy = cam.normalized(uv)
    P = np.c_[xy, np.ones(2)] * np.array([row["z1"], row["z2"]])[:, None]
    e1 = P[0] / np.linalg.norm(P[0])
    e2 = P[1] - (P[1] @ e1) * e1
    e2 /= np.linalg.norm(e2)
    p = P @ np.c_[e1, e2]                                       # (2, 2) in-plane coordinates
    g = p @ p.T
    ab = np.linalg.solve(g, np.diag(g))
    c = ab @ p                                                  # the point opposite O
    t = np.linspace(0, 2 * np.pi, 200)
    r = np.linalg.norm(c) / 2
    ax.plot(c[0] / 2 + r * np.cos(t), c[1] / 2 + r * np.sin(t), color="0.6", lw=1,
            label="circle through O, P1, P2")
    for q, name in zip(p, ("P1", "P2"), strict=True):
        ax.plot([0, q[0]], [0, q[1]], color="0.3", lw=0.8)
        ax.annotate(name, q, textcoords="offset points", xytext=(4, 4), fontsize=8)
    d = p[1] - p[0]
    ends = np.array([p[0] - 0.3 * d, p[1] + 0.3 * d])
    ax.plot(ends[:, 0], ends[:, 1], "--", color="tab:blue", lw=1.6,
            label="axis 1: the line P1P2")
    ax.plot(*c, "o", color="tab:orange", ms=7, mfc="white", mew=1.6)
    ax.plot(*c, ".", color="tab:orange", ms=4, label="axis 2: normal to the plane at C")
    ax.annotate("C", c, textcoords="offset points", xytext=(5, -10), fontsize=8)
    ax.plot(0, 0, "k^", ms=6, label="camera centre O")
    tangent = np.array([-c[1], c[0]]) / np.linalg.norm(c) * 0.25 * r
    ax.annotate("", tangent, (0, 0), arrowprops={"arrowstyle": "->", "color": "tab:orange"})
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("along the ray to P1 (m)")
    ax.set_ylabel("in the plane O, P1, P2 (m)")
    ax.set_title(f"pair {int(row['pair'])}: the two motions' axes", fontsize=8)
    ax.legend(fontsize=6.5, loc="best")


def figure(table: pd.DataFrame, settings: dict[str, Any]) -> Any:
    """(a) the residuals of the two motions and of the SVD null space, as histograms;
    (b) the largest principal angle against the separation of the points' rays; (c) the two
    motions' axes for the pair of median ray separation."""
    from vsexp.plot import draw

    fig = draw.new_figure(13.0, 3.9)
    a, b, c = fig.subplots(1, 3)
    cols = (("line_residual", "rotation about the line P1P2"),
            ("circle_residual", "rotation about the circle's axis"),
            ("svd_residual", "SVD null space"))
    logs = {c: np.log10(np.maximum(table[c].to_numpy(), FLOOR)) for c, _ in cols}
    lo = min(v.min() for v in logs.values())
    hi = max(v.max() for v in logs.values())
    bins = np.linspace(np.floor(lo), np.ceil(hi) + 1e-9, 40)
    for col, lab in cols:
        a.hist(logs[col], bins=bins, histtype="step", lw=1.4, label=lab)
    a.set_xlabel("log10 ‖J n‖ / ‖J‖")
    a.set_ylabel("point pairs")
    a.legend(fontsize=7, loc="upper left")
    draw.panel_label(a, "a")
    sc = b.scatter(table["separation_deg"], np.maximum(table["angle_deg"], FLOOR), s=6,
                   c=np.log10(table["sv_ratio"]), cmap="viridis")
    fig.colorbar(sc, ax=b, label="log10 σ4/σ1 of J")
    b.set_yscale("log")
    b.set_xlabel("angle between the two rays (deg)")
    b.set_ylabel("largest principal angle (deg)")
    b.set_title("SVD null space against the two motions", fontsize=8)
    draw.panel_label(b, "b")
    median = table.iloc[(table["separation_deg"] - table["separation_deg"].median()).abs()
                        .to_numpy().argmin()]
    _sketch(c, median, settings)
    draw.panel_label(c, "c")
    fig.suptitle(f"Two-point Jacobian: its null space is two rotations "
                 f"({len(table)} random pairs)")
    return fig


def sentences(table: pd.DataFrame, settings: dict[str, Any]) -> list[str]:
    ranks = sorted(set(table["rank"].astype(int)))
    return [
        f"For {len(table)} random pairs of points (pixels uniform over the image, depths in "
        f"[{settings['depth_min']:g}, {settings['depth_max']:g}] m) the 4×6 Jacobian has rank "
        + " or ".join(map(str, ranks)) + ", so its null space has "
        + " or ".join(str(6 - r) for r in ranks) + " columns.",
        ("They are" if _answered(table) else "The answer's motions do not span them all; "
         "it names") + " two rotations: about the line through the two points, and about the axis "
        "normal to the plane through the camera centre and both points that passes through the "
        "point diametrically opposite the camera centre on the circle through the centre and "
        "both points (the centre moves on that circle, seeing the points under a constant "
        "angle, and turns to keep each on its ray).",
        f"Each moves the image by at most {table['line_residual'].max():.2g} and "
        f"{table['circle_residual'].max():.2g} of ‖J‖, and the null space computed from the SVD "
        f"is at most {table['angle_deg'].max():.2g}° from the plane they span (median "
        f"{table['angle_deg'].median():.2g}°); their rotation axes are at right angles to "
        f"within {np.abs(table['between_deg'] - 90).max():.2g}°.",
    ]


ANSWERED = 1e-9  # residuals (of ‖J‖) and principal angles (deg) below this are rounding


def _answered(table: pd.DataFrame) -> bool:
    """Whether the two rotations are the null space in every stored pair, to rounding."""
    worst = table[["line_residual", "circle_residual", "angle_deg"]].to_numpy().max()
    return bool((table["rank"] == 4).all() and worst < ANSWERED)


def summary(table: pd.DataFrame) -> pd.DataFrame:
    cols = ["separation_deg", "rank", "sv_ratio", "line_residual", "circle_residual",
            "svd_residual", "angle_deg"]
    return table[cols].agg(["min", "median", "max"]).T.reset_index(names="column")


def _check(settings: dict[str, Any]) -> tuple[str, str] | None:
    if settings["depth_min"] > settings["depth_max"]:
        return "depth_min", (f"got {settings['depth_min']:g} > depth_max "
                             f"{settings['depth_max']:g}; expected depth_min <= depth_max")
    return None


ANALYSIS = Analysis(
    name="nullspace", doc=__doc__.split("\n\n")[0], settings=SETTINGS, columns=COLUMNS,
    count=lambda s: s["pairs"], compute=compute, figure=figure, sentences=sentences,
    summary=summary, check=_check)
