"""Warnings about an experiment that loads but may not measure what it seems to.

`vsexp plan` prints them (`advise`); nothing here refuses anything. Each is computed over the
episode table at once, grouped by the structural settings (a handful of groups), never one
episode at a time:

- `noise_floor`: point IBVS stops when the norm of the measured feature error falls below
  `controller.eterm`. At the goal that error is the pixel noise alone: m = 2N coordinates, each
  N(0, σ²), so its norm is σ·χ_m (mean ≈ σ·√m), and one step stops with probability
  p = P(σ·χ_m < eterm) = chi.cdf(eterm/σ, m). An episode is warned about when eterm is below the
  floor σ·chi.ppf(0.05, m), i.e. p < 5 %; the probability that it ever stops within its niter
  steps is then at most 1 − (1 − p)^niter (at most: that counts every step as spent at the goal).
  Its stopping step, and its final error, are set by the noise rather than the law. Lines,
  ellipses, intensities and PBVS's twist are not in the units of σ: no closed form, no warning.
- `starts_outside_image`: target points outside the image (or behind the camera) at an episode's
  initial pose, projected through the true camera; with `controller.fov = "ignore"` such an
  episode servoes on points no real camera would see.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pandas as pd
from scipy.stats import chi

from vsexp.config.keys import n_target_points
from vsexp.config.params import DEFAULT_ETERM
from vsexp.config.poses import parse_pose, parse_poses
from vsexp.config.spec import Experiment
from vsexp.config.sweep import episode_params
from vsexp.geometry import targets
from vsexp.geometry.camera import CentralCamera, to_camera

FLOOR_QUANTILE = 0.05  # eterm below σ·chi.ppf(FLOOR_QUANTILE, m): a step at the goal rarely stops
SAFE_QUANTILE = 0.95  # the eterm suggested instead: a step at the goal stops with 95 % chance


BATCH = 1 << 16
"""Episodes per array pass: a plan of 10^7 episodes then holds a few batches' poses and points
at a time, never all of them."""


def _groups(exp: Experiment, table: pd.DataFrame) -> Iterator[tuple[dict[str, Any], np.ndarray]]:
    """(parameters of the group's first episode, row positions) for each structural group (the
    table's `group` column, `vsexp.config.sweep`), in batches of at most `BATCH` rows: its episodes
    share the controller type, the fov rule and the target's layout."""
    for where in table.groupby("group", sort=False, observed=True).indices.values():
        params = episode_params(exp, table.iloc[where[0]])
        for start in range(0, len(where), BATCH):
            yield params, np.asarray(where[start:start + BATCH])


def _numbers(exp: Experiment, table: pd.DataFrame, where: np.ndarray, key: str,
             fallback: float = np.nan) -> np.ndarray:
    """Per-episode values (len(where),) of a numeric key; `fallback` where it is unset."""
    if key in exp.sweep.swept_keys():
        return table[key].iloc[where].to_numpy(dtype=float)
    base = exp.base[key]
    return np.full(len(where), fallback if base is None else float(base))


def _poses(exp: Experiment, table: pd.DataFrame, where: np.ndarray, key: str) -> np.ndarray:
    """Per-episode pose matrices (len(where), 4, 4) of a pose key."""
    if key in exp.sweep.swept_keys():
        return parse_poses(table[key].iloc[where].tolist(), key=key)
    return np.broadcast_to(parse_pose(exp.base[key], key=key), (len(where), 4, 4))


def _column(exp: Experiment, table: pd.DataFrame, key: str) -> np.ndarray:
    """Per-row cells (B,) of a key: the swept column, or the base value repeated."""
    if key in exp.sweep.swept_keys():
        return table[key].to_numpy()
    return np.full(len(table), exp.base[key], dtype=object)


def _count(n: int, total: int) -> str:
    return f"{n} of {total} episode" + ("s" if total != 1 else "")


def stop_probability(sigma: np.ndarray, eterm: np.ndarray, m: int,
                     niter: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """At the goal, with pixel noise sigma (B,) on m coordinates: the probability that one
    measurement's error norm sigma*chi_m falls below eterm (B,), and that one of the niter + 1
    measurements an episode makes (steps 0 to niter) does, if it sat at the goal throughout."""
    p_step = chi.cdf(eterm / sigma, m)
    return p_step, -np.expm1((np.asarray(niter) + 1) * np.log1p(-p_step))


def noise_floor(exp: Experiment, table: pd.DataFrame) -> list[str]:
    """Warnings for point-IBVS episodes whose eterm is below the noise floor (module docstring)."""
    affected, worst, suggest = 0, None, 0.0
    for params, where in _groups(exp, table):
        if params["controller.type"] != "ibvs":
            continue
        m = 2 * n_target_points(params)
        sigma = _numbers(exp, table, where, "noise.sigma")
        eterm = _numbers(exp, table, where, "controller.eterm", DEFAULT_ETERM["ibvs"])
        niter = _numbers(exp, table, where, "controller.niter")
        # eterm = 0 is a deliberate fixed niter: nothing to warn about
        low = (sigma > 0) & (eterm > 0) & (eterm < sigma * chi.ppf(FLOOR_QUANTILE, m))
        if not low.any():
            continue
        affected += int(low.sum())
        sigma, eterm, niter = sigma[low], eterm[low], niter[low]
        p_step, p_stop = stop_probability(sigma, eterm, m, niter)
        i = int(np.argmin(p_stop))
        if worst is None or p_stop[i] < worst[-1]:
            worst = (sigma[i], m, eterm[i], int(niter[i]), p_step[i], p_stop[i])
        suggest = max(suggest, float(np.max(sigma)) * chi.ppf(SAFE_QUANTILE, m))
    if worst is None:
        return []
    sigma, m, eterm, niter, p_step, p_stop = worst
    return [f"controller.eterm is below the noise floor in {_count(affected, len(table))}: at "
            "the goal the measured error norm is sigma*chi_m over m = 2N noisy pixel coordinates"
            f" (mean about sigma*sqrt(m)); e.g. noise.sigma = {sigma:g} px, m = {m}: its 5% "
            f"quantile, {sigma * chi.ppf(FLOOR_QUANTILE, m):.3g} px, is above eterm = {eterm:g} "
            f"px, so a step at the goal stops with probability {p_step:.2g}, and an episode "
            f"within its {niter} steps with at most {p_stop:.2g}: its stopping step and final "
            f"error are set by the noise. Raise controller.eterm to {suggest:.3g} px "
            "(sigma*chi.ppf(0.95, m), the largest over these episodes), or set it to 0 to run "
            "every episode a fixed controller.niter steps"]


def _goal_points(exp: Experiment, table: pd.DataFrame, params: dict[str, Any],
                 where: np.ndarray) -> np.ndarray:
    """Target points in the world (len(where), N, 3) of episodes sharing a feature layout."""
    return targets.goal_points(params["target.type"], params["target.n"],
                               _numbers(exp, table, where, "target.side"),
                               _numbers(exp, table, where, "target.radius"),
                               params["target.points"], _poses(exp, table, where, "target.pose"))


def _camera(exp: Experiment, table: pd.DataFrame, where: np.ndarray) -> CentralCamera:
    """The true cameras (batched) of some episodes."""
    def num(key: str, fallback: Any = np.nan) -> np.ndarray:
        return _numbers(exp, table, where, key, fallback)

    w, h = num("camera.width"), num("camera.height")
    u0, v0 = num("camera.u0"), num("camera.v0")
    return CentralCamera(num("camera.f"), num("camera.rho"), (w, h),
                         (np.where(np.isnan(u0), w / 2, u0), np.where(np.isnan(v0), h / 2, v0)))


def start_view(exp: Experiment, table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Per row of `table`: whether the episode starts with a target point outside the image
    (all in front), and whether it starts with one behind the camera; (B,) each. The engine's
    own test of step 0: Z > 0 and 0 <= u <= W, 0 <= v <= H."""
    outside, behind = np.zeros(len(table), bool), np.zeros(len(table), bool)
    for params, where in _groups(exp, table):
        P_c = to_camera(_poses(exp, table, where, "initial.pose"),
                        _goal_points(exp, table, params, where))
        behind[where] = ~(P_c[..., 2] > 0).all(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):  # points at Z = 0: counted behind
            visible = _camera(exp, table, where).project_camera(P_c)[1]
        outside[where] = ~visible.all(axis=1) & ~behind[where]
    return outside, behind


def _episode_id(exp: Experiment, table: pd.DataFrame, row: int) -> str:
    """The id of row `row` of `table`: its own column, or made from its episode_index (a plan's
    table makes ids a chunk at a time)."""
    if "episode_id" in table:
        return str(table["episode_id"].iloc[row])
    from vsexp.config.sweep import expansion

    return str(expansion(exp).ids(table["episode_index"].to_numpy()[[row]])[0])


def starts_outside_image(exp: Experiment, table: pd.DataFrame) -> list[str]:
    """Warnings for episodes that start with a target point outside the image or behind the
    camera (module docstring); a random start may do either without any other notice."""
    outside, behind = start_view(exp, table)
    fov = _column(exp, table, "controller.fov")
    n, notes = len(table), []
    ignored = outside & (fov == "ignore")
    if ignored.any():
        first = _episode_id(exp, table, int(np.argmax(ignored)))
        notes.append(f"{_count(int(ignored.sum()), n)} start with a target point outside the "
                     f"image (first: {first}) and controller.fov = 'ignore': they servo on points "
                     "no real camera would see; set controller.fov = 'fail' to end them as "
                     "left_image, or move the start poses")
    failed = outside & (fov == "fail")
    if failed.any():
        notes.append(f"{_count(int(failed.sum()), n)} start with a target point outside the "
                     "image and controller.fov = 'fail': they end at step 0 as left_image")
    if behind.any():
        notes.append(f"{_count(int(behind.sum()), n)} start with a target point behind the "
                     "camera: they end at step 0 as behind_camera")
    return notes


def advise(exp: Experiment, table: pd.DataFrame) -> list[str]:
    """Every warning for the episodes of `table` (rows of `vsexp.config.sweep.expand(exp)`)."""
    return [*noise_floor(exp, table), *starts_outside_image(exp, table)]
