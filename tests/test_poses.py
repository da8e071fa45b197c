"""Readable poses: the chapter's strings, tables, matrices, the canonical form and safety."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from vsexp.common.errors import SpecError
from vsexp.config.poses import format_pose, format_poses, parse_pose, pose_to_xyzrpy
from vsexp.geometry import se3

RNG = np.random.default_rng(12345)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("SE3()", np.eye(4)),
        ("SE3(1,1,-3)*SE3.Rz(0.6)", se3.trans(1, 1, -3) @ se3.rz(0.6)),
        ("SE3(-2.1, 0, -3)*SE3.Rz(5*pi/4)", se3.trans(-2.1, 0, -3) @ se3.rz(5 * math.pi / 4)),
        ("SE3.Rx(pi/2)*SE3(0,0,1)", se3.rx(math.pi / 2) @ se3.trans(0, 0, 1)),
        ("SE3.Ry(-0.3)", se3.ry(-0.3)),
        ("SE3.RPY(0.1, -0.2, 0.3)", se3.rpy(0.1, -0.2, 0.3)),
        ("SE3.Tz(-3) @ SE3.Tx(2**0.5)", se3.trans(math.sqrt(2), 0, -3)),
        ("SE3.Rz(90, 'deg')", se3.rz(math.pi / 2)),
        ("SE3.AngVec(pi/3, [0, 0, 2])", se3.rz(math.pi / 3)),
        ("(SE3(0,0,1)*SE3.Rx(0.1)).inv()", se3.inv(se3.trans(0, 0, 1) @ se3.rx(0.1))),
        ("SE3(0,0, -1)*SE3.Rz(pi)", se3.trans(0, 0, -1) @ se3.rz(math.pi)),
    ],
)
def test_strings(text: str, expected: np.ndarray) -> None:
    T = parse_pose(text)
    assert T.shape == (4, 4)
    np.testing.assert_allclose(T, expected, atol=1e-12)


def test_rpy_order_is_z_y_x() -> None:
    # R = Rz(yaw) Ry(pitch) Rx(roll), the toolbox's default
    T = parse_pose("SE3.RPY(0.1, 0.2, 0.3)")
    np.testing.assert_allclose(T, se3.rz(0.3) @ se3.ry(0.2) @ se3.rx(0.1), atol=1e-12)


def test_tables() -> None:
    np.testing.assert_allclose(parse_pose({"t": [1, 2, 3]}), se3.trans(1, 2, 3))
    T = parse_pose({"t": [1, 2, 3], "rpy": [0.1, 0.2, 0.3]})
    np.testing.assert_allclose(T, se3.trans(1, 2, 3) @ se3.rpy(0.1, 0.2, 0.3), atol=1e-12)
    T = parse_pose({"t": [0, 0, 1], "axis": [0, 0, 5], "angle": 0.6})
    np.testing.assert_allclose(T, se3.trans(0, 0, 1) @ se3.rz(0.6), atol=1e-12)
    T = parse_pose({"rpy": [0, 0, 90], "unit": "deg"})
    np.testing.assert_allclose(T, se3.rz(math.pi / 2), atol=1e-12)
    assert np.array_equal(parse_pose({}), np.eye(4))


def test_matrix() -> None:
    T = se3.trans(1, 2, 3) @ se3.rpy(0.3, -0.2, 1.0)
    np.testing.assert_allclose(parse_pose(T.tolist()), T)
    np.testing.assert_allclose(parse_pose(T), T)


@pytest.mark.parametrize(
    ("value", "fragment"),
    [
        ("SE3(1,2)", "SE3(x, y, z) takes 3 numbers"),
        ("SE3.Rzz(1)", "unknown constructor 'SE3.Rzz' (did you mean SE3.Rz?)"),
        ("SE3()+SE3()", "poses combine with * only"),
        ("SE3()*2", "arithmetic mixes a pose with a number"),
        ("2*pi", "the expression is a number, not a pose"),
        ("SE3(a, 0, 0)", "unknown name 'a'"),
        ("SE3(1,1,", "not a valid expression"),
        ("SE3.Rz(1, 'grad')", "unit must be 'rad' or 'deg'"),
        ("SE3.AngVec(1, [0, 0, 0])", "not all zero"),
        ("SE3(1/0, 0, 0)", "arithmetic error"),
        ("SE3(10**1000, 0, 0)", "exponent too large"),
        ("SE3(True, 0, 0)", "unexpected constant True"),
        ("SE3(x=1)", "keyword arguments are not accepted"),
        ("1+" * 900 + "SE3()", "nested too deeply"),
        ("S" * 3000, "longer than 2000 characters"),
        ({"t": [1, 2]}, "'t' must be a list of three numbers"),
        ({"tt": [1, 2, 3]}, "unknown pose field 'tt' (did you mean 't'?)"),
        ({"rpy": [0, 0, 1], "axis": [0, 0, 1], "angle": 1}, "either rpy or axis and angle"),
        ({"axis": [0, 0, 1]}, "needs both 'axis' and 'angle'"),
        ({"angle": "x", "axis": [0, 0, 1]}, "'angle' must be a number"),
        ([[1, 0], [0, 1]], "must be 4x4"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "orthonormal with determinant +1"),
        ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]], "last row must be"),
        (5, "got int 5; expected a product like"),
        (None, "got NoneType"),
    ],
)
def test_bad_poses(value: object, fragment: str) -> None:
    with pytest.raises(SpecError) as info:
        parse_pose(value, file="exp.toml", key="initial.pose")
    e = info.value
    assert e.file == "exp.toml" and e.key == "initial.pose"
    text = str(e)
    assert text.startswith("exp.toml: initial.pose: bad pose")
    assert fragment in text
    assert "\n" not in text


@pytest.mark.parametrize(
    "text",
    [
        "__import__('os').system('touch {marker}')",
        "open('{marker}', 'w')",
        "SE3.__class__.__subclasses__()",
        "(lambda: open('{marker}', 'w'))()",
        "[open('{marker}', 'w') for _ in [1]]",
        "SE3(1,1,1).__class__",
        "f'{{open(\"{marker}\", \"w\")}}'",
        "SE3(*[1,1,1])",
    ],
)
def test_nothing_is_executed(text: str, tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    with pytest.raises(SpecError):
        parse_pose(text.format(marker=marker))
    assert not marker.exists()


def _random_poses(n: int) -> np.ndarray:
    x = np.column_stack([RNG.uniform(-5, 5, (n, 3)), RNG.uniform(-math.pi, math.pi, (n, 1)),
                         RNG.uniform(-math.pi / 2, math.pi / 2, (n, 1)),
                         RNG.uniform(-math.pi, math.pi, (n, 1))])
    return se3.from_xyzrpy(x)


def test_format_round_trip() -> None:
    T = _random_poses(500)
    special = np.stack([se3.ry(math.pi / 2), se3.ry(-math.pi / 2) @ se3.rz(0.4),
                        se3.rz(math.pi), se3.rx(-math.pi), se3.trans(1e-13, 0, 0),
                        se3.trans(1234.5, -0.001, 3) @ se3.rx(1e-14)])
    for Ti in np.concatenate([T, special]):
        s = format_pose(Ti)
        assert s.startswith("SE3")
        np.testing.assert_allclose(parse_pose(s), Ti, atol=1e-9, rtol=0)


def test_format_canonical() -> None:
    assert format_pose(np.eye(4)) == "SE3()"
    assert format_pose(parse_pose("SE3(1,1,-3)*SE3.Rz(0.6)")) == "SE3(1,1,-3)*SE3.RPY(0,0,0.6)"
    assert format_pose(se3.trans(0.5, 0, -2)) == "SE3(0.5,0,-2)"
    assert format_pose(se3.rx(-0.25)) == "SE3.RPY(-0.25,0,0)"
    assert format_pose(se3.trans(-1e-15, 0, 0)) == "SE3()"  # no '-0'
    # equivalent spellings share one canonical string
    a = format_pose(parse_pose("SE3.Rz(0.6)*SE3.Tz(-3)"))
    b = format_pose(parse_pose({"t": [0, 0, -3], "rpy": [0, 0, 0.6]}))
    assert a == b


def test_format_poses_batch_matches_single() -> None:
    T = _random_poses(20)
    assert format_poses(T) == [format_pose(Ti) for Ti in T]


def test_pose_to_xyzrpy() -> None:
    x = pose_to_xyzrpy(parse_pose("SE3(1,2,3)*SE3.RPY(0.1,0.2,0.3)"))
    np.testing.assert_allclose(x, [1, 2, 3, 0.1, 0.2, 0.3], atol=1e-12)
    with pytest.raises(ValueError, match="expected a"):
        pose_to_xyzrpy(np.eye(3))
