"""Readable SE(3) poses: what a user writes in an experiment file, turned into a 4x4 matrix.

Accepted forms (angles in radians unless a unit says otherwise):

- a product string in the chapter's vocabulary, factors joined by `*` (or `@`)::

      "SE3(1,1,-3)*SE3.Rz(0.6)"     "SE3()"     "SE3.Rx(pi/2)*SE3(0,0,1)"
      "SE3.RPY(0.1,0.2,0.3)"        "SE3.Tz(-3)"  "SE3.AngVec(pi/4, [0,0,1])"
      "SE3.Rz(30, 'deg')"           "(SE3(0,0,1)*SE3.Rx(0.1)).inv()"

  `SE3(x,y,z)` is a translation, `SE3.Tx/Ty/Tz(d)` one along an axis, `SE3.Rx/Ry/Rz(a)` a
  rotation, `SE3.RPY(roll,pitch,yaw)` is R = Rz(yaw) Ry(pitch) Rx(roll), `SE3.AngVec(a, v)` a
  rotation by `a` about the axis `v`; `.inv()` inverts. Numbers may be arithmetic with `pi`
  (`5*pi/4`, `-pi/2`, `2**0.5`). The string is parsed with `ast` against a whitelist of nodes and
  evaluated by a small interpreter: nothing a user writes is ever executed by Python.
- a table of parts `{x = 0, y = 0, z = -1, roll = 0, pitch = 0, yaw = 0.6}`, the pose
  `SE3(x,y,z) * SE3.RPY(roll,pitch,yaw)` (the same matrix, to the bit, as that string), or
  `{t = [x, y, z], rpy = [roll, pitch, yaw]}`, or `{t = [x, y, z], axis = [ax, ay, az],
  angle = a}`; every field is optional (a missing part is zero); add `unit = "deg"` for degrees.
- a 4x4 nested list (or array), checked to be a rigid motion.

`format_pose` writes the canonical string `SE3(x,y,z)*SE3.RPY(r,p,y)`, which `parse_pose` reads
back to within 1e-9; it is what sweep tables store, so Parquet columns stay readable.
"""

from __future__ import annotations

import ast
import difflib
import math
import re
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vsexp.common.errors import SpecError
from vsexp.geometry import se3

if TYPE_CHECKING:
    import pyarrow as pa

Array = NDArray[np.float64]

_MAX_TEXT = 2000  # longest pose string accepted: a pose is a handful of factors
_DIGITS = 12  # decimals kept by format_pose: exact to 5e-13, far inside the 1e-9 promise
_EXPECTED = (
    "expected a product like \"SE3(1,1,-3)*SE3.Rz(0.6)\", a table "
    "{x = 0, y = 0, z = -1, roll = 0, pitch = 0, yaw = 0.6}, {t = [x,y,z], rpy = [r,p,y]} or "
    "{t = [...], axis = [...], angle = a}, or a 4x4 matrix"
)
_NAMES = {"pi": math.pi, "tau": math.tau}
POSE_PARTS = ("x", "y", "z", "roll", "pitch", "yaw")  # a pose as SE3(x,y,z) * SE3.RPY(r,p,y)
_TABLE_KEYS = (*POSE_PARTS, "t", "rpy", "axis", "angle", "unit")


class _PoseSyntaxError(Exception):
    """Internal: a problem in a pose string, turned into a SpecError by `parse_pose`."""


def _unit(args: list[Any], n_angles: int, what: str) -> float:
    """Scale factor from an optional trailing unit string ('rad' or 'deg')."""
    if len(args) == n_angles + 1 and isinstance(args[-1], str):
        unit = args.pop()
        if unit not in ("rad", "deg"):
            raise _PoseSyntaxError(f"{what}: unit must be 'rad' or 'deg', not {unit!r}")
        return math.pi / 180 if unit == "deg" else 1.0
    return 1.0


def _numbers(args: list[Any], n: int, what: str) -> list[float]:
    if len(args) != n or not all(isinstance(a, float) for a in args):
        raise _PoseSyntaxError(f"{what} takes {n} number{'s' if n != 1 else ''}")
    return args


def _c_se3(args: list[Any]) -> Array:
    if not args:
        return np.eye(4)
    if len(args) == 1 and isinstance(args[0], list):
        args = list(args[0])
    x, y, z = _numbers(args, 3, "SE3(x, y, z)")
    return se3.trans(x, y, z)


