"""Uncalibrated IBVS: the image Jacobian estimated online by Broyden's rank-one update
(Jägersand, Fuentes and Nelson 1996, "Experimental evaluation of uncalibrated visual servoing
for precision manipulation", Proc. IEEE ICRA, 2874–2880; Piepmeier, McMurray and Lipkin 1999,
"A dynamic Jacobian estimation method for uncalibrated visual servoing", Proc. IEEE/ASME AIM,
944–949; the chapter's further reading).

The law is IBVS (Eq. 15.11), v = λ Ĵ⁺ e with e = s* − s, on an estimate Ĵ (B, m, 6) of the
interaction matrix that it corrects after every step from what it measured: the feature change
Δs = s_k − s_{k−1} (the features' own difference, `features.error`, so an angle wraps) and the
camera motion it commanded, Δr = v_{k−1} (the applied twist, after the speed limit):

    Ĵ ← Ĵ + α (Δs − Ĵ Δr) Δrᵀ / (Δrᵀ Δr)

(Broyden's "good" update: the least change of Ĵ in the Frobenius norm that, at α = 1, makes it
agree with the last secant, Ĵ Δr = Δs; a smaller α goes part of the way, and filters noise).
Guard: no update where |Δr| (the twist's norm, m and rad per step) is below
`controller.broyden_min_motion`, or where Δs or Δr is not finite: a small motion's secant is
mostly measurement noise, Δs's noise over |Δr|. Near the goal the commanded motion is small,
so under pixel noise α = 1 follows the noise there (the error stalls above a few pixels); a
smaller α averages the secants over more steps.

What it learns: the true matrix along the directions the camera has moved. A servo's motion
keeps nearly one direction, so within a few steps Ĵ v ≈ L v for the commanded v, which is all
the loop needs (its error then decays at the rate true IBVS has), while Ĵ's other directions
keep Ĵ₀'s error; probing motions in independent directions recover the whole matrix
(tests/test_broyden.py).

Ĵ₀ (`controller.broyden_init`): "desired", the interaction matrix at the goal, L(s*, Z*), in the
controller's camera model and with `controller.depth`'s depths (true, or a constant: a depth
error), as IBVS's desired Jacobian; "perturbed", that matrix with a relative error of each
entry, Ĵ₀ = L(s*, Z*) ∘ (1 + ε G), G standard normal drawn from the episode's own seed and ε
`controller.broyden_error`. α = 0 never updates: IBVS with the desired Jacobian.

Generic over the feature types (nothing in it names one), and declared for every one whose
desired interaction matrix is of full rank where the contract servoes it (`LAW.feature_types`):
points, normalised points, lines, image moments and photometric features. Not the ellipse:
the circle seen head-on has a rank-deficient L(s*, Z*), which no start from it inverts. No
compiled steps are registered for it: it runs the engine's generic step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from vsexp.common.setting import Param
from vsexp.control.ibvs import Current, Desired, IBVSLaw, IBVSState
from vsexp.control.law import LawType, singularity
from vsexp.features.base import Observation, Setup
from vsexp.features.depth import Batch
from vsexp.geometry import rng

Array = NDArray[np.float64]

INITS = ("desired", "perturbed")
PERTURBATION_STREAM = 11
"""The episode's random stream of Ĵ₀'s perturbation (the engine's noise uses 1 and 2, the
random point subsets 3)."""

ALPHA = Param(
    "controller.broyden_alpha", "float", 1.0,
    "controller.law = 'broyden': the update gain alpha of J <- J + alpha (ds - J dr) dr^T / "
    "(dr^T dr); 1 meets the last secant exactly, 0 never updates (IBVS with the desired "
    "Jacobian)", minimum=0, maximum=1, extra={"unit": ""})
INIT = Param(
    "controller.broyden_init", "str", INITS[0],
    "controller.law = 'broyden': the initial estimate, 'desired' (the interaction matrix at "
    "the goal, L(s*, Z*), in the controller's camera model and controller.depth) or "
    "'perturbed' (that matrix with each entry off by a relative error, controller."
    "broyden_error times a standard normal drawn from the episode's seed)", choices=INITS,
    extra={"unit": ""})
ERROR = Param(
    "controller.broyden_error", "float", 0.2,
    "controller.law = 'broyden' with broyden_init = 'perturbed': the standard deviation of the "
    "relative error of each entry of the initial estimate", minimum=0, maximum=10,
    used_when={"controller.broyden_init": ("perturbed",)}, extra={"unit": ""})
MIN_MOTION = Param(
    "controller.broyden_min_motion", "float", 1e-6,
    "controller.law = 'broyden': no update after a step whose commanded twist's norm (m and "
    "rad per step) is below this (the secant of a small motion is mostly noise)", minimum=0,
    extra={"unit": "m/step, rad/step"})


@dataclass
class BroydenParams(Batch):
    """The law's per-episode parameters (`Episodes.law_params`): the update gain α, the motion
    threshold and Ĵ₀'s relative error ε (0 where the start is the desired matrix), each (B,)."""

    alpha: Array
    min_motion: Array
    error: Array


