"""Plotting primitives shared by the chapter's figures: image planes, time series, 3-D views.

Each function draws on an axes it is given, so a figure generator only arranges panels and
chooses data. Every plot carries axis labels with units; image planes are drawn as the camera
sees them (v down) with the image bounds outlined, initial features as ○ and desired as ☆.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from vsexp.geometry import se3

STYLE: dict[str, object] = {
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 9,
    "legend.fontsize": 7.5,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "lines.linewidth": 1.4,
    "savefig.dpi": 150,
    "figure.dpi": 100,
}

VEL_LABELS = ("$v_x$", "$v_y$", "$v_z$", r"$\omega_x$", r"$\omega_y$", r"$\omega_z$")
POS_LABELS = ("x", "y", "z")
RPY_LABELS = ("roll", "pitch", "yaw")
POINT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple",
                "tab:brown", "tab:pink", "tab:gray", "tab:olive", "tab:cyan")
STEP_LABEL = "time (steps)"
# Lines that may coincide (x = y, roll = pitch = 0) differ in style and width as well as in
# colour, the wider drawn first, so a line hidden under another still shows at its edges.
TRACE_STYLES = (("-", 2.6), ("--", 1.8), (":", 1.5))
VEL_STYLES = (("-", 2.6), ("--", 1.8), (":", 1.5), ("-.", 2.2), ((0, (5, 1.5, 1, 1.5, 1, 1.5)),
                                                                1.6), ((0, (1, 1)), 1.3))


def point_color(i: int) -> str:
    """Colour of the i-th feature point, the same in every panel of a figure."""
    return POINT_COLORS[i % len(POINT_COLORS)]


def panel_label(ax: Axes, letter: str) -> None:
    """Write the book's panel letter (a, b, ...) in bold above the axes' top-left corner."""
    ax.set_title(f"({letter})", loc="left", fontweight="bold")


def image_plane(ax: Axes, width: int, height: int, title: str | None = None,
                extent: np.ndarray | None = None) -> None:
    """Set `ax` up as a camera image: pixel axes, v increasing downward, bounds outlined.

    extent: optional (M, 2) pixel coordinates that must stay visible (features that left the
    image); the view grows to include them and the true bounds stay drawn as a rectangle.
    """
    lo = np.array([0.0, 0.0])
    hi = np.array([float(width), float(height)])
    if extent is not None and np.size(extent):
        pts = np.asarray(extent, dtype=float).reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts):
            lo = np.minimum(lo, pts.min(axis=0))
            hi = np.maximum(hi, pts.max(axis=0))
    pad = 0.04 * (hi - lo)
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(hi[1] + pad[1], lo[1] - pad[1])
    ax.set_aspect("equal", adjustable="box")
    ax.add_patch(Rectangle((0, 0), width, height, fill=False, edgecolor="black", lw=1.2,
                           zorder=1, label="image bounds"))
    ax.set_xlabel("u (pixels)")
    ax.set_ylabel("v (pixels)")
    if title:
        ax.set_title(title)


def image_legend(ax: Axes, extra: Sequence = ()) -> None:
    """Legend of an image-plane panel, below the axes so it never hides a feature; `extra`:
    proxy artists (with labels) for entries that stand for several drawn lines."""
    handles, labels = ax.get_legend_handles_labels()
    handles = [*handles, *extra]
    labels = [*labels, *(h.get_label() for h in extra)]
    wide = max((len(t) for t in labels), default=0) > 16  # long entries: two columns fit
    ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.17),
              ncol=min(2 if wide else 3, max(1, len(labels))), frameon=False,
              handlelength=1.6, columnspacing=1.0)


def feature_paths(ax: Axes, uv: np.ndarray, pstar: np.ndarray | None = None,
                  linestyle: str = "-", label: str | None = "feature path") -> None:
    """Draw each point's image path, ○ where it starts and ☆ at its desired position.

    uv: (K, N, 2) pixel coordinates over K steps; pstar: (N, 2) desired pixels or None.
    """
    uv = np.asarray(uv, dtype=float)
    for i in range(uv.shape[1]):
        ax.plot(uv[:, i, 0], uv[:, i, 1], linestyle, color=point_color(i), lw=1.2, zorder=2)
    if label:  # one neutral legend entry for the paths of all the points
        ax.plot([], [], linestyle, color="0.35", lw=1.2, label=label)
    initial_markers(ax, uv[0])
    if pstar is not None:
        desired_markers(ax, pstar)


def initial_markers(ax: Axes, uv0: np.ndarray, label: str = "initial") -> None:
    """Mark initial feature positions (N, 2) with hollow circles."""
    uv0 = np.asarray(uv0, dtype=float).reshape(-1, 2)
    ax.plot(uv0[:, 0], uv0[:, 1], "o", ms=7, mfc="none", mec="black", mew=1.2,
            linestyle="none", label=label, zorder=4)


def desired_markers(ax: Axes, pstar: np.ndarray, label: str = "desired",
                    colored: bool = False) -> None:
    """Mark desired feature positions (N, 2) with hollow stars; `colored`: each star in its
    point's colour (the colour of its path), so which point should end where is visible."""
    pstar = np.asarray(pstar, dtype=float).reshape(-1, 2)
    if not colored:
        ax.plot(pstar[:, 0], pstar[:, 1], "*", ms=11, mfc="none", mec="black", mew=1.0,
                linestyle="none", label=label, zorder=4)
        return
    for i, (u, v) in enumerate(pstar):
        ax.plot([u], [v], "*", ms=12, mfc="none", mec=point_color(i), mew=1.6,
                linestyle="none", zorder=4)
    ax.plot([], [], "*", ms=11, mfc="none", mec="black", mew=1.0, linestyle="none",
            label=f"{label} (point's colour)")


