"""Warnings about an experiment that loads but may not measure what it seems to.

`vsexp plan` and `vsexp run` print them (`advise`); nothing here refuses anything. Each is
computed over the episode table by array passes, per structural group (a handful) and `BATCH`
rows at a time, never one episode at a time: no temporary holds every episode's points or poses
(at 10^7 random starts the advice peaks at about 120 MiB, that of one batch), and a group whose
goal image or noise floor no swept key changes is answered by its first row:

- `noise_floor`: point IBVS stops when the norm of the measured feature error falls below
  `controller.eterm`. At the goal that error is the pixel noise alone: m = 2N coordinates, each
  N(0, σ²), so its norm is σ·χ_m (mean ≈ σ·√m), and one step stops with probability
  p = P(σ·χ_m < eterm) = chi.cdf(eterm/σ, m). An episode is warned about when eterm is below the
  floor σ·chi.ppf(0.05, m), i.e. p < 5 %; the probability that it ever stops within its niter
  steps is then at most 1 − (1 − p)^niter (at most: that counts every step as spent at the goal).
  Its stopping step, and its final error, are set by the noise rather than the law. Lines,
  ellipses, intensities and PBVS's twist are not in the units of σ: no closed form, no warning.
- `degenerate_goal_image`: the target's image at the desired view (desired.pose through the true
  camera) spans less than a pixel, or more than `GOAL_IMAGE_TIMES` times the image's larger side:
  the focal length in pixels is within `keys.FOCAL_PX` (else the file is refused), but this
  target at this distance still makes a degenerate image, whose pixel thresholds mean nothing.
- `starts_outside_image`: target points outside the image (or behind the camera) at an episode's
  initial pose, projected through the true camera; with `controller.fov = "ignore"` such an
  episode servoes on points no real camera would see.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pandas as pd

from vsexp.config.keys import n_target_points
from vsexp.config.params import DEFAULT_ETERM, reader
from vsexp.config.poses import parse_pose
from vsexp.config.spec import Experiment
from vsexp.config.sweep import episode_params, expansion
from vsexp.control.registry import AUTO, LAWS
from vsexp.geometry import se3, targets

FLOOR_QUANTILE = 0.05  # eterm below σ·chi.ppf(FLOOR_QUANTILE, m): a step at the goal rarely stops
SAFE_QUANTILE = 0.95  # the eterm suggested instead: a step at the goal stops with 95 % chance


def _chi_cdf(x: np.ndarray, m: int) -> np.ndarray:
    """scipy.stats.chi.cdf(x, m): P(chi_m < x), the regularised lower incomplete gamma
    P(m/2, x²/2). From scipy.special, which a run's parent imports in milliseconds, where
    scipy.stats takes seconds."""
    from scipy.special import gammainc

    return gammainc(m / 2, np.square(x) / 2)


def _chi_ppf(q: float, m: int) -> float:
    """scipy.stats.chi.ppf(q, m): the q quantile of chi_m, sqrt(2 P⁻¹(m/2, q))."""
    from scipy.special import gammaincinv

    return float(np.sqrt(2 * gammaincinv(m / 2, q)))


BATCH = se3.COMPILED_RPY_FROM
"""Episodes per array pass: a plan of 10^7 episodes then holds a few batches' poses and points
at a time, never all of them (nor any array of every episode's points); a batch of random
starts is then one that `se3.rpy` composes by its compiled kernel rather than by scipy. Tests set
it small to check that the warnings do not depend on it."""


def _codes(table: pd.DataFrame) -> np.ndarray:
    """Each row's structural group as a small integer (B,): the plan's categorical codes, one
    byte a row (a pandas group index of every row would hold 8)."""
    groups = table["group"]
    if isinstance(groups.dtype, pd.CategoricalDtype):
        return groups.cat.codes.to_numpy()
    return pd.factorize(groups)[0]


def _group_list(codes: np.ndarray) -> list[tuple[int, int, int]]:
    """(code, first row, rows) of each group, in order of first appearance, read `BATCH` rows
    at a time (no sort, nor index, of every row)."""
    first: dict[int, int] = {}
    count: dict[int, int] = {}
    for start in range(0, len(codes), BATCH):
        block = codes[start:start + BATCH]
        for code, k in zip(*np.unique(block, return_counts=True), strict=True):
            code = int(code)
            if code not in first:
                first[code] = start + int(np.argmax(block == code))
            count[code] = count.get(code, 0) + int(k)
    return sorted(((c, first[c], count[c]) for c in first), key=lambda g: g[1])


def _batches(codes: np.ndarray, code: int, first: int) -> Iterator[np.ndarray]:
    """A group's row positions in order, in batches of `BATCH` (the last one shorter), gathered
    from `BATCH` rows of `codes` at a time."""
    pending: list[np.ndarray] = []
    size = 0
    for start in range(first, len(codes), BATCH):
        rows = start + np.flatnonzero(codes[start:start + BATCH] == code)
        pending.append(rows)
        size += len(rows)
        while size >= BATCH:
            rows = np.concatenate(pending)
            yield rows[:BATCH]
            pending, size = [rows[BATCH:]], size - BATCH
    if size:
        yield np.concatenate(pending)


def _groups(exp: Experiment, table: pd.DataFrame, reads: tuple[str, ...] | None = None
            ) -> Iterator[tuple[dict[str, Any], np.ndarray, int]]:
    """(parameters of the group's first episode, row positions, weight) for each structural group
    (the table's `group` column, `vsexp.config.sweep`), in batches of at most `BATCH` rows: its
    episodes share the controller type, the fov rule and the target's layout. Where none of the
    keys `reads` is swept, every episode of the group gives the same answer: its first row alone,
    with the group's size as its weight; else each row, of weight 1."""
    codes = _codes(table)
    swept = set(exp.sweep.columns())
    for code, first, count in _group_list(codes):
        params = episode_params(exp, table.iloc[first])
        if reads is not None and swept.isdisjoint(reads):
            yield params, np.array([first]), count
            continue
        for where in _batches(codes, code, first):
            yield params, where, 1


def _numbers(exp: Experiment, table: pd.DataFrame, where: np.ndarray, key: str,
             fallback: float = np.nan) -> np.ndarray:
    """Per-episode values (len(where),) of a numeric key; `fallback` where it is unset."""
    if key in exp.sweep.swept_keys():
        return table[key].iloc[where].to_numpy(dtype=float)
    base = exp.base[key]
    return np.full(len(where), fallback if base is None else float(base))


def _poses(exp: Experiment, table: pd.DataFrame, where: np.ndarray, key: str) -> np.ndarray:
    """Per-episode pose matrices (len(where), 4, 4) of a pose key: swept poses (listed, drawn
    at random or built of their swept parts) from the sweep's own numbers (`Expansion.matrices`,
    each distinct value composed once), never from a pose's text."""
    if key in exp.sweep.columns():
        return expansion(exp).matrices(key, _positions(table)[where])
    return np.broadcast_to(parse_pose(exp.base[key], key=key), (len(where), 4, 4))


def _positions(table: pd.DataFrame) -> np.ndarray:
    """Each row's position in the experiment's episode table: a plan's `episode_index`, or, for
    the whole table (`sweep.expand`, which has none), the row numbers."""
    if "episode_index" in table:
        return table["episode_index"].to_numpy()
    return np.arange(len(table))


def _equals_at(exp: Experiment, table: pd.DataFrame, where: np.ndarray, key: str,
              value: Any) -> np.ndarray:
    """At rows `where` (len(where),): whether a key's cell is `value` (the swept column,
    compared as it is stored, categorical or not; else the base value, broadcast)."""
    if key in exp.sweep.swept_keys():
        return (table[key].iloc[where] == value).to_numpy(dtype=bool)
    return np.broadcast_to(np.asarray(exp.base[key] == value), (len(where),))


def _count(n: int, total: int) -> str:
    return f"{n} of {total} episode" + ("s" if total != 1 else "")


def stop_probability(sigma: np.ndarray, eterm: np.ndarray, m: int,
                     niter: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """At the goal, with pixel noise sigma (B,) on m coordinates: the probability that one
    measurement's error norm sigma*chi_m falls below eterm (B,), and that one of the niter + 1
    measurements an episode makes (steps 0 to niter) does, if it sat at the goal throughout."""
    p_step = _chi_cdf(eterm / sigma, m)
    return p_step, -np.expm1((np.asarray(niter) + 1) * np.log1p(-p_step))


_NOISE_READS = ("noise.sigma", "controller.eterm", "controller.niter")


def noise_floor(exp: Experiment, table: pd.DataFrame) -> list[str]:
    """Warnings for point-IBVS episodes whose eterm is below the noise floor (module docstring)."""
    affected, worst, suggest = 0, None, 0.0
    for params, where, weight in _groups(exp, table, _NOISE_READS):
        # the point features' pixels, under any law that servoes on them (not PBVS's twist,
        # nor 2.5-D servoing's error, chosen by controller.law beside controller.type "ibvs")
        if reader(params["controller.type"], params.get("controller.law", AUTO))[1] != "ibvs":
            continue
        m = 2 * n_target_points(params)
        sigma = _numbers(exp, table, where, "noise.sigma")
        eterm = _numbers(exp, table, where, "controller.eterm", DEFAULT_ETERM["ibvs"])
        niter = _numbers(exp, table, where, "controller.niter")
        # eterm = 0 is a deliberate fixed niter: nothing to warn about
        low = (sigma > 0) & (eterm > 0) & (eterm < sigma * _chi_ppf(FLOOR_QUANTILE, m))
        if not low.any():
            continue
        affected += int(low.sum()) * weight
        sigma, eterm, niter = sigma[low], eterm[low], niter[low]
        p_step, p_stop = stop_probability(sigma, eterm, m, niter)
        i = int(np.argmin(p_stop))
        if worst is None or p_stop[i] < worst[-1]:
            worst = (sigma[i], m, eterm[i], int(niter[i]), p_step[i], p_stop[i])
        suggest = max(suggest, float(np.max(sigma)) * _chi_ppf(SAFE_QUANTILE, m))
    if worst is None:
        return []
    sigma, m, eterm, niter, p_step, p_stop = worst
    return [f"controller.eterm is below the noise floor in {_count(affected, len(table))}: at "
            "the goal the measured error norm is sigma*chi_m over m = 2N noisy pixel coordinates"
            f" (mean about sigma*sqrt(m)); e.g. noise.sigma = {sigma:g} px, m = {m}: its 5% "
            f"quantile, {sigma * _chi_ppf(FLOOR_QUANTILE, m):.3g} px, is above eterm = {eterm:g} "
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


def visible_at_start(exp: Experiment, table: pd.DataFrame, where: np.ndarray,
                     P_c: np.ndarray) -> np.ndarray:
    """Whether each point (len(where), N) in the camera frame projects into the image of the
    episode's true camera: Z > 0 and 0 <= u <= W, 0 <= v <= H, with u = f/rho * X/Z + u0 (an
    unset principal point the image centre), as `camera.CentralCamera.project_camera` tests it
    (`tests/test_advice.py` checks they agree). Written out here so that planning does not
    import the camera module, which loads the engine's compiled kernels (a plan starts numba only
    to compose a batch of `BATCH` random starts, `se3.rpy`)."""
    swept = exp.sweep.swept_keys()

    def num(key: str) -> np.ndarray:  # (len(where), 1), or (1, 1) where the key is not swept
        return _numbers(exp, table, where if key in swept else where[:1], key)[:, None]

    w, h = num("camera.width"), num("camera.height")
    u0, v0 = num("camera.u0"), num("camera.v0")
    u0, v0 = np.where(np.isnan(u0), w / 2, u0), np.where(np.isnan(v0), h / 2, v0)
    fpix = num("camera.f") / num("camera.rho")
    Z = P_c[..., 2]
    u = P_c[..., 0] / Z * fpix + u0
    v = P_c[..., 1] / Z * fpix + v0
    return (Z > 0) & (u >= 0) & (u <= w) & (v >= 0) & (v <= h)


_TARGET_READS = ("target.side", "target.radius", "target.pose")


def _start_views(exp: Experiment, table: pd.DataFrame
                 ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(row positions, outside, behind) for each batch of `_groups`, each (len(where),): what
    `start_view` says of those rows, a batch at a time."""
    fixed = set(exp.sweep.columns()).isdisjoint(_TARGET_READS)
    group, P_w = None, None
    for params, where, _ in _groups(exp, table):
        T_w_c = _poses(exp, table, where, "initial.pose")
        if not fixed:
            P_w = _goal_points(exp, table, params, where)
        elif params is not group:  # the same points for every episode of the group: once
            group, P_w = params, _goal_points(exp, table, params, where[:1])[0]
        P_c = (P_w - T_w_c[..., None, :3, 3]) @ T_w_c[..., :3, :3]  # camera.to_camera
        behind = ~(P_c[..., 2] > 0).all(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):  # points at Z = 0: counted behind
            visible = visible_at_start(exp, table, where, P_c)
        outside = ~visible.all(axis=1) & ~behind
        # a law whose camera is not at initial.pose (`LawType.frame`: a camera fixed in the
        # world) checks its own view when it is given (`control.eye_to_hand.eye_to_hand_problem`)
        own = np.zeros(len(where), bool)
        for name, law in LAWS.items():
            if law.frame is not None:
                own |= _equals_at(exp, table, where, "controller.law", name) | _equals_at(
                    exp, table, where, "controller.type", name)
        yield where, outside & ~own, behind & ~own


def start_view(exp: Experiment, table: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Per row of `table`: whether the episode starts with a target point outside the image
    (all in front), and whether it starts with one behind the camera; (B,) each. The engine's
    own test of step 0: Z > 0 and 0 <= u <= W, 0 <= v <= H."""
    outside, behind = np.zeros(len(table), bool), np.zeros(len(table), bool)
    for where, out, back in _start_views(exp, table):
        outside[where], behind[where] = out, back
    return outside, behind


def _episode_id(exp: Experiment, table: pd.DataFrame, row: int) -> str:
    """The id of row `row` of `table`: its own column, or made from its episode_index (a plan's
    table makes ids a chunk at a time)."""
    if "episode_id" in table:
        return str(table["episode_id"].iloc[row])
    return str(expansion(exp).ids(table["episode_index"].to_numpy()[[row]])[0])


def starts_outside_image(exp: Experiment, table: pd.DataFrame) -> list[str]:
    """Warnings for episodes that start with a target point outside the image or behind the
    camera (module docstring); a random start may do either without any other notice."""
    counts, first = {"ignore": 0, "fail": 0, "behind": 0}, len(table)
    for where, outside, behind in _start_views(exp, table):
        ignored = outside & _equals_at(exp, table, where, "controller.fov", "ignore")
        if ignored.any():
            counts["ignore"] += int(ignored.sum())
            first = min(first, int(where[np.argmax(ignored)]))
        counts["fail"] += int((outside & _equals_at(exp, table, where, "controller.fov",
                                                    "fail")).sum())
        counts["behind"] += int(behind.sum())
    n, notes = len(table), []
    if counts["ignore"]:
        notes.append(f"{_count(counts['ignore'], n)} start with a target point outside the "
                     f"image (first: {_episode_id(exp, table, first)}) and controller.fov = "
                     "'ignore': they servo on points no real camera would see; set "
                     "controller.fov = 'fail' to end them as left_image, or move the start poses")
    if counts["fail"]:
        notes.append(f"{_count(counts['fail'], n)} start with a target point outside the "
                     "image and controller.fov = 'fail': they end at step 0 as left_image")
    if counts["behind"]:
        notes.append(f"{_count(counts['behind'], n)} start with a target point behind the "
                     "camera: they end at step 0 as behind_camera")
    return notes


GOAL_IMAGE_TIMES = 100
"""A goal image more than this many times the image's larger side is degenerate."""


_GOAL_READS = ("desired.pose", "target.side", "target.radius", "camera.f", "camera.rho",
               "camera.width", "camera.height")


def _goal_spans(exp: Experiment, table: pd.DataFrame
                ) -> Iterator[tuple[np.ndarray, int, np.ndarray, np.ndarray]]:
    """(row positions, weight, span, image side) for each batch of `_groups` whose goal is a
    pose (not desired.pstar in pixels): the larger side (px) of the box around the target's image
    at the desired view (Cd_T_G through the true camera) and the image's larger side, each
    (len(where),). A group whose goal image nothing swept changes is its first row alone."""
    for params, where, weight in _groups(exp, table, _GOAL_READS):
        if params["desired.pstar"] is not None:
            continue
        desired = _poses_or_default(exp, table, where, "desired.pose")
        P_c = targets.goal_points(params["target.type"], params["target.n"],
                                  _numbers(exp, table, where, "target.side"),
                                  _numbers(exp, table, where, "target.radius"),
                                  params["target.points"], desired)
        fpix = (_numbers(exp, table, where, "camera.f")
                / _numbers(exp, table, where, "camera.rho"))[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = P_c[..., :2] / P_c[..., 2:3] * fpix[..., None]
        side = np.maximum(_numbers(exp, table, where, "camera.width"),
                          _numbers(exp, table, where, "camera.height"))
        yield where, weight, np.ptp(uv, axis=1).max(axis=1), side


def goal_image_span(exp: Experiment, table: pd.DataFrame) -> np.ndarray:
    """Per row (B,): the larger side (px) of the box around the target's image at the desired
    view (Cd_T_G through the true camera), NaN where desired.pstar gives the goal in pixels."""
    span = np.full(len(table), np.nan)
    codes = _codes(table)
    for where, weight, s, _ in _goal_spans(exp, table):
        if weight == 1:
            span[where] = s
        else:  # the group's every row
            span[codes == codes[where[0]]] = s[0]
    return span


def _poses_or_default(exp: Experiment, table: pd.DataFrame, where: np.ndarray,
                      key: str) -> np.ndarray:
    """`_poses`, with an unset desired.pose its default, the goal 1 m ahead."""
    if key not in exp.sweep.columns() and exp.base[key] is None:
        return np.broadcast_to(parse_pose(targets.DESIRED_POSE), (len(where), 4, 4))
    return _poses(exp, table, where, key)


def degenerate_goal_image(exp: Experiment, table: pd.DataFrame) -> list[str]:
    """Warnings for episodes whose goal image is smaller than a pixel or far larger than the
    image (module docstring)."""
    counts, first = {"small": 0, "large": 0}, {}
    for where, weight, span, side in _goal_spans(exp, table):
        for kind, hit in (("small", span < 1), ("large", span > GOAL_IMAGE_TIMES * side)):
            if hit.any():
                counts[kind] += int(hit.sum()) * weight
                i = int(np.argmax(hit))
                if kind not in first or where[i] < first[kind][0]:
                    first[kind] = (int(where[i]), float(span[i]))
    notes = []
    if counts["small"]:
        i, span = first["small"]
        notes.append(f"{_count(counts['small'], len(table))} see the target at the desired view "
                     f"smaller than a pixel (first: {_episode_id(exp, table, i)}, "
                     f"{span:.3g} px across): its pixel errors, and eterm in pixels, mean "
                     "nothing; a longer camera.f, a smaller camera.rho or a nearer goal")
    if counts["large"]:
        i, span = first["large"]
        notes.append(f"{_count(counts['large'], len(table))} see the target at the desired view "
                     f"more than {GOAL_IMAGE_TIMES} times larger than the image (first: "
                     f"{_episode_id(exp, table, i)}, {span:.3g} px across): no camera "
                     "would see the goal; a shorter camera.f or a farther goal")
    return notes


def advise(exp: Experiment, table: pd.DataFrame) -> list[str]:
    """Every warning for the episodes of `table` (rows of `vsexp.config.sweep.expand(exp)`)."""
    return [*noise_floor(exp, table), *degenerate_goal_image(exp, table),
            *starts_outside_image(exp, table)]
