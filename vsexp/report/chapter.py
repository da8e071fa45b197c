"""Generators for the data figures of chapter 15 (Figs. 15.4-15.15), one function a figure.

Each generator takes the loaded experiments it registered for and returns a matplotlib figure
laid out like the book's: the same panels, lettered (a), (b), ... Data come from the stored
runs and traces, the desired image points from the runs' star_u, star_v as the engine computed
them (`Experiment.pstar`). What the engine does not store is read from the experiment's
resolved settings, for drawing only: the target's world points (`Experiment.target_points`),
the camera's image size and principal point, the initial pose, and which points the lines of
Fig. 15.14 join (`targets.line_pairs`, as the line feature joins them).
"""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure, SubFigure

from vsexp.common.errors import VsexpError
from vsexp.geometry import se3
from vsexp.plot import draw, episode
from vsexp.report.data import EpisodeId, Experiment, Trace
from vsexp.report.registry import register

PBVS = "ch15_pbvs"
FLOW = "ch15_flowfield"
IBVS = "ch15_ibvs"
DEPTH = "ch15_ibvs_depth"
DEPTHEST = "ch15_ibvs_depthest"
PBVS_WIDE = "ch15_pbvs_wide"
IBVS_WIDE = "ch15_ibvs_wide"
ROTATION = "ch15_ibvs_rotation"
LINES = "ch15_ibvs_lines"
ELLIPSE = "ch15_ibvs_ellipse"

PANEL_W, PANEL_H = 3.6, 3.2  # inches: one book panel, readable at print size


# --- small helpers ---------------------------------------------------------------------------