def point_order_outline(ax: Axes, uv: np.ndarray, color: str = "0.35",
                        label: str | None = "desired, in point order") -> None:
    """The closed outline through points (N, 2) in their index order, dashed: a desired view
    whose points are swapped draws a crossed polygon, where `polygon` would hide the swap."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    loop = uv[np.r_[np.arange(len(uv)), 0]]
    ax.plot(loop[:, 0], loop[:, 1], "--", color=color, lw=1.0, label=label, zorder=1.5)


def polygon(ax: Axes, uv: np.ndarray, color: str, label: str | None = None,
            linestyle: str = "-", lw: float = 1.6) -> None:
    """Draw the closed outline through points (N, 2), ordered by angle about their centroid.

    Ordering by angle makes the outline of a convex target (a grid's square, a circle) correct
    whatever order the target generator listed its points in.
    """
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    c = uv.mean(axis=0)
    order = np.argsort(np.arctan2(uv[:, 1] - c[1], uv[:, 0] - c[0]))
    loop = uv[np.r_[order, order[:1]]]
    ax.plot(loop[:, 0], loop[:, 1], linestyle, color=color, lw=lw, label=label, zorder=3)


def image_line(ax: Axes, p1: np.ndarray, p2: np.ndarray, width: int, height: int, color: str,
               linestyle: str = "-", label: str | None = None) -> None:
    """Draw the infinite image line through pixels p1 and p2, clipped to the image bounds."""
    p1 = np.asarray(p1, dtype=float)
    d = np.asarray(p2, dtype=float) - p1
    n = np.linalg.norm(d)
    if not np.isfinite(n) or n == 0:
        return
    d = d / n
    span = 4.0 * max(width, height)
    t = np.array([-span, span])
    seg = p1[None, :] + t[:, None] * d[None, :]
    # Liang-Barsky clip of the long segment to the image rectangle.
    lo, hi = 0.0, 1.0
    delta = seg[1] - seg[0]
    for k, bound in ((0, width), (1, height)):
        for p, q in ((-delta[k], seg[0, k]), (delta[k], bound - seg[0, k])):
            if p == 0:
                if q < 0:
                    return
                continue
            r = q / p
            if p < 0:
                lo = max(lo, r)
            else:
                hi = min(hi, r)
    if lo > hi:
        return
    a, b = seg[0] + lo * delta, seg[0] + hi * delta
    ax.plot([a[0], b[0]], [a[1], b[1]], linestyle, color=color, lw=1.6, label=label, zorder=3)


def velocity(ax: Axes, t: np.ndarray, vel: np.ndarray) -> None:
    """Plot the six spatial-velocity components (K, 6) against time, one legend entry each."""
    vel = np.asarray(vel, dtype=float)
    for j, (style, lw) in enumerate(VEL_STYLES):
        ax.plot(t, vel[:, j], linestyle=style, lw=lw, color=POINT_COLORS[j],
                label=VEL_LABELS[j])
    ax.set_xlabel(STEP_LABEL)
    ax.set_ylabel("velocity (m/step, rad/step)")
    ax.legend(loc="best", ncol=2)


def camera_pose(ax_pos: Axes, ax_rot: Axes, t: np.ndarray, xyz: np.ndarray,
                rpy: np.ndarray) -> None:
    """Plot camera position (K, 3) and roll-pitch-yaw angles (K, 3) on two stacked axes."""
    for j, (style, lw) in enumerate(TRACE_STYLES):
        ax_pos.plot(t, xyz[:, j], linestyle=style, lw=lw, color=POINT_COLORS[j],
                    label=POS_LABELS[j])
        ax_rot.plot(t, rpy[:, j], linestyle=style, lw=lw, color=POINT_COLORS[j],
                    label=RPY_LABELS[j])
    ax_pos.set_ylabel("position (m)")
    ax_rot.set_ylabel("orientation (rad)")
    ax_rot.set_xlabel(STEP_LABEL)
    ax_pos.tick_params(labelbottom=False)
    ax_pos.legend(loc="best", ncol=3)
    ax_rot.legend(loc="best", ncol=3)


def condition(ax: Axes, t: np.ndarray, jcond: np.ndarray) -> None:
    """Plot the image Jacobian's condition number against time."""
    ax.plot(t, jcond, color="tab:blue", label="cond(J)")
    ax.set_xlabel(STEP_LABEL)
    ax.set_ylabel("Jacobian condition number")
    ax.legend(loc="best")


def depths(ax: Axes, t: np.ndarray, z_true: np.ndarray, z_est: np.ndarray) -> None:
    """Plot true and estimated depth of each point (K, N) against time, apart at print size.

    The truth is a thin black line, drawn on top; each estimate a thick dashed line in its
    point's colour (the colour of its path in the image panels), so where an estimate tracks
    the truth both stay visible.
    """
    for i in range(z_true.shape[1]):
        ax.plot(t, z_est[:, i], "--", color=point_color(i), lw=2.4, zorder=2,
                label=f"estimate, point {i + 1}")
    for i in range(z_true.shape[1]):
        ax.plot(t, z_true[:, i], "-", color="black", lw=0.8, zorder=3,
                label="true depth" if i == 0 else "_nolegend_")
    ax.set_xlabel(STEP_LABEL)
    ax.set_ylabel("depth (m)")
    ax.legend(loc="best")


def point_numbers(ax: Axes, uv0: np.ndarray) -> None:
    """Number the points 1..N beside their initial positions (N, 2), in their colours, so a
    panel that plots per-point quantities can name them."""
    for i, (u, v) in enumerate(np.asarray(uv0, dtype=float).reshape(-1, 2)):
        ax.annotate(str(i + 1), (u, v), xytext=(6, 6), textcoords="offset points",
                    color=point_color(i), fontsize=8, fontweight="bold", zorder=5)


def principal_point(ax: Axes, u0: float, v0: float) -> None:
    """Mark the principal point (u0, v0) with a plus sign."""
    ax.plot([u0], [v0], "+", ms=12, mew=1.6, color="black", linestyle="none",
            label="principal point", zorder=5)


def flow(ax: Axes, uv: np.ndarray, duv: np.ndarray, width: int, height: int,
         title: str | None = None) -> None:
    """Quiver of image-plane velocities duv (M, 2) at pixels uv (M, 2), normalised per plot.

    As in the book, arrows have the correct relative scale within one plot: the longest is
    scaled to about one grid spacing, so plots of different motions are not comparable.
    """
    uv = np.asarray(uv, dtype=float)
    duv = np.asarray(duv, dtype=float)
    image_plane(ax, width, height, title)
    mag = np.linalg.norm(duv, axis=1)
    big = np.nanmax(mag) if np.any(np.isfinite(mag)) else 0.0
    n = max(2.0, np.sqrt(len(uv)))
    spacing = min(width, height) / n
    scale = 0.9 * spacing / big if big > 0 else 1.0
    ax.quiver(uv[:, 0], uv[:, 1], duv[:, 0] * scale, duv[:, 1] * scale, angles="xy",
              scale_units="xy", scale=1.0, width=0.004, color="tab:blue", zorder=3,
              label="image-plane velocity")
    ax.plot(uv[:, 0], uv[:, 1], ".", color="black", ms=3, zorder=4, label="world point")


def frustum(ax: Axes, position: np.ndarray, rpy: np.ndarray, half_fov: tuple[float, float],
            color: str, depth: float = 0.4, label: str | None = None) -> None:
    """Draw a camera in a 3-D axes as a pyramid from its centre along its optical axis (z).

    half_fov: tangents of the half field of view in x and y, from the camera intrinsics.
    """
    r, p, y = np.asarray(rpy, dtype=float)
    R = se3.rpy(r, p, y)[:3, :3]
    c = np.asarray(position, dtype=float)
    tx, ty = half_fov
    corners = np.array([[-tx, -ty, 1], [tx, -ty, 1], [tx, ty, 1], [-tx, ty, 1]]) * depth
    world = c + corners @ R.T
    for k in range(4):
        ax.plot(*np.c_[c, world[k]], color=color, lw=1.0)
    loop = world[[0, 1, 2, 3, 0]]
    ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], color=color, lw=1.4, label=label)
    # The optical axis and the image's "up" edge make the camera's orientation readable.
    axis = c + R[:, 2] * depth * 1.6
    ax.plot(*np.c_[c, axis], color=color, lw=0.8, linestyle=":")
    ax.plot(*world[[0, 1]].T, color=color, lw=2.6)


