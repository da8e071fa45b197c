"""Features own their measurement (`features.base.Measurement`): `measure` returns a `Batch`
holding s and whatever else the feature keeps, `interaction` receives it, and it compacts with
the episodes, stacked parts included; the episodes' law and feature parameters compact alike."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vsexp.control.engine import _subset, observe
from vsexp.features.base import Measurement, StackMeasurement
from vsexp.geometry import se3
from vsexp.geometry.camera import CentralCamera
from vsexp.run.servo import PBVS, IBVSEllipse

cam = CentralCamera()
POSES = se3.trans(0.5, 0.4, -1) @ se3.rz(0.4) @ se3.exp(
    np.random.default_rng(3).normal(scale=0.05, size=(5, 6)))


def test_a_stack_measures_its_parts_and_hands_each_its_own_record():
    servo = IBVSEllipse(cam, pose0=POSES, record="none")
    ep, stack = servo.episodes, servo.law.features
    obs = observe(ep, ep.T0, 0, False)[0]
    meas = stack.measure(obs, ep.cam_model)
    assert isinstance(meas, StackMeasurement) and len(meas.parts) == len(stack.features) == 2
    assert all(isinstance(m, Measurement) for m in meas.parts)
    np.testing.assert_array_equal(meas.s, np.concatenate([m.s for m in meas.parts], axis=1))
    L = stack.interaction(meas, stack.depth_true(obs), ep.cam_model)
    parts = [f.interaction(m, d, ep.cam_model) for f, m, d in
             zip(stack.features, meas.parts, stack.depth_true(obs), strict=True)]
    np.testing.assert_array_equal(L, np.concatenate(parts, axis=1))


def test_a_measurement_compacts_with_the_episodes_parts_and_extra_fields_too():
    @dataclass
    class Kept(Measurement):  # a feature that keeps the points behind its s
        points: np.ndarray | None = None

    keep = np.array([True, False, True, True, False])
    inner = Kept(np.arange(10.0).reshape(5, 2), np.arange(30.0).reshape(5, 3, 2))
    outer = StackMeasurement(inner.s.copy(), (inner, Measurement(np.arange(5.0)[:, None])))
    got = outer.take(keep)
    np.testing.assert_array_equal(got.s, outer.s[keep])
    assert isinstance(got.parts[0], Kept)
    np.testing.assert_array_equal(got.parts[0].points, inner.points[keep])
    np.testing.assert_array_equal(got.parts[1].s, np.arange(5.0)[keep, None])


def test_the_law_and_feature_parameters_compact_with_the_episodes():
    keep = np.array([False, True, True, False, True])
    for servo in (IBVSEllipse(cam, pose0=POSES, record="none", depth=1.2),
                  PBVS(cam, pose0=POSES, record="none")):
        ep = servo.episodes
        sub = _subset(ep, keep)
        for name in ("law_params", "feature_params"):
            whole, part = getattr(ep, name), getattr(sub, name)
            assert (whole is None) == (part is None)
            if whole is None:
                continue
            for field, value in vars(whole).items():
                if isinstance(value, np.ndarray):
                    np.testing.assert_array_equal(getattr(part, field), value[keep])
                elif isinstance(value, Measurement):  # the desired measurement, parts and all
                    np.testing.assert_array_equal(getattr(part, field).s, value.s[keep])
        assert (ep.law_params is None) != (ep.feature_params is None)  # PBVS: law; IBVS: feature