@dataclass
class BroydenState(IBVSState):
    """IBVS's state (its `L` the estimate Ĵ (B, m, 6) the law inverts), and what the next
    update needs: the last step's features s_prev (B, m) and commanded twist dr (B, 6) (None
    before the first step)."""

    s_prev: Array | None = None
    dr: Array | None = None


def broyden_update(J: Array, ds: Array, dr: Array, alpha: Array, min_motion: Array) -> Array:
    """Ĵ + α (Δs − Ĵ Δr) Δrᵀ / (Δrᵀ Δr) (B, m, 6) for Ĵ (B, m, 6), Δs (B, m), Δr (B, 6), α and
    the threshold (B,); Ĵ itself where |Δr| < threshold, Δr = 0 or a value is not finite. Sums
    in a fixed order (`linalg.rowsum`): an episode's numbers do not depend on its batch."""
    from vsexp.geometry.linalg import rowsum

    n2 = rowsum(np.moveaxis(dr * dr, -1, 0))
    predicted = rowsum(np.moveaxis(J * dr[:, None, :], -1, 0))  # Ĵ Δr (B, m)
    ok = (np.sqrt(n2) >= min_motion) & (n2 > 0) & np.isfinite(ds).all(axis=1) \
        & np.isfinite(dr).all(axis=1)
    scale = np.where(ok, alpha / np.where(ok, n2, 1.0), 0.0)
    residual = np.where(ok[:, None], ds - predicted, 0.0)
    return J + scale[:, None, None] * residual[:, :, None] * dr[:, None, :]


class Estimated(Current):
    """`controller.jacobian = "current"` of the Broyden law: it inverts its current estimate Ĵ
    (held in the state's `L`), the one policy it offers."""

    def used(self, L, L_star):
        return L


class BroydenLaw(IBVSLaw):
    """IBVS on an online Broyden estimate of the interaction matrix (module docstring)."""

    def __init__(self, features, depth):
        super().__init__(features, Desired.name, depth)  # Desired: start() builds L(s*, Z*)

    def start(self, ep, look) -> BroydenState:
        state = super().start(ep, look)
        J = state.L_star.copy()
        p = ep.law_params
        if np.any(p.error > 0):
            G = rng.normal(ep.seeds, 0, J.shape[1:], stream=PERTURBATION_STREAM)
            J *= 1.0 + p.error[:, None, None] * G
        return BroydenState(depth=state.depth, L=J)

    def error(self, state: BroydenState, ep, obs: Observation, k: int) -> Array:
        enorm = super().error(state, ep, obs, k)
        if state.s_prev is not None:
            p = ep.law_params
            ds = self.features.error(state.meas.s, state.s_prev)  # s_k − s_{k−1}
            state.L = broyden_update(state.L, ds, state.dr, p.alpha, p.min_motion)
        return enorm

    def command(self, state: BroydenState, ep, obs: Observation, exact: bool):
        from vsexp.geometry.linalg import pinv_apply

        v, ratio = pinv_apply(state.L, state.e)
        v *= ep.gain
        singular, jcond = singularity(ratio, ep.cond_limit, exact, state.L)
        return v, singular, jcond

    def condition(self, state: BroydenState, rows: NDArray) -> Array:
        from vsexp.geometry.linalg import condition_number

        return condition_number(state.L[rows])

    def moved(self, state: BroydenState, obs: Observation, v: Array, D, cam) -> None:
        state.s_prev, state.dr = state.meas.s, v.copy()


def _build(setup: Setup) -> BroydenLaw:
    return BroydenLaw(setup.features, setup.feature.depth_source(setup.depth_mode))


def _params(setup: Setup) -> BroydenParams:
    table = setup.table

    def column(key: str) -> Array:
        return np.array(table[key].to_numpy(), dtype=float)

    perturbed = table["controller.broyden_init"].to_numpy() == "perturbed"
    return BroydenParams(column("controller.broyden_alpha"),
                         column("controller.broyden_min_motion"),
                         np.where(perturbed, column("controller.broyden_error"), 0.0))


LAW = LawType(
    name="broyden", rank=5, build=_build, params=_params,
    settings=(ALPHA, INIT, ERROR, MIN_MOTION), jacobians={Estimated.name: Estimated},
    # every feature type but the ellipse, whose L(s*, Z*) of a circle head-on is singular
    feature_types=("ibvs", "ibvs_normalized", "ibvs_lines", "moments", "ibvs_photometric"),
    # Ĵ₀ takes its depths from controller.depth; no estimator (Ĵ itself is the estimate)
    depth_modes=("true", "constant"),
    doc="uncalibrated IBVS, v = λ Ĵ⁺ e on an image Jacobian estimated online by Broyden's "
        "update (Jägersand et al. 1996; Piepmeier et al. 1999)")