def _c_rot(fn: Callable[[float], Array], name: str) -> Callable[[list[Any]], Array]:
    def build(args: list[Any]) -> Array:
        k = _unit(args, 1, name)
        (a,) = _numbers(args, 1, f"{name}(angle)")
        return fn(a * k)

    return build


def _c_trans(axis: int, name: str) -> Callable[[list[Any]], Array]:
    def build(args: list[Any]) -> Array:
        (d,) = _numbers(args, 1, f"{name}(distance)")
        t = [0.0, 0.0, 0.0]
        t[axis] = d
        return se3.trans(*t)

    return build


def _c_rpy(args: list[Any]) -> Array:
    k = _unit(args, 3, "SE3.RPY")
    if len(args) == 1 and isinstance(args[0], list):
        args = list(args[0])
    r, p, y = _numbers(args, 3, "SE3.RPY(roll, pitch, yaw)")
    return se3.rpy(r * k, p * k, y * k)


def _c_angvec(args: list[Any]) -> Array:
    k = _unit(args, 2, "SE3.AngVec")
    if len(args) != 2 or not isinstance(args[0], float) or not isinstance(args[1], list):
        raise _PoseSyntaxError("SE3.AngVec takes an angle and an axis [ax, ay, az]")
    return _angle_axis(args[0] * k, args[1], "SE3.AngVec axis")


_CONSTRUCTORS: dict[str, Callable[[list[Any]], Array]] = {
    "SE3": _c_se3,
    "SE3.Rx": _c_rot(se3.rx, "SE3.Rx"),
    "SE3.Ry": _c_rot(se3.ry, "SE3.Ry"),
    "SE3.Rz": _c_rot(se3.rz, "SE3.Rz"),
    "SE3.Tx": _c_trans(0, "SE3.Tx"),
    "SE3.Ty": _c_trans(1, "SE3.Ty"),
    "SE3.Tz": _c_trans(2, "SE3.Tz"),
    "SE3.RPY": _c_rpy,
    "SE3.AngVec": _c_angvec,
}


def _angle_axis(angle: float, axis: Any, what: str) -> Array:
    v = np.asarray(axis, dtype=float)
    n = float(np.linalg.norm(v)) if v.shape == (3,) else 0.0
    if v.shape != (3,) or not np.all(np.isfinite(v)) or n < 1e-12:
        raise _PoseSyntaxError(f"{what} must be three numbers, not all zero")
    return se3.angle_axis(angle, v / n)


