"""parse_poses, the batched reading of sweep tables, against parse_pose value by value."""

import numpy as np
import pytest

from vsexp.common.errors import SpecError
from vsexp.config.poses import format_poses, parse_pose, parse_poses
from vsexp.geometry import se3


def _same_bits(a, b):
    return np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b))


def test_same_matrices_as_parse_pose_bit_for_bit():
    rng = np.random.default_rng(2)
    T = se3.trans(1, 1, -3) @ se3.exp(rng.normal(scale=0.5, size=(300, 6)))
    T[:3, :3, :3] = se3.rpy(0.3, np.pi / 2, -0.2)[:3, :3]  # gimbal lock
    values = [*format_poses(T), "SE3(1,2,3)*SE3.RPY(-0.5,0,0)", "SE3(-0,1,2)*SE3.RPY(0,0,-0)",
              "SE3(1,1,-3)*SE3.Rz(0.6)", "SE3()", {"t": [0, 0, 1], "rpy": [0.1, 0, 0]},
              np.eye(4).tolist(), "SE3.RPY(0.1,0.2,0.3)"]
    values = values + values[:50]  # repeats
    batch = parse_poses(values)
    for v, T_b in zip(values, batch, strict=True):
        assert _same_bits(T_b, parse_pose(v)), v


@pytest.mark.parametrize("bad", [
    "SE3(01,0,0)*SE3.RPY(0,0,0)",  # a leading zero is no Python literal
    "SE3(\u0661,0,0)*SE3.RPY(0,0,0)",  # a non-ASCII digit
    "SE3(" + "9" * 400 + ".0,0,0)*SE3.RPY(0,0,0)",  # not finite
    "SE3(1,0,0)*SE3.RPY(0,0,0" + " " * 2000 + ")",  # too long
    "SE3(1,0)*SE3.RPY(0,0,0)",
    "SE3(" + "9" * 400 + ",0,0)",  # an integer too large for a float
])
def test_what_parse_pose_refuses_is_refused(bad):
    with pytest.raises(SpecError):
        parse_pose(bad, key="initial.pose")
    with pytest.raises(SpecError):
        parse_poses(["SE3()", bad], key="initial.pose")
