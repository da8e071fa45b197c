"""The checks every servo keeps, whatever its law and features: an episode's results are its
own (the same in any batch, beside a NaN episode, with a history or without, with the law's
compiled steps or the generic step).

Each takes `make(starts, **options) -> run.servo.Servo`, the servo of the subject for camera
poses (B, 4, 4) with `record` and `niter` options, seeded 0 .. B-1, and the starts; the two that
compare a law's compiled steps with its generic step take the tolerance the law declares
(`LawType.compiled_tolerance`; 0: bit for bit).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from vsexp.control.engine import simulate
from vsexp.run.servo import Servo
from vsexp.testing.scene import concat, same

Make = Callable[..., Servo]


def batch_is_its_episodes_and_any_cut(make: Make, starts: np.ndarray) -> None:
    """A batch gives each episode the numbers it gets alone, and those of any cut of the batch,
    bit for bit."""
    whole = make(starts).run().engine
    same(whole, concat([make(starts[i:i + 1]).run().engine for i in range(len(starts))]),
         "one by one: ")
    cut = len(starts) // 2 + 1
    same(whole, concat([make(starts[:cut]).run().engine, make(starts[cut:]).run().engine]),
         "cut in two: ")


def nan_episode_ends_alone(make: Make, starts: np.ndarray) -> None:
    """An episode with a NaN start ends (not converged) and changes no other episode's
    numbers: compaction drops it alone."""
    broken = starts.copy()
    broken[1, 0, 3] = np.nan
    result = make(broken).run().engine
    assert result.status_names[1] != "converged", "the NaN episode converged"
    others = np.r_[0, 2:len(starts)]
    clean = make(starts).run().engine
    for name in result.metrics:
        np.testing.assert_array_equal(result.metrics[name][others], clean.metrics[name][others],
                                      err_msg=f"{name} of the other episodes")
    np.testing.assert_array_equal(result.status[others], clean.status[others],
                                  err_msg="statuses of the other episodes")


NOISE = 0.5
"""The measurement noise (`noise.sigma`) of the second run of the comparing checks: the noisy
arithmetic (libm's against numpy's) is where compiled steps may round differently."""


def history_changes_nothing(make: Make, starts: np.ndarray, tolerance: float = 0.0) -> None:
    """Keeping every step's history gives the same statuses, metrics and final poses as keeping
    none (a kept history runs the generic step; none, the compiled steps where they serve),
    noise-free and with noise."""
    for noise in (0.0, NOISE):
        same(make(starts, record="full", noise=noise).run().engine,
             make(starts, record="none", noise=noise).run().engine,
             f"history full against none, noise {noise}: ", tolerance)


def compiled_steps_change_nothing(make: Make, starts: np.ndarray,
                                  tolerance: float = 0.0) -> None:
    """The engine's generic step gives what the compiled steps give (where the law has any),
    noise-free and with noise."""
    for noise in (0.0, NOISE):
        fast = make(starts, noise=noise).run().engine
        generic = make(starts, noise=noise)
        slow = simulate(generic.law, generic.episodes, replace(generic.options, fused=False))
        same(fast, slow, f"compiled against generic step, noise {noise}: ", tolerance)


COMPARE_STEPS = ("history_changes_nothing", "compiled_steps_change_nothing")
"""The checks that compare compiled steps with the generic step (they take a tolerance)."""
CHECKS = {f.__name__: f for f in (batch_is_its_episodes_and_any_cut, nan_episode_ends_alone,
                                   history_changes_nothing, compiled_steps_change_nothing)}
"""Every servo check by name."""