def _dotted(node: ast.expr) -> str | None:
    """'SE3.Rz' for the attribute chain SE3.Rz, None for anything else."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = _dotted(node.value)
        return None if base is None else f"{base}.{node.attr}"
    return None


def _eval(node: ast.AST) -> Any:
    """Evaluate the whitelisted subset: numbers (float), lists of numbers, strings, poses."""
    if isinstance(node, ast.Expression):
        return _eval(node.body)
    if isinstance(node, ast.Constant):
        if isinstance(node.value, bool) or not isinstance(node.value, int | float | str):
            raise _PoseSyntaxError(f"unexpected constant {node.value!r}")
        if isinstance(node.value, str):
            return node.value
        try:
            return float(node.value)
        except OverflowError:
            raise _PoseSyntaxError(f"number too large: {str(node.value)[:20]}...") from None
    if isinstance(node, ast.Name):
        if node.id in _NAMES:
            return _NAMES[node.id]
        raise _PoseSyntaxError(f"unknown name {node.id!r} (numbers may use pi)")
    if isinstance(node, ast.List | ast.Tuple):
        items = [_eval(e) for e in node.elts]
        if not all(isinstance(i, float) for i in items):
            raise _PoseSyntaxError("a list may hold numbers only")
        return items
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        v = _eval(node.operand)
        if not isinstance(v, float):
            raise _PoseSyntaxError("a sign applies to a number only")
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.BinOp):
        return _binop(node)
    if isinstance(node, ast.Call):
        return _call(node)
    raise _PoseSyntaxError(f"unexpected {type(node).__name__.lower()} in a pose")


def _binop(node: ast.BinOp) -> Any:
    a, b = _eval(node.left), _eval(node.right)
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        if isinstance(node.op, ast.Mult | ast.MatMult):
            return a @ b
        raise _PoseSyntaxError("poses combine with * only")
    if not (isinstance(a, float) and isinstance(b, float)):
        raise _PoseSyntaxError("arithmetic mixes a pose with a number; poses combine with *")
    op = node.op
    try:
        if isinstance(op, ast.Add):
            return a + b
        if isinstance(op, ast.Sub):
            return a - b
        if isinstance(op, ast.Mult):
            return a * b
        if isinstance(op, ast.Div):
            return a / b
        if isinstance(op, ast.Pow):
            if abs(b) > 64:
                raise _PoseSyntaxError("exponent too large")
            return float(a**b)
    except (ZeroDivisionError, OverflowError, TypeError) as e:
        raise _PoseSyntaxError(f"arithmetic error: {e}") from None
    raise _PoseSyntaxError(f"operator {type(op).__name__} is not allowed (use + - * / **)")


def _call(node: ast.Call) -> Array:
    if node.keywords:
        raise _PoseSyntaxError("keyword arguments are not accepted")
    if isinstance(node.func, ast.Attribute) and node.func.attr == "inv" and not node.args:
        T = _eval(node.func.value)
        if isinstance(T, np.ndarray):
            return se3.inv(T)
    name = _dotted(node.func)
    if name not in _CONSTRUCTORS:
        close = difflib.get_close_matches(name or "", list(_CONSTRUCTORS), n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise _PoseSyntaxError(
            f"unknown constructor {name or ast.unparse(node.func)!r}{hint}; known: "
            + ", ".join(_CONSTRUCTORS)
        )
    return _CONSTRUCTORS[name]([_eval(a) for a in node.args])


def _parse_string(text: str) -> Array:
    if len(text) > _MAX_TEXT:
        raise _PoseSyntaxError(f"longer than {_MAX_TEXT} characters")
    try:
        tree = ast.parse(text.strip(), mode="eval")
        T = _eval(tree)
    except (SyntaxError, ValueError):
        raise _PoseSyntaxError(f"not a valid expression; {_EXPECTED}") from None
    except RecursionError:
        raise _PoseSyntaxError("nested too deeply") from None
    if not isinstance(T, np.ndarray):
        raise _PoseSyntaxError("the expression is a number, not a pose")
    return T


def _vector(table: Mapping[str, Any], name: str) -> Array:
    v = table[name]
    ok = isinstance(v, list | tuple | np.ndarray) and len(v) == 3
    if ok:
        ok = all(isinstance(x, int | float | np.number) and not isinstance(x, bool) for x in v)
    arr = np.asarray(v, dtype=float) if ok else None
    if arr is None or not np.all(np.isfinite(arr)):
        raise _PoseSyntaxError(f"'{name}' must be a list of three numbers")
    return arr


def _parse_table(table: Mapping[str, Any]) -> Array:
    for k in table:
        if k not in _TABLE_KEYS:
            close = difflib.get_close_matches(str(k), _TABLE_KEYS, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise _PoseSyntaxError(f"unknown pose field '{k}'{hint}; fields: "
                                   + ", ".join(_TABLE_KEYS))
    unit = table.get("unit", "rad")
    if unit not in ("rad", "deg"):
        raise _PoseSyntaxError(f"unit must be 'rad' or 'deg', not {unit!r}")
    k = math.pi / 180 if unit == "deg" else 1.0
    if any(p in table for p in POSE_PARTS):
        return _parse_parts(table, k)
    t = _vector(table, "t") if "t" in table else np.zeros(3)
    if "rpy" in table and ("axis" in table or "angle" in table):
        raise _PoseSyntaxError("give either rpy or axis and angle, not both")
    if "rpy" in table:
        R = se3.rpy(*(_vector(table, "rpy") * k))
    elif "axis" in table or "angle" in table:
        if "axis" not in table or "angle" not in table:
            raise _PoseSyntaxError("an axis-angle pose needs both 'axis' and 'angle'")
        angle = table["angle"]
        if isinstance(angle, bool) or not isinstance(angle, int | float) or not math.isfinite(
            angle
        ):
            raise _PoseSyntaxError("'angle' must be a number")
        R = _angle_axis(float(angle) * k, table["axis"], "'axis'")
    else:
        R = np.eye(4)
    R[:3, 3] = t
    return R


def _parse_parts(table: Mapping[str, Any], k: float) -> Array:
    """{x, y, z, roll, pitch, yaw} (missing parts zero): SE3(x,y,z) * SE3.RPY(r,p,y), computed
    as the string form computes it, so both give the same bits."""
    clash = [f for f in ("t", "rpy", "axis", "angle") if f in table]
    if clash:
        raise _PoseSyntaxError(f"give the parts x, y, z, roll, pitch, yaw or '{clash[0]}', not "
                               "both")
    x = []
    for p in POSE_PARTS:
        v = table.get(p, 0.0)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise _PoseSyntaxError(f"'{p}' must be a number")
        x.append(float(v))
    return _c_se3(x[:3]) @ _c_rpy([x[3] * k, x[4] * k, x[5] * k])


def with_parts(T: ArrayLike, parts: Mapping[int, ArrayLike]) -> Array:
    """Poses (B, 4, 4) with some parts replaced: each pose written as its parts
    (x, y, z, roll, pitch, yaw; `pose_to_xyzrpy`), part i set to `parts[i]` (scalar or (B,)),
    and composed again as SE3(x,y,z) * SE3.RPY(r,p,y).

    This is what a pose key's part keys (`initial.pose.yaw`) mean: the parts not given keep the
    base pose's values. Roll-pitch-yaw is not unique at pitch = +-pi/2; there the base pose's
    roll is 0 and its yaw carries the whole rotation about z.
    """
    T = np.asarray(T, dtype=float)
    x = _xyzrpy(T.reshape(-1, 4, 4))
    n = max([len(x), *(np.size(v) for v in parts.values())])
    x = np.array(np.broadcast_to(x, (n, 6)))
    for i, v in parts.items():
        x[:, i] = v
    out = se3.trans(x[:, 0], x[:, 1], x[:, 2]) @ se3.rpy(x[:, 3], x[:, 4], x[:, 5])
    single = T.ndim == 2 and all(np.ndim(v) == 0 for v in parts.values())
    return out[0] if single else out


def _check_matrix(value: Any) -> Array:
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise _PoseSyntaxError("a matrix pose must hold numbers only") from None
    if T.shape != (4, 4):
        raise _PoseSyntaxError(f"a matrix pose must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise _PoseSyntaxError("a matrix pose must be finite")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise _PoseSyntaxError("a matrix pose's last row must be [0, 0, 0, 1]")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise _PoseSyntaxError("a matrix pose's rotation must be orthonormal with determinant +1")
    return T


def parse_pose(value: Any, *, file: object = None, key: str | None = None) -> Array:
    """A (4, 4) world-from-frame matrix from any accepted pose form (module docstring).

    Raises SpecError(file, key, ...) saying what was wrong and what forms are expected.
    """
    try:
        if isinstance(value, str):
            with np.errstate(all="ignore"):  # a non-finite result is refused just below
                T = _parse_string(value)
        elif isinstance(value, Mapping):
            T = _parse_table(value)
        elif isinstance(value, list | tuple | np.ndarray):
            T = _check_matrix(value)
        else:
            raise _PoseSyntaxError(f"got {type(value).__name__} {value!r}; {_EXPECTED}")
    except _PoseSyntaxError as e:
        shown = repr(value) if len(repr(value)) <= 80 else repr(value)[:77] + "..."
        raise SpecError(file, key, f"bad pose {shown}: {e}") from None
    if not np.all(np.isfinite(T)):
        raise SpecError(file, key, f"pose {value!r} is not finite")
    return np.array(T, dtype=float)


_LITERAL = r"-?(?:0|[1-9][0-9]*)(?:\.[0-9]+)?"  # a Python number literal, ASCII digits only
_THREE = rf"({_LITERAL}),({_LITERAL}),({_LITERAL})"
_CANONICAL = re.compile(rf"SE3\({_THREE}\)\*SE3\.RPY\({_THREE}\)")  # format_pose's full form


def parse_poses(values: Sequence[Any], *, key: str | None = None) -> Array:
    """`parse_pose` of every value, (n, 4, 4), each distinct value parsed once.

    The canonical strings `format_pose` writes (what sweep tables hold, a different one per
    episode in a random sweep) are read with one pattern and evaluated together, as the same
    product `SE3(x,y,z) * SE3.RPY(r,p,y)` `parse_pose` evaluates: the same matrices, without
    interpreting thousands of expressions one at a time. Anything else, or anything the
    pattern admits that does not convert to finite numbers, goes through `parse_pose`. A float
    (4, 4) ndarray is taken as it is: a matrix the sweep made (`pose_of_parts`, or a pose it
    parsed), which is how the runner hands a worker its poses.
    """
    out = np.empty((len(values), 4, 4))
    canonical: dict[str, list[int]] = {}
    for i, v in enumerate(values):
        if isinstance(v, str) and len(v) <= _MAX_TEXT and _CANONICAL.fullmatch(v):
            canonical.setdefault(v, []).append(i)
    if canonical:
        x = np.array([_CANONICAL.fullmatch(v).groups() for v in canonical], dtype=float)
        finite = np.all(np.isfinite(x), axis=1)
        if not finite.all():  # a number too long for a float: parse_pose says so
            parse_pose(list(canonical)[int(np.argmin(finite))], key=key)
        T = se3.trans(x[:, 0], x[:, 1], x[:, 2]) @ se3.rpy(x[:, 3], x[:, 4], x[:, 5])
        for Ti, rows in zip(T, canonical.values(), strict=True):
            out[rows] = Ti
    parsed: dict[str, Array] = {}
    for i, v in enumerate(values):
        if isinstance(v, np.ndarray) and v.shape == (4, 4) and v.dtype == float:
            out[i] = v  # a matrix the sweep made (`pose_of_parts`, a parsed pose): as it is
        elif not (isinstance(v, str) and v in canonical):
            k = repr(v)
            if k not in parsed:
                parsed[k] = parse_pose(v, key=key)
            out[i] = parsed[k]
    return out


def _num(x: float) -> str:
    """A number (a Python float: numpy scalars are many times slower here) rounded to _DIGITS
    decimals, written without trailing zeros ('-0' as '0')."""
    s = f"{x:.{_DIGITS}f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _format_row(x: list[float]) -> str:
    t = [_num(v) for v in x[:3]]
    r = [_num(v) for v in x[3:]]
    parts = []
    if any(v != "0" for v in t):
        parts.append(f"SE3({','.join(t)})")
    if any(v != "0" for v in r):
        parts.append(f"SE3.RPY({','.join(r)})")
    return "*".join(parts) or "SE3()"


def format_pose(T: ArrayLike) -> str:
    """Canonical readable string of a pose (4, 4): "SE3(x,y,z)*SE3.RPY(r,p,y)".

    A zero translation or rotation is left out ("SE3.RPY(...)", "SE3(...)"), the identity is
    "SE3()". Numbers are rounded to 12 decimals; `parse_pose` reads the string back within 1e-9.
    """
    return _format_row(np.round(pose_to_xyzrpy(T), _DIGITS).tolist())


def format_poses(T: ArrayLike) -> list[str]:
    """`format_pose` of every pose in a batch (B, 4, 4), converting the angles in one call."""
    return format_parts(rounded_parts(T))


def rounded_parts(T: ArrayLike) -> Array:
    """(B, 6): the parts x, y, z, roll, pitch, yaw of poses (B, 4, 4) as their canonical text
    writes them (rounded to _DIGITS decimals, no negative zero): the numbers of `format_poses`
    without the text. `format_parts` writes them, `pose_of_parts` composes them."""
    return np.round(_xyzrpy(np.asarray(T, dtype=float).reshape(-1, 4, 4)), _DIGITS) + 0.0


def format_parts(x: ArrayLike) -> list[str]:
    """The canonical text of each row of `rounded_parts` (B, 6): `format_poses` of the poses."""
    x = np.asarray(x, dtype=float).reshape(-1, 6)
    return [t for start in range(0, len(x), _TEXT_BATCH)
            for t in parts_text(x[start:start + _TEXT_BATCH]).to_pylist()]


_TEXT_BATCH = 1 << 16  # rows written at once: bounds the Arrow arrays of a long list's text


def parts_text(x: ArrayLike) -> pa.StringArray:
    """`format_parts(x)` as an Arrow string array (B,), written by array operations: no Python
    string per pose (what a runs table stores for a random pose, a chunk at a time)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    x = np.asarray(x, dtype=float).reshape(-1, 6)
    n = len(x)
    words = _numbers_text(x.T.reshape(-1))  # part i of row r at i n + r
    zero = pc.equal(words, "0").to_numpy(zero_copy_only=False).reshape(6, n)
    part = [words.slice(i * n, n) for i in range(6)]
    moved, turned = ~zero[:3].all(axis=0), ~zero[3:].all(axis=0)
    t = pc.binary_join_element_wise("SE3(", pc.binary_join_element_wise(*part[:3], ","), ")", "")
    r = pc.binary_join_element_wise("SE3.RPY(", pc.binary_join_element_wise(*part[3:], ","), ")",
                                    "")
    text = pc.binary_join_element_wise(pc.if_else(pa.array(moved), t, ""),
                                       pc.if_else(pa.array(moved & turned), "*", ""),
                                       pc.if_else(pa.array(turned), r, ""), "")
    return pc.if_else(pa.array(moved | turned), text, "SE3()")