def world_axes(ax: Axes, limits: Sequence[float] | None = None) -> None:
    """Label a 3-D axes in metres and, if given, set [x0 x1 y0 y1 z0 z1] limits."""
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.locator_params(nbins=5)
    if limits is not None:
        ax.set_xlim(limits[0], limits[1])
        ax.set_ylim(limits[2], limits[3])
        ax.set_zlim(limits[4], limits[5])


def world_view(ax: Axes, points: np.ndarray, xyz: np.ndarray, rpy: np.ndarray,
               snap: int, half_fov: tuple[float, float], outline: bool = True) -> None:
    """3-D view: target points (N, 3), the camera path (K, 3) and cameras at start and `snap`."""
    pts = np.asarray(points, dtype=float)
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], color="black", s=14, depthshade=False,
               label="target points")
    if outline and len(pts) > 2:
        c = pts.mean(axis=0)
        u, _, _ = np.linalg.svd((pts - c).T)
        flat = (pts - c) @ u[:, :2]
        order = np.argsort(np.arctan2(flat[:, 1], flat[:, 0]))
        loop = pts[np.r_[order, order[:1]]]
        ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], color="black", lw=0.8)
    ax.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], color="tab:gray", lw=1.0, label="camera path")
    everything = np.vstack([pts, xyz])
    lo, hi = everything.min(axis=0), everything.max(axis=0)
    mid, half = (lo + hi) / 2, max(np.max(hi - lo) / 2, 0.5) * 1.1
    size = 0.25 * half
    frustum(ax, xyz[0], rpy[0], half_fov, "tab:red", depth=size, label="initial camera")
    frustum(ax, xyz[snap], rpy[snap], half_fov, "tab:blue", depth=size,
            label=f"camera at step {snap}")
    world_axes(ax)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    # z up, as the world frame is drawn in the book; zoomed out a little so the axis labels
    # stay inside the panel and overprint no neighbour.
    ax.view_init(elev=22, azim=-55)
    ax.set_box_aspect((1, 1, 1), zoom=0.88)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.02), ncol=2, frameon=False,
              fontsize=7)


def new_figure(width: float, height: float) -> Figure:
    """A figure of the given size in inches, detached from pyplot (no global state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig
