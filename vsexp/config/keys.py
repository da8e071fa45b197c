"""The keys an experiment may give, one at a time and together: each value checked against its
declaration in `vsexp.config.params.PARAMS` (or a pose part, `PART_PARAMS`), its canonical form
and how a stored cell decodes back to it, `--set` overrides, the file's top keys, and the rules
between keys (`check_combination`: the law, the features, the depth source and the target fit
together; no target point behind the camera).

The sweep and the expectations are built on these; `vsexp.config.spec` composes them into an
`Experiment`.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from vsexp.common.errors import Source, SpecError
from vsexp.config.laws import (
    PLANE_PROBLEM,
    depth_problem,
    image_points_problem,
    jacobian_problem,
    law_problem,
    needs_plane,
    points_problem,
)
from vsexp.config.params import AXES, PARAMS, RETIRED_TYPES, Param
from vsexp.config.poses import POSE_PARTS, format_pose, parse_pose, with_parts
from vsexp.config.rig import rig_problem
from vsexp.config.subsets import subset_problem
from vsexp.control.arm_law import arm_problem
from vsexp.control.eye_to_hand import eye_to_hand_problem, is_eye_to_hand
from vsexp.control.frames import frames_problem
from vsexp.control.goal_motion import goal_problem
from vsexp.control.loop import loop_problem
from vsexp.control.simulator import simulator_problem
from vsexp.features.registry import feature_type as feature_of
from vsexp.geometry import targets

TOP_KEYS = ("name", "description", "seed")


_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


_WORDS = {"depth": ("true", "estimate", "filtered", "stereo"), "history": ("none", "full")}


MAX_DISTANCE = 1e6  # m: the largest |x|, |y|, |z| of a pose (beyond, it is a typo)


_INT64 = (-(1 << 63), (1 << 63) - 1)  # the range of an int kind: sweep tables store int64


_ANGLE_LIMIT = 4 * math.pi  # rad: the largest roll, pitch or yaw a pose part may be given


# The parts of every pose setting, keys of their own (`initial.pose.yaw`): derived from the pose
# kinds of PARAMS, so a pose setting added there has parts too. A part replaces that part of the
# pose's base value written as x, y, z, roll, pitch, yaw (`poses.with_parts`).
PART_PARAMS: dict[str, Param] = {
    f"{k}.{part}": Param(f"{k}.{part}", "float", None, f"{part} of {k} "
                         + ("(m)" if i < 3 else "(rad, SE3.RPY)"),
                         minimum=-(MAX_DISTANCE if i < 3 else _ANGLE_LIMIT),
                         maximum=MAX_DISTANCE if i < 3 else _ANGLE_LIMIT)
    for k, p in PARAMS.items() if p.kind == "pose" for i, part in enumerate(POSE_PARTS)}


KEYS = (*PARAMS, *PART_PARAMS)  # every key a file, a sweep or --set may give


def param(key: str) -> Param:
    """The declaration of a key: a PARAMS entry or a pose part."""
    return PARAMS[key] if key in PARAMS else PART_PARAMS[key]


def pose_part(key: str) -> tuple[str, int] | None:
    """(pose key, part index) of a part key such as `initial.pose.yaw`, None for other keys."""
    if key not in PART_PARAMS:
        return None
    pose, _, part = key.rpartition(".")
    return pose, POSE_PARTS.index(part)


def apply_parts(values: dict[str, Any]) -> dict[str, Any]:
    """`values` with its part keys folded into their poses (each pose's canonical string).

    `initial.pose = "SE3(1,1,-3)*SE3.Rz(0.6)"` with `initial.pose.z = -2` is that pose written
    as x, y, z, roll, pitch, yaw with z replaced: SE3(1,1,-2)*SE3.RPY(0,0,0.6).
    """
    parts: dict[str, dict[int, float]] = {}
    for k in [k for k in values if k in PART_PARAMS]:
        pose, i = pose_part(k)
        parts.setdefault(pose, {})[i] = float(values.pop(k))
    for pose, given in parts.items():
        T = parse_pose(values.get(pose) or targets.DESIRED_POSE, key=pose)
        values[pose] = format_pose(with_parts(T, given))
    return values


def suggest(word: str, candidates: Iterable[str]) -> str:
    """' (did you mean X?)' for the closest candidate, or '' when none is close."""
    close = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _show(v: Any) -> str:
    """A value as a message quotes it: strings quoted, booleans as TOML writes them."""
    if isinstance(v, bool):
        text = "true" if v else "false"
    elif isinstance(v, str | int | float):
        text = repr(v)
    else:
        text = json.dumps(v, default=str)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_bounds(key: str, x: float, src: Source, what: str = "") -> None:
    p = param(key)
    if math.isnan(x):
        raise src.error(key, f"{what}got NaN; expected a number")
    if p.maximum is not None and not x <= p.maximum:
        raise src.error(key, f"{what}got {x:g}; expected a number <= {p.maximum:g}")
    if p.minimum is not None:
        if p.exclusive_minimum and not x > p.minimum:
            raise src.error(key, f"{what}got {x:g}; expected a number > {p.minimum:g}")
        if not p.exclusive_minimum and not x >= p.minimum:
            raise src.error(key, f"{what}got {x:g}; expected a number >= {p.minimum:g}")


def _positive_numbers(key: str, v: Any, src: Source, what: str, strict: bool) -> list[float]:
    if not isinstance(v, list) or not v or not all(_is_number(x) for x in v):
        raise src.error(key, f"got {_show(v)}; expected {what}")
    out = [float(x) for x in v]
    if not all(math.isfinite(x) and (x > 0 if strict else x >= 0) for x in out):
        raise src.error(key, f"got {_show(v)}; expected {what}")
    return out


def check_value(key: str, value: Any, src: Source) -> Any:
    """The value of `key` validated against its PARAMS kind and bounds, in canonical Python form.

    Numbers become float (int kinds stay int), `depth = true` becomes "true", poses are checked but
    returned as written. Raises SpecError (via `src`) on any mismatch.
    """
    p = param(key)
    kind = p.kind
    if value is None:
        if p.default is None:
            return None
        raise src.error(key, "expected a value")
    if kind == "float":
        if not _is_number(value):
            raise src.error(key, f"got {_show(value)}; expected a number")
        if math.isinf(value) and not (value > 0 and p.extra.get("allow_inf")):
            raise src.error(key, f"got {value}; expected a finite number")
        _check_bounds(key, float(value), src)
        return float(value)
    if kind == "int":
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if not isinstance(value, int) or isinstance(value, bool):
            raise src.error(key, f"got {_show(value)}; expected an integer")
        if not _INT64[0] <= value <= _INT64[1]:  # stored as int64; a float would overflow too
            hi = f"{p.maximum:g}" if p.maximum is not None else f"{_INT64[1]} (int64)"
            raise src.error(key, f"got {_show(value)}; expected an integer <= {hi}")
        _check_bounds(key, value, src)
        return value
    if kind == "str":
        if key == "controller.type" and value in RETIRED_TYPES:
            raise src.error(key, retired_message(value))
        if not isinstance(value, str) or value not in p.choices:
            hint = suggest(value, p.choices) if isinstance(value, str) else ""
            raise src.error(key, f"got {_show(value)}{hint}; expected one of "
                            + ", ".join(f"'{c}'" for c in p.choices))
        return value
    if kind == "path":  # a file the run reads (render.file): read here, so a bad one fails now
        if not isinstance(value, str) or not value:
            raise src.error(key, f"got {_show(value)}; expected a file name")
        from vsexp.render.texture import TextureError, read_file

        try:
            read_file(value)
        except TextureError as e:
            raise src.error(key, str(e)) from None
        return value
    if kind == "floats":
        n = p.length
        want = f"a list of {n} numbers" if n else "a list of numbers"
        if (not isinstance(value, list) or (n is not None and len(value) != n)
                or not all(_is_number(x) and math.isfinite(x) for x in value)):
            raise src.error(key, f"got {_show(value)}; expected {want}")
        return [float(x) for x in value]
    if kind == "pose":
        t = parse_pose(value, file=src.file_for(key), key=key)[:3, 3]
        if not float(np.abs(t).max()) <= MAX_DISTANCE:
            raise src.error(key, f"pose {_show(value)} is {float(np.abs(t).max()):.3g} m from "
                            f"the origin along an axis; expected x, y, z within "
                            f"+-{MAX_DISTANCE:g} m")
        return value
    if kind == "points":
        return _check_points(key, value, src)
    if kind == "depth":
        if value is True:
            return "true"
        if isinstance(value, str) and value in _WORDS["depth"]:
            return value
        if _is_number(value):
            if not (math.isfinite(value) and value > 0):
                raise src.error(key, f"got {value:g}; expected a depth > 0 (m)")
            return float(value)
        if isinstance(value, list):
            return _positive_numbers(key, value, src, "one depth > 0 per target point", True)
        raise src.error(key, f"got {_show(value)}; expected 'true', 'estimate', 'filtered', "
                        "'stereo', a depth > 0 (m) or a list with one depth a point")
    if kind == "gain":
        if _is_number(value):
            if not (math.isfinite(value) and value > 0):
                raise src.error(key, f"got {value:g}; expected a gain > 0")
            return float(value)
        if isinstance(value, list) and len(value) == 6:
            return _positive_numbers(key, value, src, "six gains >= 0", False)
        raise src.error(key, f"got {_show(value)}; expected a gain > 0 or a list of six gains")
    if kind == "axes":
        return _check_axes(key, value, src)
    if kind == "history":
        if isinstance(value, str) and value in _WORDS["history"]:
            return value
        if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= _INT64[1]:
            return value
        hint = suggest(value, _WORDS["history"]) if isinstance(value, str) else ""
        raise src.error(key, f"got {_show(value)}{hint}; expected 'none', 'full' or a positive "
                        f"integer <= {_INT64[1]} (record every k-th step)")
    raise src.error(key, f"PARAMS kind {kind!r} is unknown to spec")  # a schema bug, not input


def _check_axes(key: str, value: Any, src: Source) -> list[str]:
    """A list of distinct velocity components (`params.AXES`), at least one, returned in twist
    order (the order they are written in does not change the law)."""
    names = ", ".join(f"'{a}'" for a in AXES)
    if not isinstance(value, list) or not all(isinstance(a, str) for a in value):
        raise src.error(key, f"got {_show(value)}; expected a list of axis names ({names})")
    if not value:
        raise src.error(key, f"got []: no axis is commanded; expected at least one of {names}")
    for a in value:
        if a not in AXES:
            raise src.error(key, f"unknown axis {a!r}{suggest(a, AXES)}; expected names of "
                            f"{names}")
    if len(set(value)) < len(value):
        twice = next(a for a in value if value.count(a) > 1)
        raise src.error(key, f"axis {twice!r} is named twice; expected distinct names")
    return [a for a in AXES if a in value]


def _check_points(key: str, value: Any, src: Source) -> list[list[float]]:
    cols = PARAMS[key].extra.get("columns")
    want = f"a list of [{', '.join('xyz'[:cols] if cols == 3 else 'uv')}] rows" if cols else \
        "a list of rows of numbers"
    want = PARAMS[key].extra.get("want", want)  # rows of another width say what they hold
    if not isinstance(value, list) or not value:
        raise src.error(key, f"got {_show(value)}; expected {want}")
    for i, row in enumerate(value):
        if (not isinstance(row, list) or (cols is not None and len(row) != cols)
                or not all(_is_number(x) and math.isfinite(x) for x in row)):
            raise src.error(key, f"row {i} is {_show(row)}; expected {want}")
    return [[float(x) for x in row] for row in value]


def canonical(key: str, value: Any) -> Any:
    """A checked value in the one form used for hashing and tables (a pose as `format_pose`)."""
    if value is not None and param(key).kind == "pose":
        return format_pose(parse_pose(value, key=key))
    return value


def id_text(v: Any) -> str:
    """A value as written in an episode id: numbers to 12 significant digits, lists as JSON."""
    if isinstance(v, float):
        return format(v, ".12g")
    if isinstance(v, list):
        return json.dumps(v, separators=(",", ":"))
    return str(v)


def decode_cell(key: str, cell: Any) -> Any:
    """Inverse of `vsexp.config.sweep`'s cell encoding: the parameter value stored in a table cell.

    Mixed or list-valued columns hold JSON text; a kind's own words ('true', 'full') stay strings.
    """
    if isinstance(cell, np.generic):
        cell = cell.item()
    kind = param(key).kind
    if isinstance(cell, str) and kind in ("depth", "history", "gain", "floats", "points", "axes"):
        if cell in _WORDS.get(kind, ()):
            return cell
        return json.loads(cell)
    if kind == "float" and cell is not None:
        return float(cell)
    return cell


def flatten(table: Mapping[str, Any], prefix: str, src: Source, where: str) -> dict[str, Any]:
    """Dotted PARAMS keys -> values from nested tables, accepting `[a] b = 1` and `"a.b" = 1`.

    A path stops at the first PARAMS key (so a pose table stays whole); an unknown path is an
    error with a did-you-mean. `where` is the key path prefix used in messages.
    """
    out: dict[str, Any] = {}
    for k, v in table.items():
        path = f"{prefix}.{k}" if prefix else str(k)
        full = f"{where}.{path}" if where else path
        if path in PARAMS or path in PART_PARAMS:
            out[path] = v
        elif isinstance(v, Mapping) and any(p.startswith(path + ".") for p in PARAMS):
            out.update(flatten(v, path, src, where))
        else:
            section = path.split(".", 1)[0]
            keys = [p.split(".", 1)[1] for p in PARAMS if p.startswith(section + ".")]
            known = f"; keys of [{section}]: " + ", ".join(keys) if keys else \
                "; expected a parameter key such as controller.gain"
            raise src.error(full, "unknown key" + suggest(path, KEYS) + known)
    return out


def parse_override(text: str) -> tuple[str, Any]:
    key, eq, raw = text.partition("=")
    key = key.strip()
    if not eq or not key or not re.fullmatch(r"[A-Za-z0-9_.\-]+", key):
        raise SpecError("--set", key or None, f"got {text!r}; expected key=value, for example "
                        "controller.gain=0.1")
    raw = raw.strip()
    try:
        parsed = parse_toml(f"v = {raw}", "the value")
        value = parsed["v"] if list(parsed) == ["v"] else raw
    except tomllib.TOMLDecodeError:
        value = raw
    except ValueError as e:
        raise SpecError("--set", key, str(e)) from None
    return key, value


def check_top(raw: Mapping[str, Any], path: Path, src: Source) -> tuple[str, str, int]:
    name = raw.get("name", path.stem)
    if not isinstance(name, str) or not _NAME_RE.match(name):
        origin = "" if "name" in raw else " (from the file name; set name = \"...\")"
        raise src.error("name", f"got {_show(name)}{origin}; expected 1-100 letters, digits, "
                        "'_', '-' or '.', starting with a letter or digit")
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise src.error("description", f"got {_show(description)}; expected a string")
    seed = raw.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
        raise src.error("seed", f"got {_show(seed)}; expected an integer in [0, 2**63)")
    return name, description, seed


def n_target_points(params: Mapping[str, Any]) -> int:
    """Number of goal points of a parameter set."""
    t = params["target.type"]
    if t == "grid":
        return int(params["target.n"]) ** 2
    if t == "circle":
        return int(params["target.n"])
    return len(params["target.points"] or ())


def check_combination(params: Mapping[str, Any], src: Source, episode: str = "",
                      keys: Iterable[str] = ()) -> None:
    """Settings that must agree with each other, for one parameter set.

    `episode` names the episode in messages when the set comes from a sweep; `keys` are the swept
    keys, used to blame the sweep rather than the base value.
    """
    swept = set(keys)
    at = f" (episode {episode})" if episode else ""

    def err(key: str, message: str, *causes: str) -> SpecError:
        """Blame the first swept key among the causes (a sweep made the clash), else `key`."""
        culprit = next((k for k in (key, *causes) if k in swept), key)
        return src.error(f"sweep.{culprit}" if culprit in swept else culprit, message + at)

    ctype, ttype = params["controller.type"], params["target.type"]
    choice = params.get("controller.law", "auto")
    if problem := law_problem(ctype, choice):
        raise err("controller.law", problem, "controller.type")
    if problem := jacobian_problem(ctype, params.get("controller.jacobian"), choice):
        raise err("controller.jacobian", problem, "controller.law", "controller.type")
    if ttype == "points" and params["target.points"] is None:
        raise err("target.points", "target.type = 'points' needs target.points, a list of "
                  "[x, y, z] rows", "target.type")
    if ttype != "points" and params["target.points"] is not None:
        raise err("target.points", f"only used with target.type = 'points', not '{ttype}'",
                  "target.type")
    n = n_target_points(params)
    if params["desired.pstar"] is not None:
        if problem := image_points_problem(ctype, choice):
            raise err("desired.pstar", problem, "controller.type", "controller.law")
        if len(params["desired.pstar"]) != n:
            raise err("desired.pstar", f"{len(params['desired.pstar'])} points given; expected "
                      f"{n}, one per target point", "target.n", "target.points", "target.type")
    if problem := points_problem(ctype, n, choice):
        raise err("target.n", problem, "controller.type", "target.type", "target.points")
    if found := subset_problem(params, n):
        raise err(*found, "target.subset", "target.n", "target.points", "target.type")
    if needs_plane(ctype, choice) and ttype == "points":
        P = np.asarray(params["target.points"], dtype=float)
        if not targets.is_planar(P):
            raise err("target.points", PLANE_PROBLEM.format(law=ctype), "controller.type")
    if (kind := feature_of(ctype)) is not None and kind.target_problem is not None and \
            (problem := kind.target_problem(targets.goal_points_of(params))):
        raise err("target.points", problem, "controller.type", "target.type", "target.n")
    depth = params["controller.depth"]
    if problem := depth_problem(ctype, depth, choice):
        raise err("controller.depth", problem, "controller.type")
    if isinstance(depth, list) and len(depth) != n and not is_eye_to_hand(params):
        raise err("controller.depth", f"{len(depth)} depths given; expected {n}, one per target "
                  "point", "target.n", "target.points", "target.type")
    if found := loop_problem(params):
        raise err(*found, "loop.period", "robot.tau", "robot.wn", "robot.zeta")
    if found := simulator_problem(params):
        raise err(*found, "controller.law", "controller.type")
    if found := goal_problem(params):
        raise err(*found, "goal.motion", "controller.feedforward", "controller.law")
    if found := arm_problem(params):
        raise err(*found, "robot.arm")
    if found := eye_to_hand_problem(params, parse_pose):
        raise err(*found, "controller.law", "controller.type")
    if found := rig_problem(params):
        raise err(*found, "controller.law", "controller.depth", "desired.pose", "target.type")
    if found := frames_problem(params):
        raise err(*found, "record.history", "loop.simulator")
    gain = params["controller.gain"]
    if isinstance(gain, list) and not any(g > 0 for g in gain):
        raise err("controller.gain", "all six gains are zero; expected at least one > 0")
    if params["desired.pstar"] is None and not is_eye_to_hand(params):  # (its own check)
        desired = parse_pose(params["desired.pose"] or targets.DESIRED_POSE)
        Z = targets.goal_points_of(params, desired)[:, 2]
        if np.any(Z <= 0):
            raise err("desired.pose", f"goal point {int(np.argmax(Z <= 0))} is behind the camera "
                      f"at the desired pose (Z = {Z.min():.3g} m); expected all Z > 0: "
                      "desired.pose is the goal seen from the desired camera (Cd_T_G), not a "
                      f"world-from-camera pose; {targets.DESIRED_POSE} puts the goal 1 m ahead",
                      "target.points", "target.side", "target.radius")


def depths_in_camera(points_w: np.ndarray, T_w_c: np.ndarray) -> np.ndarray:
    """Z (M, N) of world points (M, N, 3) or (N, 3) in the frames of cameras T_w_c (M, 4, 4)."""
    R, t = T_w_c[:, :3, :3], T_w_c[:, :3, 3]
    P = np.broadcast_to(points_w, (len(T_w_c), *np.shape(points_w)[-2:]))
    return np.einsum("mk,mnk->mn", R[:, :, 2], P - t[:, None, :])


def retired_message(kind: str) -> str:
    """Why a former controller type (`params.RETIRED_TYPES`) is refused, and what replaces it."""
    return (f"got '{kind}', which is not a control law (it servoes nothing: it is drawn from "
            f"the camera model alone); write it as the analysis [analysis] type = "
            f"\"{RETIRED_TYPES[kind]}\" with settings velocity, f, depth and grid (see "
            "experiments/chapter/flowfield.toml)")


FOCAL_PX = (1.0, 1e8)
"""The focal lengths in pixels (camera.f or model.f over camera.rho) a servo can mean. Below one
pixel everything within 45 degrees of the optical axis images within a pixel of the principal
point, so every target is smaller than a pixel at any distance and an error of a pixel is the
whole image; above 1e8 pixels a 1 mm feature 1 m away spans 1e5 pixels, more than the largest
image (65,536 pixels a side) by orders of magnitude. The default camera: 8e-3 / 10e-6 = 800."""


def check_focal_scale(values: Mapping[str, tuple[float, float] | None], src: Source,
                      blame: Mapping[str, str]) -> None:
    """Refuse a camera whose focal length in pixels can leave FOCAL_PX: `values` holds the
    (smallest, largest) value each of camera.f, model.f and camera.rho takes over the sweep
    (None: model.f unset, the true camera's), `blame` the key a message names for each (its
    sweep block where it is swept)."""
    rho_lo, rho_hi = values["camera.rho"]
    for f_key in ("camera.f", "model.f"):
        if values[f_key] is None:
            continue
        f_lo, f_hi = values[f_key]
        for f, rho, bad in ((f_lo, rho_hi, f_lo / rho_hi < FOCAL_PX[0]),
                            (f_hi, rho_lo, f_hi / rho_lo > FOCAL_PX[1])):
            if not bad:
                continue
            ratio = f / rho
            culprit = f_key if abs(math.log10(f / 8e-3)) >= abs(math.log10(rho / 10e-6)) \
                else "camera.rho"
            what = (f"everything within 45 degrees of the optical axis images within {ratio:.3g}"
                    " px of the principal point: no target spans a pixel" if ratio < 1 else
                    f"a 1 mm feature 1 m away would span {ratio * 1e-3:.3g} px")
            raise src.error(blame.get(culprit, culprit),
                            f"{f_key} / camera.rho = {f:g} m / {rho:g} m = {ratio:.3g} px: "
                            f"{what}; expected a focal length of {FOCAL_PX[0]:g} to "
                            f"{FOCAL_PX[1]:g} pixels (the default 8e-3 m / 10e-6 m = 800 px)")


MAX_NESTING = 32
"""The deepest a file or a `--set` value may nest tables and lists (the deepest meaningful, an
[expect] `where` of diagonal gains, is 6): deeper input is refused before any recursive code
(the TOML parser's own recursion, JSON, the checks) reads it."""


def nesting_depth(value: Any, limit: int = MAX_NESTING) -> int:
    """How deep `value` nests dicts and lists (a scalar 0), counted without recursion and
    stopping past `limit`."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict | list):
            d += 1
            deepest = max(deepest, d)
            if deepest > limit:
                return deepest
            stack.extend((x, d) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


def parse_toml(text: str, what: str) -> dict[str, Any]:
    """`tomllib.loads(text)`, refusing input nested deeper than MAX_NESTING (ValueError naming
    `what`) whether the parser's recursion or the result shows it; TOMLDecodeError as tomllib."""
    try:
        parsed = tomllib.loads(text)
    except RecursionError:
        parsed = None
    if parsed is None or nesting_depth(parsed) > MAX_NESTING:
        raise ValueError(f"{what} nests lists or tables more than {MAX_NESTING} deep; expected "
                         f"at most {MAX_NESTING} levels")
    return parsed
