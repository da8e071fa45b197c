"""The fused steps of point IBVS on an arm (`vsexp.control.fused_arm`) against the generic step
(the arm law's `halted` with `arm_kernels.arm_step` inside, `control.arm_law`): the same
statuses and steps, metrics and poses to `ARM_TOLERANCE`, over a batch that mixes damping,
clamped and stopping joint limits, joint speed limits, the camera's speed limit, noise and
every Jacobian policy; bit-identical across batch cuts; constants the kernel writes out are the
sources'."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import vsexp
from vsexp.common.metrics import CODES
from vsexp.control import arm_law, fused_arm
from vsexp.control.engine import simulate
from vsexp.control.law import compiled_stepper
from vsexp.geometry import se3
from vsexp.geometry.arm_models import ARMS
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import build

cam = CentralCamera()
PANDA = ARMS["panda"]
B = 8


def _batch(noise: float, jacobian: str = "current", arm: str = "panda", B: int = B,
           rows=slice(None)):
    """B episodes about the default goal, from joints near the nominal configuration, two at
    the first joint's upper limit (one stopping, one clamping) and two at its lower one."""
    rng = np.random.default_rng(5)
    model = ARMS[arm]
    poses = se3.trans(0, 0, -1) @ se3.exp(rng.normal(scale=0.15, size=(B, 6)))
    q0 = [(model.qn + rng.uniform(-0.2, 0.2, model.n)).tolist() for _ in range(B)]
    for b, end in ((2, 0), (3, 1), (4, 1), (6, 0)):
        q0[b] = model.qn.tolist()
        q0[b][0] = float(model.qlim[end, 0]) + (1e-3 if end == 0 else -1e-3)
    pick = lambda x: (x if isinstance(x, list) else np.asarray(x).tolist())[rows]  # noqa: E731
    settings = {"robot.arm": arm, "robot.q0": pick(q0),
                "robot.damping": pick(np.resize([0, 0, 0.05, 0, 0, 0.2, 0, 0], B)),
                "robot.limits": pick(np.resize(["stop", "clamp", "stop", "stop", "clamp",
                                                "stop", "stop", "stop"], B)),
                "robot.speed_limits": pick(np.resize(["on", "off"], B)),
                "loop.period": pick(np.resize([1, 1, 0.02, 1, 1, 1, 0.05, 1], B))}
    return build("ibvs", cam, vsexp.mkgrid(2, 0.5), poses[rows],
                 seed=np.arange(B)[rows], record="none", niter=100, noise=noise, gain=0.3,
                 jacobian=jacobian, vmax=np.resize([np.inf] * 4 + [0.05] * 4, B)[rows],
                 settings=settings)


CLAMPED = 4
"""The episode clamped at a joint limit for most of its steps: there the step is not smooth in
the joints (a joint clamped or not by the sign of a rounding-sized difference), and the generic
step itself moves its path length by some 3e-6 when the start moves by 1e-15 (measured); the
noise's last-bit differences (libm's log and cos against numpy's) grow so to some 6e-5 over
100 steps. `CLAMPED_TOLERANCE` holds it (its status and steps are equal all the same)."""
CLAMPED_TOLERANCE = 1e-3


def _close(a, b, tol, loose=()):
    """Equal statuses and steps; metrics and poses within tol, the episodes `loose` within
    `CLAMPED_TOLERANCE`."""
    assert list(a.status) == list(b.status)
    np.testing.assert_array_equal(a.steps, b.steps)
    t = np.full(len(a.status), tol)
    t[list(loose)] = CLAMPED_TOLERANCE
    for name in a.metrics:
        x, y = np.asarray(a.metrics[name]), np.asarray(b.metrics[name])
        both = np.isnan(x) & np.isnan(y)
        assert np.all(both | (np.abs(x - y) <= t * (1 + np.abs(y)))), name
    assert np.all(np.abs(a.pose - b.pose) <= t[:, None, None])


def _same(a, b):
    """The same statuses, steps, metrics and poses, to the bit."""
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.steps, b.steps)
    for name in a.metrics:
        np.testing.assert_array_equal(a.metrics[name], b.metrics[name], err_msg=name)
    np.testing.assert_array_equal(a.pose, b.pose)


@pytest.mark.parametrize("noise, jacobian", [(0.0, "current"), (0.5, "current"),
                                             (0.5, "mean"), (0.0, "desired")])
def test_the_fused_arm_steps_equal_the_generic_step(noise, jacobian):
    servo = _batch(noise, jacobian)
    assert compiled_stepper(servo.law, servo.episodes, servo.options) is not None
    fast = simulate(servo.law, servo.episodes, servo.options)
    slow = simulate(servo.law, servo.episodes, replace(servo.options, fused=False))
    if noise:  # libm's log and cos in the noise against numpy's: rounding
        _close(fast, slow, fused_arm.ARM_TOLERANCE, (CLAMPED,))
    else:  # the same operations in the same order: the same bits
        _same(fast, slow)
    codes = set(fast.status[fast.steps > 0])  # decided in the fused steps (after step 0)
    assert CODES["converged"] in codes
    assert CODES["joint_limit"] in codes or jacobian != "current"
    assert np.all(np.isfinite(fast.metrics["joint_path"]))


def test_the_fused_arm_steps_are_bit_identical_across_batch_cuts():
    B = fused_arm.LANES + 6  # more episodes than lanes: lanes handed on
    whole = _batch(0.5, B=B)
    a = simulate(whole.law, whole.episodes, whole.options)
    for rows in (slice(0, 5), slice(5, B)):
        part = _batch(0.5, B=B, rows=rows)
        b = simulate(part.law, part.episodes, part.options)
        np.testing.assert_array_equal(a.status[rows], b.status)
        np.testing.assert_array_equal(a.steps[rows], b.steps)
        for name in a.metrics:
            np.testing.assert_array_equal(a.metrics[name][rows], b.metrics[name], err_msg=name)
        np.testing.assert_array_equal(a.pose[rows], b.pose)


def test_the_puma_on_the_fused_steps():
    servo = _batch(0.0, arm="puma560")
    fast = simulate(servo.law, servo.episodes, servo.options)
    _same(fast, simulate(servo.law, servo.episodes, replace(servo.options, fused=False)))


def test_only_point_ibvs_gets_the_fused_arm_steps():
    poses = se3.trans(0, 0, -1)[None]
    for kind, settings in (("ibvs", {"controller.jacobian": "current"}), ("pbvs", {}),
                           ("ibvs_lines", {})):
        servo = build(kind, cam, vsexp.mkgrid(2, 0.5), poses, record="none",
                      settings={"robot.arm": "panda", **settings})
        assert (compiled_stepper(servo.law, servo.episodes, servo.options) is not None) \
            == (kind == "ibvs"), kind
    kept = build("ibvs", cam, vsexp.mkgrid(2, 0.5), poses, record="full",
                 settings={"robot.arm": "panda"})
    assert kept.run().history["step"].size > 0  # a kept history: the generic step


def test_constants_written_out_in_the_kernel_are_the_sources_values():
    assert fused_arm.BOUNDED == arm_law._BOUNDED and fused_arm.MARGIN == arm_law._MARGIN
    assert (fused_arm.JOINT_LIMIT, fused_arm.ARM_SINGULAR, fused_arm.UNREACHABLE) == \
        (arm_law.JOINT_LIMIT, arm_law.ARM_SINGULAR, arm_law.UNREACHABLE)