_EXACT = 1e3
"""Numbers below this magnitude are written from their product with 1e12 (`_numbers_text`):
that product is below 2^50, so it is rounded by at most 1/16 of a unit; larger ones (a
translation over a kilometre) `_num` writes."""


def _numbers_text(v: Array) -> pa.StringArray:
    """`_num` of each number (n,), as an Arrow string array, written from N = rint(v 1e12)
    where |v| < `_EXACT` and the computed product is within 1/4 of N: the exact product is then
    within 1/4 + 1/16 < 1/2 of N, so N is what rounding v to 12 decimals gives, and the text is
    its sign, N // 10^12 and the fraction's digits without trailing zeros (no '-0'). Every
    number of `rounded_parts` is such (it is within 1e-13 of a 12-decimal number); any other
    number `_num` writes itself."""
    import pyarrow as pa
    import pyarrow.compute as pc

    with np.errstate(invalid="ignore", over="ignore"):
        scaled = v * 10.0**_DIGITS
        n = np.rint(scaled)
        exact = (np.abs(v) < _EXACT) & (np.abs(scaled - n) <= 0.25)
    whole, fraction = np.divmod(np.abs(np.where(exact, n, 0.0)).astype(np.int64), 10**_DIGITS)
    # the fraction's digits with their leading zeros (a leading 1 added, then cut off), its
    # trailing zeros dropped
    decimals = pc.utf8_rtrim(pc.utf8_slice_codeunits(
        pc.cast(pa.array(fraction + 10**_DIGITS), pa.string()), 1), characters="0")
    has = pa.array(fraction != 0)
    text = pc.binary_join_element_wise(
        pc.if_else(pa.array(n < 0), "-", ""), pc.cast(pa.array(whole), pa.string()),
        pc.if_else(has, ".", ""), pc.if_else(has, decimals, ""), "")
    if not exact.all():
        other = ~exact
        text = pc.replace_with_mask(text, pa.array(other),
                                    pa.array([_num(x) for x in v[other].tolist()], pa.string()))
    return text


