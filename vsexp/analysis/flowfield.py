"""Sect. 15.2.1, Fig. 15.7 and exercise 2: the optical flow field of a camera velocity.

The image velocity of a point is L·v (Eq. 15.6, `geometry.camera.point_jacobian`, whose matrix the
tests prove against finite differences of the projection), evaluated for every configuration:
each camera velocity of `velocity`, each focal length of `f` and each depth of `depth` (their
product, in that order), at an n × n grid of image points spread over the image as in
`CentralCamera.flowfield`, all on a fronto-parallel plane at that depth. One row per grid point
and configuration: where the point is, its flow (du, dv) in pixels per unit time, its speed, the
flow's direction, and the angle between the flow and the ray out of the principal point (0 where
a motion radiates from it, 90° where it turns the points about it).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from vsexp.analysis import Analysis, camera_settings
from vsexp.analysis.common import angle, grid, jacobian
from vsexp.common.setting import Param
from vsexp.geometry.camera import FLOWFIELD_DEPTH

AXES = ("vx", "vy", "vz", "wx", "wy", "wz")
RADIAL_TOL = 1e-6  # deg: a field this close to 0 (90) everywhere radiates (turns); rounding
# of the Jacobian's products leaves about 1e-12 deg, a real tangential part far more

SETTINGS = (
    Param("velocity", "vectors", [[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]],
            "camera velocities (vx, vy, vz, wx, wy, wz), m and rad per unit time, "
            "one configuration each", length=6, max_length=24),
    Param("f", "floats", [8e-3], "focal lengths (m), one configuration each", minimum=0,
            exclusive_minimum=True, max_length=24),
    *camera_settings(),
    Param("depth", "floats", [FLOWFIELD_DEPTH], "depths of the fronto-parallel plane (m), one "
            "configuration each", minimum=0, exclusive_minimum=True, max_length=24),
    Param("grid", "int", 9, "image points per side of the grid", minimum=2, maximum=200),
)

COLUMNS = {
    "config": "configuration: its position in the product velocity × f × depth",
    "motion": "the camera velocity, named by its non-zero components (vx+wz: x-translation "
              "and z-rotation at unit rate)",
    "f": "focal length (m)",
    "f_mm": "focal length (mm)",
    "depth": "depth of the plane (m)",
    "point": "the grid point: its position in the grid, row by row from the top left",
    "u": "the point's pixel column",
    "v": "the point's pixel row",
    "du": "image velocity along u (px per unit time)",
    "dv": "image velocity along v (px per unit time)",
    "speed": "length of the image velocity (px per unit time)",
    "direction_deg": "direction of the image velocity, atan2(dv, du) in [0, 360) (deg; "
                     "u right, v down: 180 is to the left)",
    "radial_deg": "angle between the image velocity and the ray from the principal point "
                  "out through the point (deg; 0 radiating, 90 turning about it; NaN at the "
                  "principal point or where the point does not move)",
}


def motion_name(velocity: list[float]) -> str:
    """A velocity (6,) by its non-zero components: [1, 0, 1, 0, 0, 0] -> "vx+vz",
    [0, 0, 0, 0, -2, 0] -> "-2wy", zero -> "0"."""
    parts = []
    for c, name in zip(velocity, AXES, strict=True):
        if c == 0:
            continue
        coefficient = "" if c == 1 else "-" if c == -1 else f"{c:g}"
        parts.append(("+" if parts and c > 0 else "") + coefficient + name)
    return "".join(parts) or "0"


def configurations(settings: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Velocity (C, 6), focal length (C,) and depth (C,) of each configuration, in the order
    of the product velocity × f × depth."""
    nv, nf, nz = len(settings["velocity"]), len(settings["f"]), len(settings["depth"])
    iv, jf, kz = np.meshgrid(np.arange(nv), np.arange(nf), np.arange(nz), indexing="ij")
    return (np.asarray(settings["velocity"], dtype=float)[iv.ravel()],
            np.asarray(settings["f"], dtype=float)[jf.ravel()],
            np.asarray(settings["depth"], dtype=float)[kz.ravel()])


def count(settings: dict[str, Any]) -> int:
    return (len(settings["velocity"]) * len(settings["f"]) * len(settings["depth"])
            * settings["grid"] ** 2)