def _snap(tr: Trace) -> int:
    """The step shown in 'snapshot' figures: a fifth of the way through the run."""
    return max(0, min(len(tr) - 1, len(tr) // 5))


def _paths_panel(ax: Axes, exp: Experiment, ep: EpisodeId, tr: Trace, letter: str, title: str,
                 grow: bool = False) -> None:
    """Image-plane feature paths with ○ initial and ☆ desired, bounds outlined."""
    w, h = exp.image_size(ep)
    pstar = exp.pstar(ep)
    draw.image_plane(ax, w, h, title, extent=np.vstack([tr.uv.reshape(-1, 2), pstar])
                     if grow else None)
    draw.feature_paths(ax, tr.uv, pstar)
    draw.panel_label(ax, letter)
    draw.image_legend(ax)


def _pose_panels(sub: SubFigure, exp: Experiment, ep: EpisodeId, tr: Trace, letter: str,
                 title: str | None = None) -> None:
    """The book's `plot_camera`: position over orientation, sharing the time axis."""
    ax_pos, ax_rot = sub.subplots(2, 1, sharex=True)
    t, xyz, rpy = exp.pose_series(ep, tr)
    draw.camera_pose(ax_pos, ax_rot, t, xyz, rpy)
    draw.panel_label(ax_pos, letter)
    if title:
        ax_pos.set_title(title)


def _find_rotation(exp: Experiment, angle: float) -> EpisodeId:
    """The episode whose initial pose is rotated by `angle` (rad) about the optical axis."""
    for ep in exp.runs["episode_id"]:
        if abs(float(se3.rotation_angle(exp.pose("initial.pose", ep))) - angle) < 1e-6:
            return ep
    raise VsexpError(f"experiment {exp.name!r} has no episode starting at a rotation of "
                     f"{angle:.4g} rad; rerun it from its experiment file")


# --- PBVS: Figs. 15.4, 15.5 ------------------------------------------------------------------

@register("fig15_4", "Snapshot of the PBVS simulation: (a) an external view showing the camera "
          "pose and the features; (b) the camera view of the features on the image plane.",
          needs=(PBVS,))
def fig15_4(pbvs: Experiment) -> Figure:
    ep = pbvs.only_episode()
    tr = pbvs.trace(ep)
    k = _snap(tr)
    _, xyz, rpy = pbvs.pose_series(ep, tr)
    fig = draw.new_figure(2 * PANEL_W + 2.2, 1.45 * PANEL_H + 0.8)
    grid = fig.add_gridspec(1, 2, width_ratios=(1.8, 1))  # the 3-D view larger
    ax3 = fig.add_subplot(grid[0], projection="3d")
    # xyz[k] is the pose at time k (index 0 is the initial pose): where step k's image is taken.
    draw.world_view(ax3, pbvs.target_points(ep), xyz, rpy, min(k, len(xyz) - 1),
                    pbvs.half_fov(ep))
    draw.panel_label(ax3, "a")
    ax = fig.add_subplot(grid[1])
    w, h = pbvs.image_size(ep)
    draw.image_plane(ax, w, h, f"camera view at step {k}")
    for i in range(tr.uv.shape[1]):
        ax.plot(tr.uv[: k + 1, i, 0], tr.uv[: k + 1, i, 1], color=draw.point_color(i), lw=0.8,
                alpha=0.6)
    ax.plot([], [], color="0.5", lw=0.8, label="paths so far")
    draw.polygon(ax, tr.uv[k], "tab:red", label="current features")
    ax.plot(tr.uv[k, :, 0], tr.uv[k, :, 1], "o", color="tab:red", ms=5)
    draw.desired_markers(ax, pbvs.pstar(ep))
    draw.panel_label(ax, "b")
    draw.image_legend(ax)
    return fig


@register("fig15_5", "Results of PBVS simulation: (a) image-plane feature motion, ○ initial and "
          "☆ desired feature location; (b) Cartesian velocity; (c) camera pose.", needs=(PBVS,))
def fig15_5(pbvs: Experiment) -> Figure:
    ep = pbvs.only_episode()
    tr = pbvs.trace(ep)
    fig = draw.new_figure(3 * PANEL_W, PANEL_H + 0.3)
    subs = fig.subfigures(1, 3)
    _paths_panel(subs[0].subplots(), pbvs, ep, tr, "a", "image-plane feature motion")
    ax = subs[1].subplots()
    m = pbvs.moved(ep, tr)
    draw.velocity(ax, tr.step[m], tr.vel[m])
    draw.panel_label(ax, "b")
    _pose_panels(subs[2], pbvs, ep, tr, "c")
    return fig


# --- IBVS: Figs. 15.6, 15.8 ------------------------------------------------------------------

@register("fig15_6", "Two views of a square goal object: the blue shape is the desired view, "
          "the red shape the initial view; ○ features move to ☆ along the arrows.",
          needs=(IBVS,))
def fig15_6(ibvs: Experiment) -> Figure:
    ep = ibvs.only_episode()
    tr = ibvs.trace(ep)
    w, h = ibvs.image_size(ep)
    pstar = ibvs.pstar(ep)
    fig = draw.new_figure(PANEL_W + 0.6, PANEL_H + 0.6)
    ax = fig.add_subplot()
    draw.image_plane(ax, w, h)
    draw.polygon(ax, tr.uv[0], "tab:red", label="initial view")
    draw.polygon(ax, pstar, "tab:blue", label="desired view")
    for p, q in zip(tr.uv[0], pstar, strict=True):
        ax.annotate("", xy=q, xytext=p, arrowprops={"arrowstyle": "->", "color": "0.3",
                                                     "lw": 1.0, "shrinkA": 5, "shrinkB": 7})
    draw.initial_markers(ax, tr.uv[0])
    draw.desired_markers(ax, pstar)
    draw.image_legend(ax)
    return fig


@register("fig15_8", "Results of IBVS simulation: (a) image-plane feature motion, ○ initial and "
          "☆ desired position; (b) spatial velocity components; (c) camera pose; (d) image "
          "Jacobian condition number.", needs=(IBVS,))
def fig15_8(ibvs: Experiment) -> Figure:
    ep = ibvs.only_episode()
    tr = ibvs.trace(ep)
    fig = draw.new_figure(2 * PANEL_W + 0.4, 2 * PANEL_H + 0.4)
    subs = fig.subfigures(2, 2)
    _paths_panel(subs[0, 0].subplots(), ibvs, ep, tr, "a", "image-plane feature motion")
    ax = subs[0, 1].subplots()
    m = ibvs.moved(ep, tr)
    draw.velocity(ax, tr.step[m], tr.vel[m])
    draw.panel_label(ax, "b")
    _pose_panels(subs[1, 0], ibvs, ep, tr, "c")
    ax = subs[1, 1].subplots()
    draw.condition(ax, tr.step[m], tr.jcond[m])
    draw.panel_label(ax, "d")
    return fig


# --- flow fields: Fig. 15.7 a-f ----------------------------------------------------------------

FLOW_PANELS = {  # the camera velocity (by `vsexp.analysis.flowfield.motion_name`), f, title
    "a": ("vx", 8e-3, "x-axis translation"),
    "b": ("wy", 8e-3, "y-axis rotation, f = 8 mm"),
    "c": ("wy", 20e-3, "y-axis rotation, f = 20 mm"),
    "d": ("wy", 4e-3, "y-axis rotation, f = 4 mm"),
    "e": ("vz", 8e-3, "z-axis translation"),
    "f": ("wz", 8e-3, "z-axis rotation"),
}


def _flow_figure(flow: Experiment, letter: str) -> Figure:
    """One panel of Fig. 15.7 from the stored flowfield analysis table (one row a grid point)."""
    from vsexp.analysis.flowfield import panel
    from vsexp.config.study import stored_settings

    motion, f, title = FLOW_PANELS[letter]
    rows = flow.runs[(flow.runs["motion"] == motion) & np.isclose(flow.runs["f"], f)] \
        if "motion" in flow.runs else flow.runs.iloc[:0]
    if rows.empty or rows["config"].nunique() != 1:
        raise VsexpError(f"experiment {flow.name!r}: expected one flow field of {motion} at "
                         f"f = {f * 1e3:g} mm, found {rows['config'].nunique() if len(rows) else 0}"
                         "; rerun experiments/chapter/flowfield.toml with --force")
    fig = draw.new_figure(PANEL_W + 0.3, PANEL_H + 0.4)
    ax = fig.add_subplot()
    panel(ax, rows, stored_settings(flow.manifest)[1], title)
    draw.panel_label(ax, letter)
    return fig


def _register_flow(letter: str) -> None:
    _, _, title = FLOW_PANELS[letter]
    register(f"fig15_7{letter}", f"Image-plane velocity vectors for a canonic camera velocity, "
             f"world points in a fronto-parallel plane: ({letter}) {title}. Vectors are "
             f"normalised within the plot.", needs=(FLOW,))(
        lambda flow, _letter=letter: _flow_figure(flow, _letter))


for _letter in FLOW_PANELS:
    _register_flow(_letter)


# --- depth: Figs. 15.10, 15.11 ---------------------------------------------------------------

@register("fig15_10", "IBVS with constant estimates of point depth: (a, b) image and camera "
          "motion for Z = 1; (c, d) image and camera motion for Z = 10.", needs=(DEPTH,))
def fig15_10(depth: Experiment) -> Figure:
    fig = draw.new_figure(2 * PANEL_W + 0.4, 2 * PANEL_H + 0.6)
    subs = fig.subfigures(2, 2)
    for row, (z, letters) in enumerate(((1.0, "ab"), (10.0, "cd"))):
        ep = depth.episode(controller__depth=z)
        tr = depth.trace(ep)
        _paths_panel(subs[row, 0].subplots(), depth, ep, tr, letters[0],
                     f"image-plane motion, Z = {z:g} m", grow=True)
        _pose_panels(subs[row, 1], depth, ep, tr, letters[1], f"camera motion, Z = {z:g} m")
    return fig


@register("fig15_11", "IBVS with the online depth estimator (Eq. 15.13): (a) feature paths, "
          "numbered; (b) estimated (thick dashed, in the colour of each point's path) and true "
          "(thin black) depth of the four points. The text's estimate \"was initially zero\": "
          "zero itself cannot start the estimator. A depth of 0 makes the Jacobian's "
          "translational columns (f/Z) infinite; an inverse depth of 0 removes them, so no "
          "translation can be commanded (the stacked Jacobian has rank 3) and Eq. 15.13 "
          "never sees the translational flow it estimates from. A positive start works, and "
          "the run starts near zero, at the value marked in (b) (docs/errata.md).",
          needs=(DEPTHEST,))
def fig15_11(est: Experiment) -> Figure:
    ep = est.only_episode()
    tr = est.trace(ep)
    fig = draw.new_figure(2 * PANEL_W + 0.3, PANEL_H + 0.5)
    a, b = fig.subplots(1, 2)
    _paths_panel(a, est, ep, tr, "a", "feature paths", grow=True)
    draw.point_numbers(a, tr.uv[0])
    draw.depths(b, tr.step, tr.z_true, tr.z_est)
    z0 = float(est.value("controller.depth0", ep))
    b.annotate(f"estimate starts at {z0:g} m", (tr.step[0], z0), xytext=(30, 4),
               textcoords="offset points", fontsize=7.5, va="bottom",
               arrowprops={"arrowstyle": "->", "lw": 0.8})
    b.set_title("depth of each point")
    # the estimator's first steps (0.1 m to 3.5 m in three) take a tenth of a linear axis
    b.set_xscale("symlog", linthresh=1, linscale=0.6)
    b.set_xlabel(f"{draw.STEP_LABEL}, logarithmic from 1")
    draw.panel_label(b, "b")
    return fig


# --- performance issues: Figs. 15.12, 15.13 --------------------------------------------------

@register("fig15_12", "Image-plane feature paths from SE3(-2.1, 0, -3)·Rz(5π/4) for (a) PBVS, "
          "whose features leave the image, and (b) IBVS, whose features stay in it.",
          needs=(PBVS_WIDE, IBVS_WIDE))
def fig15_12(pbvs: Experiment, ibvs: Experiment) -> Figure:
    fig = draw.new_figure(2 * PANEL_W + 0.3, PANEL_H + 0.5)
    a, b = fig.subplots(1, 2)
    for ax, exp, letter, title in ((a, pbvs, "a", "PBVS"), (b, ibvs, "b", "IBVS")):
        ep = exp.only_episode()
        _paths_panel(ax, exp, ep, exp.trace(ep), letter, title, grow=True)
    return fig


@register("fig15_13", "IBVS for pure goal rotation about the optical axis: (a, b) for a "
          "rotation of 1 rad, (c, d) for π rad; (a, c) image-plane feature paths, with the "
          "principal point marked +; (b, d) camera position and orientation. At 1 rad the "
          "camera retreats along its optical axis and comes back; at π rad every path runs "
          "straight through the principal point, a singularity, and the camera heads for "
          "negative infinity (each point's goal is the opposite corner of the square, so there "
          "○ and ☆ coincide).", needs=(ROTATION,))
def fig15_13(rot: Experiment) -> Figure:
    fig = draw.new_figure(2 * PANEL_W + 0.4, 2 * PANEL_H + 0.9)
    subs = fig.subfigures(2, 2)
    for row, (angle, label, letters) in enumerate(((1.0, "1 rad", "ab"),
                                                   (np.pi, "π rad", "cd"))):
        ep = _find_rotation(rot, angle)
        tr = rot.trace(ep)
        ax = subs[row, 0].subplots()
        cam = rot.camera(ep)
        draw.principal_point(ax, float(cam.u0), float(cam.v0))
        _paths_panel(ax, rot, ep, tr, letters[0], f"image plane, {label}")
        _pose_panels(subs[row, 1], rot, ep, tr, letters[1], f"camera pose, {label}")
    return fig


# --- other features: Figs. 15.14, 15.15 ------------------------------------------------------

@register("fig15_14", "IBVS using line features: the image plane showing the three current "
          "lines (solid) and the desired lines (dashed).", needs=(LINES,))
def fig15_14(lines: Experiment) -> Figure:
    ep = lines.only_episode()
    tr = lines.trace(ep)
    k = _snap(tr)
    w, h = lines.image_size(ep)
    pstar = lines.pstar(ep)
    fig = draw.new_figure(PANEL_W + 0.6, PANEL_H + 0.6)
    ax = fig.add_subplot()
    draw.image_plane(ax, w, h, f"current lines at step {k}")
    draw.image_legend(ax, episode.lines_panel(ax, tr.uv, pstar, (w, h), k))
    return fig


@register("fig15_15", "IBVS using an ellipse feature and one point: (a) the image plane showing "
          "the current points (solid) and the demanded ones (*); (b) a world view showing the "
          "points and the camera.", needs=(ELLIPSE,))
def fig15_15(ell: Experiment) -> Figure:
    ep = ell.only_episode()
    tr = ell.trace(ep)
    k = _snap(tr)
    w, h = ell.image_size(ep)
    pstar = ell.pstar(ep)
    fig = draw.new_figure(2 * PANEL_W + 2.2, 1.45 * PANEL_H + 0.8)
    grid = fig.add_gridspec(1, 2, width_ratios=(1, 1.8))  # the 3-D view larger
    ax = fig.add_subplot(grid[0])
    draw.image_plane(ax, w, h, f"image plane at step {k}")
    draw.polygon(ax, tr.uv[0], "0.7", label="initial points", lw=1.0)
    draw.polygon(ax, tr.uv[k], "tab:blue", label="current points")
    ax.plot(tr.uv[k, :, 0], tr.uv[k, :, 1], "o", color="tab:blue", ms=3.5)
    ax.plot(tr.uv[k, 0, 0], tr.uv[k, 0, 1], "s", mfc="none", mec="tab:red", ms=8,
            label="point feature")
    ax.plot(pstar[:, 0], pstar[:, 1], "*", color="black", ms=8, linestyle="none",
            label="demanded (*)")
    draw.panel_label(ax, "a")
    draw.image_legend(ax)
    ax3 = fig.add_subplot(grid[1], projection="3d")
    _, xyz, rpy = ell.pose_series(ep, tr)
    draw.world_view(ax3, ell.target_points(ep), xyz, rpy, min(k, len(xyz) - 1),
                    ell.half_fov(ep))
    draw.panel_label(ax3, "b")
    return fig