def pose_of_parts(x: ArrayLike, rpy: Callable[..., Array] = se3.rpy) -> Array:
    """(B, 4, 4): the matrices `parse_poses` reads from `format_parts(x)`, bit for bit, made
    without the text: rows of `rounded_parts` (a decimal read back from its 12-decimal text is
    the same double), composed the way each form of the text is (SE3(x,y,z)*SE3.RPY(r,p,y) as
    one product, a pure translation or rotation alone, the identity for SE3()). The runner
    sends a worker these, and stores the text. rpy: `se3.rpy`, or its compiled twin (the
    same bits)."""
    x = np.asarray(x, dtype=float).reshape(-1, 6)
    moved, turned = (x[:, :3] != 0).any(axis=1), (x[:, 3:] != 0).any(axis=1)
    out = np.broadcast_to(np.eye(4), (len(x), 4, 4)).copy()
    for rows, make in (
            (moved & turned, lambda v: se3.trans(v[:, 0], v[:, 1], v[:, 2])
             @ rpy(v[:, 3], v[:, 4], v[:, 5])),
            (moved & ~turned, lambda v: se3.trans(v[:, 0], v[:, 1], v[:, 2])),
            (~moved & turned, lambda v: rpy(v[:, 3], v[:, 4], v[:, 5]))):
        if rows.any():
            out[rows] = make(x[rows])
    return out


def _xyzrpy(T: Array) -> Array:
    # At pitch = ±pi/2 roll and yaw are not unique; scipy warns and picks roll = 0, which still
    # composes to the same matrix, so the warning says nothing a pose's reader needs.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "Gimbal lock", UserWarning)
        return se3.to_xyzrpy(T)


def pose_to_xyzrpy(T: ArrayLike) -> Array:
    """(6,) translation and roll-pitch-yaw of a pose (4, 4), R = Rz(yaw) Ry(pitch) Rx(roll)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"pose_to_xyzrpy: expected a (4, 4) matrix, got shape {T.shape}")
    return _xyzrpy(T)
