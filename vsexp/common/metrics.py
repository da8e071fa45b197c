"""The one declaration of what a runs row holds about its episode: the statuses and the metrics.

The engine computes the metrics in `METRICS`' order (`EngineResult`), the notebook API's
`Result.summary`, the worker's runs table and the store's Parquet schema have exactly these
columns in this order after `status`, and `expect`, `plotspec`, `summary` and the report take
their names, words and axis labels from here. A new metric is one entry here plus its
computation in `control.engine`; the stored column order of existing metrics never changes (new
ones go last, and the store's `SCHEMA_VERSION` goes up).

This module imports nothing heavy: `plotspec` reads it whenever an experiment is loaded.
"""

from __future__ import annotations

from dataclasses import dataclass

ENGINE_STATUSES = ("running", "converged", "max_iter", "diverged", "behind_camera", "left_image",
                   "singular")
"""The engine's status codes, by index: 0 is an episode still running; the rest end one."""
ERROR = "error"
"""The status the store writes for the episodes of a chunk that failed (`message` says why)."""
STATUSES = (*ENGINE_STATUSES[1:], ERROR)
"""Every status a stored runs row can hold."""


@dataclass(frozen=True)
class Metric:
    """One per-episode summary value.

    dtype: "int64" or "float64" (numpy's and Arrow's names alike); unit: "px", "m", "rad",
    "steps", "m/step", "rad/step" or "" (a ratio or a count of nothing physical); fill: its value
    where it is not defined (an episode that never computes it);
    words: the metric in a sentence after an aggregate ("median <words>"); label: a plot's axis
    label, with the unit; log: drawn on a log axis where its values span decades.
    """

    name: str
    dtype: str
    unit: str
    doc: str
    words: str
    label: str
    fill: float | int = float("nan")
    log: bool = False


METRICS: tuple[Metric, ...] = (
    Metric("steps", "int64", "steps", "steps taken before the episode ended", "steps", "steps",
           fill=0),
    Metric("final_enorm", "float64", "",
           "final feature-error norm as the law measured it (its own units, noise included)",
           "final feature-error norm", "final feature error (law units)", log=True),
    Metric("final_err_px", "float64", "px",
           "largest pixel distance of a target point from its desired image position, on the "
           "true, noise-free projection at the final pose", "final pixel error (px)",
           "final feature error (px)", log=True),
    Metric("pose_err_t", "float64", "m", "final distance to the desired camera position",
           "final position error (m)", "final position error (m)", log=True),
    Metric("pose_err_r", "float64", "rad", "final rotation angle to the desired camera pose",
           "final rotation error (rad)", "final orientation error (rad)", log=True),
    Metric("path_length", "float64", "m", "length of the camera centre's path",
           "camera path length (m)", "camera path length (m)"),
    Metric("retreat", "float64", "m",
           "largest increase of the target centroid's depth along the camera's optical axis over "
           "its initial depth", "camera retreat (m)", "camera retreat (m)"),
    Metric("min_depth", "float64", "m", "smallest depth of a target point seen along the way",
           "point depth (m)", "smallest point depth (m)"),
    Metric("max_jcond", "float64", "",
           "condition number of the Jacobian the law inverts, exact at step 0 (later steps "
           "are tested against cond_limit by the solve's pivot ratio, whatever is recorded)",
           "Jacobian condition number",
           "largest Jacobian condition number", log=True),
    Metric("first_left_image", "int64", "steps",
           "first step at which a target point was outside the image, -1 if none was",
           "first step out of the image", "first step a point left the image", fill=-1),
    Metric("path_ratio", "float64", "",
           "straightness of the target points' image paths: the summed length of their "
           "noise-free image paths over the summed straight-line distances from their first to "
           "their last image positions; 1 for straight paths (IBVS's ideal), NaN where no point "
           "moved", "image path ratio", "image path ratio"),
    Metric("overshoot", "float64", "",
           "how far the noise-free pixel error of the target points passes beyond the goal: the "
           "largest negative projection of the error on its initial direction, as a fraction "
           "of the initial error (0 for a monotone approach, gain - 1 for a linear loop with a "
           "gain above one); NaN where the error starts at zero", "overshoot",
           "overshoot (fraction)"),
    Metric("vel_jitter_t", "float64", "m/step",
           "RMS of the step-to-step change of the commanded translational velocity, over the "
           "steps the camera moved", "translational velocity jitter (m/step)",
           "jitter of v (m/step)", log=True),
    Metric("vel_jitter_r", "float64", "rad/step",
           "RMS of the step-to-step change of the commanded angular velocity, over the steps the "
           "camera moved", "angular velocity jitter (rad/step)",
           "jitter of ω (rad/step)", log=True),
    Metric("max_excursion", "float64", "px",
           "largest distance of any target point's noise-free image from the principal point "
           "over the episode (the feature excursion of Gans, Hutchinson & Corke 2003)",
           "feature excursion (px)", "feature excursion (px)"),
    Metric("depth_err", "float64", "",
           "largest relative error |Z_est - Z| / Z of the online depth estimate (Eq. 15.13) of "
           "the target points at the last step; NaN unless controller.depth = 'estimate'",
           "relative depth-estimate error", "depth estimate error (rel.)", log=True),
)
"""Every metric of a runs row, in stored column order."""

NAMES = tuple(m.name for m in METRICS)
"""The metric columns, in stored order."""
BY_NAME = {m.name: m for m in METRICS}


@dataclass(frozen=True)
class GoalColumn:
    """One value of a runs row about the episode's goal, as the engine computed it (so the
    report need not re-project geometry): dtype "float64" or "list<float64>" (one value per
    target point)."""

    name: str
    dtype: str
    unit: str
    doc: str


_GOAL_POSE = "the desired camera pose T_w_goal (world-from-camera) as SE3(x,y,z)*SE3.RPY(r,p,y)"
GOAL: tuple[GoalColumn, ...] = (
    *(GoalColumn(f"goal_{part}", "float64", unit, f"{part} of {_GOAL_POSE}; NaN where unknown")
      for part, unit in (("x", "m"), ("y", "m"), ("z", "m"), ("roll", "rad"),
                         ("pitch", "rad"), ("yaw", "rad"))),
    GoalColumn("star_u", "list<float64>", "px",
               "desired image u of each target point the law servoes on (given by "
               "desired.pstar, or projected at the desired pose)"),
    GoalColumn("star_v", "list<float64>", "px", "desired image v of each target point"),
)
"""The goal columns of a runs row, after the metrics (and after `message` in the store)."""
GOAL_NAMES = tuple(c.name for c in GOAL)

RUN_COLUMNS = ("status", *NAMES)
"""What the engine summarises per episode: the status, then every metric."""
SUMMARY_COLUMNS = (*RUN_COLUMNS, *GOAL_NAMES)
"""A summary table's columns (`servo.Result.summary`, a worker's runs): the status, every
metric, then the goal."""
INT_METRICS = tuple(m.name for m in METRICS if m.dtype == "int64")
LOG_METRICS = tuple(m.name for m in METRICS if m.log)


def fill_values() -> dict[str, float | int]:
    """Each metric's value where it is not defined (a row the engine did not simulate)."""
    return {m.name: m.fill for m in METRICS}
