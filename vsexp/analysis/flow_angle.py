"""Sect. 15.2.1, Fig. 15.7 and exercise 2: how alike the flow fields of x-translation and
y-rotation are, against focal length.

The fields are columns one and five of the stacked point Jacobian (Eq. 15.6) over an n × n grid
of image points spread over the image as in `CentralCamera.flowfield`; columns two and four
(y-translation and x-rotation, of opposite sign) are the same pair turned by 90°. Each field is
one vector of 2n² image velocities: the angle between the two vectors (as lines: a sign is a
change of direction of the motion) is 0 when the motions cannot be told apart from the image.
The largest and mean angle between the two flow vectors of one image point are given too. For
a fronto-parallel plane, column one is −f'/Z at every point, so no angle depends on the depth.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from vsexp.analysis import Analysis, camera_settings
from vsexp.analysis.common import angle, grid, jacobian
from vsexp.common.setting import Param

SETTINGS = (
    Param("f", "floats", [2e-3, 3e-3, 4e-3, 6e-3, 8e-3, 12e-3, 16e-3, 20e-3, 30e-3, 50e-3],
            "focal lengths (m), one row each", minimum=0, exclusive_minimum=True),
    *camera_settings(),
    Param("grid", "int", 9, "image points per side of the grid", minimum=2, maximum=200),
)

COLUMNS = {
    "f": "focal length (m)",
    "f_mm": "focal length (mm)",
    "fov_deg": "horizontal field of view (deg)",
    "angle_tx_ry_deg": "angle between the x-translation and y-rotation fields (deg)",
    "angle_ty_rx_deg": "angle between the y-translation and x-rotation fields (deg)",
    "max_point_angle_deg": "largest angle between one point's two flow vectors (deg)",
    "mean_point_angle_deg": "mean angle between one point's two flow vectors (deg)",
}


def compute(settings: dict[str, Any], seed: int, rows: np.ndarray) -> pd.DataFrame:
    """One row per focal length of `rows`; see the module docstring. `seed` is unused."""
    from vsexp.geometry.camera import CentralCamera

    f = np.asarray(settings["f"], dtype=float)[rows]
    cam = CentralCamera(f, settings["rho"], (settings["width"], settings["height"])).batch(len(f))
    uv = np.broadcast_to(grid(settings), (len(f), settings["grid"] ** 2, 2))
    J = jacobian(cam, uv, np.ones(uv.shape[:2]))  # the angles do not depend on the depth
    tx, ty, rx, ry = J[..., 0], J[..., 1], J[..., 3], J[..., 4]
    per_point = np.degrees(angle(tx.reshape(len(f), -1, 2), ry.reshape(len(f), -1, 2)))
    return pd.DataFrame({
        "f": f, "f_mm": f * 1e3,
        "fov_deg": np.degrees(2 * np.arctan(settings["width"] * settings["rho"] / (2 * f))),
        "angle_tx_ry_deg": np.degrees(angle(tx, ry, lines=True)),
        "angle_ty_rx_deg": np.degrees(angle(ty, rx, lines=True)),
        "max_point_angle_deg": per_point.max(axis=1),
        "mean_point_angle_deg": per_point.mean(axis=1),
    })


def figure(table: pd.DataFrame, settings: dict[str, Any]) -> Any:
    """(a) the angles against focal length; (b), (c) the two fields overlaid at the shortest
    and the longest focal length, each normalised to its own longest arrow."""
    from matplotlib.ticker import NullFormatter

    from vsexp.geometry.camera import CentralCamera
    from vsexp.plot import draw

    fig = draw.new_figure(11.2, 3.7)
    a, b, c = fig.subplots(1, 3)
    t = table.sort_values("f")
    a.plot(t["f_mm"], t["angle_tx_ry_deg"], "-o", ms=3.5, label="whole fields: x-trans. vs y-rot.")
    a.plot(t["f_mm"], t["angle_ty_rx_deg"], "--", color="tab:green",
           label="whole fields: y-trans. vs x-rot.")
    a.plot(t["f_mm"], t["max_point_angle_deg"], "-s", ms=3.5, color="tab:orange",
           label="largest at one point")
    a.plot(t["f_mm"], t["mean_point_angle_deg"], "-^", ms=3.5, color="tab:red",
           label="mean over the points")
    a.set_xscale("log")
    a.set_yscale("log")
    ticks = [x for x in (2, 5, 10, 20, 50, 100, 200) if t["f_mm"].min() <= x <= t["f_mm"].max()]
    a.set_xticks(ticks, [f"{x:g}" for x in ticks])
    a.xaxis.set_minor_formatter(NullFormatter())
    a.set_xlabel("focal length f (mm)")
    a.set_ylabel("angle between the flow fields (deg)")
    a.legend(fontsize=7)
    draw.panel_label(a, "a")
    uv = grid(settings)
    w, h = settings["width"], settings["height"]
    for ax, row, letter in ((b, t.iloc[0], "b"), (c, t.iloc[-1], "c")):
        cam = CentralCamera(row["f"], settings["rho"], (w, h))
        _, d_tx = cam.flowfield([1, 0, 0, 0, 0, 0], n=settings["grid"], Z=1.0)
        _, d_ry = cam.flowfield([0, 0, 0, 0, 1, 0], n=settings["grid"], Z=1.0)
        draw.image_plane(ax, w, h, f"f = {row['f_mm']:.3g} mm: field angle "
                         f"{row['angle_tx_ry_deg']:.3g}°")
        spacing = min(w, h) / settings["grid"]
        for d, color, lab in ((d_tx, "tab:blue", "x-translation"),
                              (d_ry, "tab:orange", "y-rotation")):
            s = 0.9 * spacing / np.linalg.norm(d, axis=1).max()
            ax.quiver(uv[:, 0], uv[:, 1], d[:, 0] * s, d[:, 1] * s, angles="xy",
                      scale_units="xy", scale=1.0, width=0.005, color=color, label=lab,
                      alpha=0.8)
        draw.panel_label(ax, letter)
    fig.suptitle("x-translation (blue) and y-rotation (orange) flow fields become parallel as "
                 "f grows")
    return fig


def sentences(table: pd.DataFrame, settings: dict[str, Any]) -> list[str]:
    t = table.sort_values("f")
    lo, hi = t.iloc[0], t.iloc[-1]
    falls = bool(np.all(np.diff(t["angle_tx_ry_deg"].to_numpy()) < 0))
    pair_gap = np.abs(t["angle_tx_ry_deg"] - t["angle_ty_rx_deg"]).max()
    return [
        f"Over a {settings['grid']} × {settings['grid']} grid of image points, the angle "
        f"between the x-translation and y-rotation flow fields is {lo['angle_tx_ry_deg']:.3g}° "
        f"at f = {lo['f_mm']:.3g} mm (a {lo['fov_deg']:.3g}° field of view) and "
        f"{hi['angle_tx_ry_deg']:.3g}° at f = {hi['f_mm']:.3g} mm ({hi['fov_deg']:.3g}°); it "
        + ("falls at every longer focal length" if falls else "does not fall at every step")
        + ": the two motions become harder to tell apart from the image as f grows.",
        f"At one image point the two flow vectors differ by at most "
        f"{lo['max_point_angle_deg']:.3g}° at f = {lo['f_mm']:.3g} mm and "
        f"{hi['max_point_angle_deg']:.3g}° at f = {hi['f_mm']:.3g} mm (a corner of the image); "
        f"the y-translation and x-rotation fields differ from each other by the same angle as "
        f"the first pair to within {pair_gap:.2g}°.",
    ]


def summary(table: pd.DataFrame) -> pd.DataFrame:
    return table.sort_values("f").drop(columns="f")


ANALYSIS = Analysis(
    name="flow_angle", doc=__doc__.split("\n\n")[0], settings=SETTINGS, columns=COLUMNS,
    count=lambda s: len(s["f"]), compute=compute, figure=figure, sentences=sentences,
    summary=summary, axes={"f": "f"})