def compute(settings: dict[str, Any], seed: int, rows: np.ndarray) -> pd.DataFrame:
    """The rows `rows` of the table (module docstring); `seed` is unused. Each row is one point
    seen by its own camera, so a row's numbers do not depend on which others are computed."""
    from vsexp.geometry.camera import CentralCamera

    velocity, f, depth = configurations(settings)
    m = settings["grid"] ** 2
    config, point = rows // m, rows % m
    uv = grid(settings)[point]
    w, h = settings["width"], settings["height"]
    cam = CentralCamera(f[config], settings["rho"], (w, h)).batch(len(rows))
    J = jacobian(cam, uv[:, None, :], depth[config][:, None])  # (B, 2, 6)
    flow = np.einsum("bij,bj->bi", J, velocity[config])
    du, dv = flow[:, 0], flow[:, 1]
    speed = np.hypot(du, dv)
    out = uv - np.stack([cam.u0, cam.v0], axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        radial = np.degrees(angle(flow, out))
    radial[(speed == 0) | ~np.any(out != 0, axis=1)] = np.nan
    names = [motion_name(list(v)) for v in settings["velocity"]]
    nf, nz = len(settings["f"]), len(settings["depth"])
    return pd.DataFrame({
        "config": config.astype(np.int64),
        "motion": [names[c // (nf * nz)] for c in config],
        "f": f[config], "f_mm": f[config] * 1e3, "depth": depth[config],
        "point": point.astype(np.int64), "u": uv[:, 0], "v": uv[:, 1], "du": du, "dv": dv,
        "speed": speed, "direction_deg": np.degrees(np.arctan2(dv, du)) % 360.0,
        "radial_deg": radial,
    })


def check(settings: dict[str, Any]) -> tuple[str, str] | None:
    names = [motion_name(v) for v in settings["velocity"]]
    for key, values in (("velocity", names), ("f", settings["f"]),
                        ("depth", settings["depth"])):
        if len(set(values)) < len(values):
            return key, f"a value is listed twice in {values}; expected each once"
    return None


def axis_values(settings: dict[str, Any]) -> dict[str, list[Any]]:
    """The columns `[expect]` may group by and restrict to, with their values."""
    return {"motion": [motion_name(v) for v in settings["velocity"]],
            "f": list(settings["f"]), "depth": list(settings["depth"])}


def panel(ax: Any, rows: pd.DataFrame, settings: dict[str, Any], title: str) -> None:
    """One configuration's field (Fig. 15.7's look): arrows normalised within the panel, the
    principal point marked, and the longest arrow's speed in the title."""
    from vsexp.plot import draw

    uv = rows[["u", "v"]].to_numpy(dtype=float)
    duv = rows[["du", "dv"]].to_numpy(dtype=float)
    draw.flow(ax, uv, duv, settings["width"], settings["height"], title)
    draw.principal_point(ax, settings["width"] / 2, settings["height"] / 2)


def _title(row: pd.Series, varies: dict[str, bool]) -> str:
    parts = [str(row["motion"])]
    if varies["f"]:
        parts.append(f"f = {row['f_mm']:g} mm")
    if varies["depth"]:
        parts.append(f"Z = {row['depth']:g} m")
    return ", ".join(parts) + f"\nlongest arrow {row['longest']:.3g} px/step"


def figure(table: pd.DataFrame, settings: dict[str, Any]) -> Any:
    """Every configuration's field: one row of panels per velocity, one panel per focal length
    and depth, lettered in reading order."""
    from vsexp.plot import draw

    longest = table.groupby("config")["speed"].max().rename("longest")
    configs = table.drop_duplicates("config").set_index("config").join(longest)
    motions = list(dict.fromkeys(configs["motion"]))
    per_row = max(int((configs["motion"] == m).sum()) for m in motions)
    varies = {"f": configs["f"].nunique() > 1, "depth": configs["depth"].nunique() > 1}
    fig = draw.new_figure(3.4 * per_row + 0.2, 3.7 * len(motions) + 0.5)
    axes = np.atleast_2d(fig.subplots(len(motions), per_row, squeeze=False))
    letters = iter("abcdefghijklmnopqrstuvwxyz" * 4)
    for r, m in enumerate(motions):
        mine = configs[configs["motion"] == m]
        for c in range(per_row):
            ax = axes[r, c]
            if c >= len(mine):
                ax.set_visible(False)
                continue
            row = mine.iloc[c]
            panel(ax, table[table["config"] == mine.index[c]], settings, _title(row, varies))
            draw.panel_label(ax, next(letters))
    fig.suptitle("Image-plane velocity of a grid of points on a fronto-parallel plane "
                 "(arrows normalised within each panel)")
    return fig


def sentences(table: pd.DataFrame, settings: dict[str, Any]) -> list[str]:
    by = summary(table)
    n = settings["grid"]
    out = [f"{len(by)} flow fields over a {n} × {n} grid of image points, each field the image "
           "Jacobian (Eq. 15.6) times one camera velocity."]
    for _, r in by.iterrows():
        shape = ("; it radiates from the principal point" if r["max_radial_deg"] < RADIAL_TOL
                 else "; it turns the points about the principal point"
                 if max(abs(r["min_radial_deg"] - 90), abs(r["max_radial_deg"] - 90)) < RADIAL_TOL
                 else "")
        out.append(f"{r['motion']} at f = {r['f_mm']:g} mm, Z = {r['depth']:g} m: the longest "
                   f"arrow is {r['max_speed']:.3g} px per unit time, the shortest "
                   f"{r['min_speed']:.3g}{shape}.")
    return out


def summary(table: pd.DataFrame) -> pd.DataFrame:
    """One row per configuration: its speeds and the spread of its directions."""
    g = table.groupby("config", sort=True)
    first = g[["motion", "f_mm", "depth"]].first()
    return pd.DataFrame({
        "motion": first["motion"], "f_mm": first["f_mm"], "depth": first["depth"],
        "min_speed": g["speed"].min(), "max_speed": g["speed"].max(),
        "min_direction_deg": g["direction_deg"].min(),
        "max_direction_deg": g["direction_deg"].max(),
        "min_radial_deg": g["radial_deg"].min(), "max_radial_deg": g["radial_deg"].max(),
    }).reset_index(drop=True)


ANALYSIS = Analysis(
    name="flowfield", doc=__doc__.split("\n\n")[0], settings=SETTINGS, columns=COLUMNS,
    count=count, compute=compute, figure=figure, sentences=sentences, summary=summary,
    axis_values=axis_values, check=check)
