"""Load and validate an experiment file: TOML in, a checked `Experiment` out.

Layout of a file::

    name = "ibvs-gain"            # default: the file's stem; letters, digits, '_', '-', '.'
    description = "..."
    seed = 0                      # master seed: every episode's seed derives from it
    [camera]  [model]  [target]  [controller]  [initial]  [desired]  [noise]  [record]
    ...                           # the dotted keys of `vsexp.params.PARAMS`, e.g. controller.gain
    [sweep]                       # see `vsexp.sweep`
    [expect]                      # see `vsexp.expect`

`--set key=value` overrides (`load_experiment(path, overrides)`) take a dotted key (a base key such
as `controller.gain`, `seed`, `sweep.repeats`, `sweep.grid.noise.sigma`, `expect.median_steps.max`)
and a TOML value (`0.1`, `[1, 2]`, `{min = 0.9}`); anything that is not valid TOML is taken as a
bare string, so `--set initial.pose=SE3(0,0,-2)` works unquoted.

Every pose setting also has six part keys, derived from the pose kinds of `PARAMS`
(`PART_PARAMS`: `initial.pose.x`, `.y`, `.z`, `.roll`, `.pitch`, `.yaw`), to set (`--set
initial.pose.z=-2`, `"initial.pose.z" = -2`) or sweep: a part replaces that part of the pose's
base value written as x, y, z, roll, pitch, yaw (`apply_parts`).

Everything is checked before anything runs, against the single schema `PARAMS`: unknown keys (with
a did-you-mean), wrong types, impossible values, poses that do not parse, settings that do not fit
together (desired image points for a control law that has none), target points behind the camera at
the initial pose of any episode. Each mistake raises one `SpecError` naming the file (or `--set`),
the key path and what was expected.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
import re
import stat
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vsexp import targets
from vsexp.errors import Source, SpecError
from vsexp.laws import (
    PLANE_PROBLEM,
    depth_problem,
    needs_plane,
    points_problem,
    takes_image_points,
)
from vsexp.params import PARAMS, RETIRED_TYPES, Param
from vsexp.poses import POSE_PARTS, format_pose, parse_pose, with_parts
from vsexp.subsets import subset_problem
from vsexp.values import canonical_json, jsonable

if TYPE_CHECKING:
    from vsexp.expect import Expect
    from vsexp.sweep import Sweep

# Used for spec_hash when the package does not define vsexp.ENGINE_VERSION.
FALLBACK_ENGINE_VERSION = "0"

TOP_KEYS = ("name", "description", "seed")
SECTIONS = tuple(dict.fromkeys(k.split(".", 1)[0] for k in PARAMS))
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
_WORDS = {"depth": ("true", "estimate"), "history": ("none", "full")}
_MAX_FILE = 1 << 20  # an experiment file is a page of text; refuse anything absurd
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


# --------------------------------------------------------------------------- values, one key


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
        raise src.error(key, f"got {_show(value)}; expected 'true', 'estimate', a depth > 0 (m) "
                        "or a list with one depth a point")
    if kind == "gain":
        if _is_number(value):
            if not (math.isfinite(value) and value > 0):
                raise src.error(key, f"got {value:g}; expected a gain > 0")
            return float(value)
        if isinstance(value, list) and len(value) == 6:
            return _positive_numbers(key, value, src, "six gains >= 0", False)
        raise src.error(key, f"got {_show(value)}; expected a gain > 0 or a list of six gains")
    if kind == "history":
        if isinstance(value, str) and value in _WORDS["history"]:
            return value
        if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= _INT64[1]:
            return value
        hint = suggest(value, _WORDS["history"]) if isinstance(value, str) else ""
        raise src.error(key, f"got {_show(value)}{hint}; expected 'none', 'full' or a positive "
                        f"integer <= {_INT64[1]} (record every k-th step)")
    raise src.error(key, f"PARAMS kind {kind!r} is unknown to spec")  # a schema bug, not input


def _check_points(key: str, value: Any, src: Source) -> list[list[float]]:
    cols = PARAMS[key].extra.get("columns")
    want = f"a list of [{', '.join('xyz'[:cols] if cols == 3 else 'uv')}] rows" if cols else \
        "a list of rows of numbers"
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


def decode_cell(key: str, cell: Any) -> Any:
    """Inverse of `vsexp.sweep`'s cell encoding: the parameter value stored in a table cell.

    Mixed or list-valued columns hold JSON text; a kind's own words ('true', 'full') stay strings.
    """
    if isinstance(cell, np.generic):
        cell = cell.item()
    kind = param(key).kind
    if isinstance(cell, str) and kind in ("depth", "history", "gain", "floats", "points"):
        if cell in _WORDS.get(kind, ()):
            return cell
        return json.loads(cell)
    if kind == "float" and cell is not None:
        return float(cell)
    return cell


# --------------------------------------------------------------------------- file structure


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


def _parse_override(text: str) -> tuple[str, Any]:
    key, eq, raw = text.partition("=")
    key = key.strip()
    if not eq or not key or not re.fullmatch(r"[A-Za-z0-9_.\-]+", key):
        raise SpecError("--set", key or None, f"got {text!r}; expected key=value, for example "
                        "controller.gain=0.1")
    raw = raw.strip()
    try:
        parsed = tomllib.loads(f"v = {raw}")
        value = parsed["v"] if list(parsed) == ["v"] else raw
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def _read(path: Path) -> tuple[str, dict[str, Any]]:
    """Text and TOML of an experiment file: a regular file of at most `_MAX_FILE` bytes.

    The file is checked with `os.stat` before it is opened, opened without blocking (a FIFO
    swapped in afterwards does not hang) and read to at most one byte past the limit, so a device
    such as /dev/zero or a huge file costs nothing.
    """
    try:
        info = os.stat(path)
        if stat.S_ISDIR(info.st_mode):
            raise SpecError(path, None, "is a directory; expected an experiment .toml file")
        if not stat.S_ISREG(info.st_mode):
            raise SpecError(path, None, "not a regular file (a device, FIFO or socket); expected "
                            "an experiment .toml file")
        if info.st_size > _MAX_FILE:
            raise SpecError(path, None, f"larger than {_MAX_FILE} bytes; not an experiment file")
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        with os.fdopen(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):  # replaced since the stat
                raise SpecError(path, None, "not a regular file; expected an experiment .toml "
                                "file")
            data = f.read(_MAX_FILE + 1)
    except FileNotFoundError:
        raise SpecError(path, None, "no such experiment file") from None
    except IsADirectoryError:
        raise SpecError(path, None, "is a directory; expected an experiment .toml file") from None
    except OSError as e:
        raise SpecError(path, None, f"cannot read: {e.strerror}") from None
    if len(data) > _MAX_FILE:
        raise SpecError(path, None, f"larger than {_MAX_FILE} bytes; not an experiment file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise SpecError(path, None, "not UTF-8 text; expected a TOML file") from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(path, None, f"TOML syntax error: {e}") from None


# --------------------------------------------------------------------------- the experiment


class _Memo(dict):
    """A per-object memo that is not shipped to worker processes (it pickles empty)."""

    def __reduce__(self):
        return (_Memo, ())


@dataclass(frozen=True, eq=False)
class Experiment:
    """A validated experiment: base parameters, sweep and expectations, plus its identity."""

    name: str
    description: str
    path: Path
    text: str
    base: dict[str, Any]
    sweep: Sweep
    expect: Expect
    seed: int
    spec_hash: str = ""
    overrides: tuple[str, ...] = ()
    source: Source = field(default_factory=lambda: Source("<spec>"))
    # the expanded sweep, computed once (validation, planning and running all need it)
    cache: dict[str, Any] = field(default_factory=lambda: _Memo(), repr=False)
    report: Any = None  # the [report] table (`vsexp.plotspec.Report`), None when not given

    def resolved(self) -> dict[str, Any]:
        """JSON-able resolved spec: every key with its value (defaults filled, poses canonical)."""
        return {
            "name": self.name,
            "description": self.description,
            "seed": self.seed,
            "base": {k: jsonable(canonical(k, v)) for k, v in self.base.items()},
            "sweep": jsonable(self.sweep.resolved()),
            "expect": jsonable(self.expect.resolved()),
            **({"report": self.report.resolved()} if self.report is not None else {}),
        }


def compute_hash(resolved: Mapping[str, Any]) -> str:
    """sha256 of what decides the results: seed, base values, sweep and the engine version.

    Name, description and [expect] are left out: editing them changes no stored number, so it
    must not force a rerun. Base values equal to their defaults are left out too, so a release
    that adds a setting keeps every stored experiment's hash; a release that changes a default
    bumps `vsexp.ENGINE_VERSION` instead.
    """
    import vsexp

    version = getattr(vsexp, "ENGINE_VERSION", FALLBACK_ENGINE_VERSION)
    defaults = {k: jsonable(canonical(k, p.default)) for k, p in PARAMS.items()}
    base = {k: v for k, v in resolved["base"].items() if defaults.get(k, object()) != v}
    payload = {"seed": resolved["seed"], "base": base, "sweep": resolved["sweep"],
               "engine_version": version}
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()


def _fold_parts(base: dict[str, Any], src: Source) -> None:
    """Fold the base values' pose parts into their poses, and check the poses that result."""
    keys = [k for k in base if k in PART_PARAMS]
    apply_parts(base)
    for pose in dict.fromkeys(pose_part(k)[0] for k in keys):
        check_value(pose, base[pose], src)


def _check_parts_unswept(given: Mapping[str, Any], sweep: Sweep, src: Source) -> None:
    """A base part of a swept pose would be folded into a base value that is never used."""
    for k in given:
        if k in PART_PARAMS and pose_part(k)[0] in sweep.swept_keys():
            raise src.error(k, f"{pose_part(k)[0]} is swept, so a base value of its part has no "
                            f"effect; sweep {k} beside it instead")


def retired_message(kind: str) -> str:
    """Why a former controller type (`params.RETIRED_TYPES`) is refused, and what replaces it."""
    return (f"got '{kind}', which is not a control law (it servoes nothing: it is drawn from "
            f"the camera model alone); write it as the analysis [analysis] type = "
            f"\"{RETIRED_TYPES[kind]}\" with settings velocity, f, depth and grid (see "
            "experiments/chapter/flowfield.toml)")


def _refuse_retired(raw: Mapping[str, Any], src: Source) -> None:
    """A file written for a former controller type gets one error naming its replacement,
    before its other keys (a flow field's velocity and grid) are refused as unknown."""
    controller = raw.get("controller")
    sweep = raw.get("sweep") if isinstance(raw.get("sweep"), Mapping) else {}
    found = [("controller.type", controller.get("type"))] if isinstance(controller, Mapping) \
        else [("controller.type", raw.get("controller.type"))]
    for block in ("grid", "zip"):
        table = sweep.get(block)
        if isinstance(table, Mapping):
            values = table.get("controller.type", [])
            found += [(f"sweep.{block}.controller.type", v)
                      for v in (values if isinstance(values, list) else [values])]
    for key, kind in found:
        if isinstance(kind, str) and kind in RETIRED_TYPES:
            raise src.error(key, retired_message(kind))


def _check_top(raw: Mapping[str, Any], path: Path, src: Source) -> tuple[str, str, int]:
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


def load_experiment(path: str | Path, overrides: Sequence[str] = ()) -> Experiment:
    """Read, override and validate an experiment file; raise SpecError on the first mistake."""
    from vsexp import expect as expect_mod
    from vsexp import sweep as sweep_mod  # these import spec: imported here to avoid a cycle

    path = Path(path)
    text, raw = _read(path)
    if "analysis" in raw:  # a camera-model analysis, not a servo sweep: vsexp.analysis
        from vsexp.analysis.study import load_study

        return load_study(path, text, raw, overrides)
    parsed = [_parse_override(o) for o in overrides]
    src = Source(path, {k for k, _ in parsed})
    _refuse_retired(raw, src)

    top: dict[str, Any] = {}
    given: dict[str, Any] = {}
    sweep_raw: dict[str, Any] = {}
    expect_raw: dict[str, Any] = {}
    for k, v in raw.items():
        if k == "report":  # the figures a study wants: vsexp.plotspec
            continue
        if k in TOP_KEYS:
            top[k] = v
        elif k in ("sweep", "expect") and not isinstance(v, Mapping):
            raise src.error(k, f"got {_show(v)}; expected a table [{k}]")
        elif k == "sweep":
            sweep_raw = v
        elif k == "expect":
            expect_raw = v
        elif k in SECTIONS and isinstance(v, Mapping):
            given.update(flatten(v, k, src, ""))
        elif k in KEYS:  # a quoted dotted key at the top: "camera.f" = 0.008
            given[k] = v
        elif k in SECTIONS:
            raise src.error(k, f"got {_show(v)}; expected a table [{k}] of "
                            + ", ".join(p.split(".", 1)[1] for p in PARAMS if
                                        p.startswith(k + ".")))
        else:
            known = (*TOP_KEYS, *SECTIONS, "sweep", "expect", "report")
            hint = suggest(k, KEYS if "." in k else known)  # "initial.pose.yew" = ...
            raise src.error(k, f"unknown key{hint}; expected a known top-level key "
                            "or table: " + ", ".join(known))
    sweep_flat = sweep_mod.flatten_sweep(sweep_raw, src) if "sweep" in raw else None
    expect_flat = expect_mod.flatten_expect(expect_raw, src)

    for key, value in parsed:
        if key in TOP_KEYS:
            top[key] = value
        elif key in KEYS:
            given[key] = value
        elif key == "sweep" or key.startswith("sweep."):
            sweep_flat = sweep_mod.apply_override(sweep_flat, key, value, src)
        elif key == "expect" or key.startswith("expect."):
            expect_mod.apply_override(expect_flat, key, value, src)
        else:
            known = (*TOP_KEYS, *KEYS)
            raise SpecError("--set", key, "unknown key" + suggest(key, known) + "; expected a "
                            "parameter key, name, seed, sweep.<...> or expect.<...>")

    for key, _ in parsed:  # `sweep.<key>` is the grid axis: blame --set for its errors too
        if key.startswith("sweep.") and key.removeprefix("sweep.") in KEYS:
            src.overridden.add("sweep.grid." + key.removeprefix("sweep."))
    name, description, seed = _check_top(top, path, src)
    base = {k: p.default for k, p in PARAMS.items()}
    for k, v in given.items():
        base[k] = check_value(k, v, src)
    _fold_parts(base, src)
    sweep = sweep_mod.parse_sweep(sweep_flat, src)
    expect = expect_mod.parse_expect(expect_flat, src, sweep)
    for key, _ in parsed:  # a swept key's base value is never used: the override would be lost
        if key in sweep.swept_keys():
            raise SpecError("--set", key, "this key is swept, so a base value has no effect; "
                            f"override the sweep instead (--set sweep.<block>.{key}=[...])")
    _check_parts_unswept(given, sweep, src)

    from vsexp.plotspec import parse_report

    report = parse_report(raw["report"], src, sweep, base) if "report" in raw else None
    exp = Experiment(name=name, description=description, path=path, text=text, base=base,
                     sweep=sweep, expect=expect, seed=seed, overrides=tuple(overrides), source=src,
                     report=report)
    object.__setattr__(exp, "spec_hash", compute_hash(exp.resolved()))
    sweep_mod.validate_episodes(exp)
    check_unused(exp, given)
    return exp


# --------------------------------------------------------------------------- episode checks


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
    if ttype == "points" and params["target.points"] is None:
        raise err("target.points", "target.type = 'points' needs target.points, a list of "
                  "[x, y, z] rows", "target.type")
    if ttype != "points" and params["target.points"] is not None:
        raise err("target.points", f"only used with target.type = 'points', not '{ttype}'",
                  "target.type")
    n = n_target_points(params)
    if params["desired.pstar"] is not None:
        if not takes_image_points(ctype):
            raise err("desired.pstar", f"desired image points need controller.type = 'ibvs', "
                      f"not '{ctype}'; give desired.pose instead", "controller.type")
        if len(params["desired.pstar"]) != n:
            raise err("desired.pstar", f"{len(params['desired.pstar'])} points given; expected "
                      f"{n}, one per target point", "target.n", "target.points", "target.type")
    if problem := points_problem(ctype, n):
        raise err("target.n", problem, "controller.type", "target.type", "target.points")
    if found := subset_problem(params, n):
        raise err(*found, "target.subset", "target.n", "target.points", "target.type")
    if needs_plane(ctype) and ttype == "points":
        P = np.asarray(params["target.points"], dtype=float)
        if not targets.is_planar(P):
            raise err("target.points", PLANE_PROBLEM.format(law=ctype), "controller.type")
    depth = params["controller.depth"]
    if problem := depth_problem(ctype, depth):
        raise err("controller.depth", problem, "controller.type")
    if isinstance(depth, list) and len(depth) != n:
        raise err("controller.depth", f"{len(depth)} depths given; expected {n}, one per target "
                  "point", "target.n", "target.points", "target.type")
    gain = params["controller.gain"]
    if isinstance(gain, list) and not any(g > 0 for g in gain):
        raise err("controller.gain", "all six gains are zero; expected at least one > 0")
    if params["desired.pstar"] is None:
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


# --------------------------------------------------------------------------- unused settings


def _where(key: str, values: Sequence[Any], swept: bool) -> str:
    """How a message states the values a key takes: `k = 'v'`, `k unset` or, swept,
    `k takes 'a', 'b' here`."""
    if not swept:
        return f"{key} unset" if values[0] is None else f"{key} = {_show(values[0])}"
    shown = [_show(v) for v in values[:4]] + (["..."] if len(values) > 4 else [])
    return f"{key} takes {', '.join(shown)} here"


def _needs(key: str, values: Sequence[Any]) -> str:
    """How a message states a `used_when` condition: `k = 'a'`, `k in 'a', 'b'`, `k unset`."""
    if list(values) == [None]:
        return f"{key} unset"
    if len(values) == 1:
        return f"{key} = {_show(values[0])}"
    return f"{key} in " + ", ".join(_show(v) for v in values)


def _combinations(exp: Experiment, keys: list[str]) -> Any:
    """The distinct combinations of swept `keys` that the episodes take, one row each.

    The sweep is a product of blocks (`vsexp.sweep.Expansion`), so the combinations are the
    product of each block's distinct rows over its own keys: never the whole episode table.
    """
    import pandas as pd

    from vsexp.sweep import expansion

    ex = expansion(exp)
    table = pd.DataFrame(index=[0])
    for j in sorted({ex.where[k] for k in keys}):
        own = [k for k in keys if ex.where[k] == j]
        rows = pd.DataFrame({k: ex.blocks[j].cells[k] for k in own})
        rows = rows.loc[~rows.astype(str).duplicated()]  # cells may be lists: compare as text
        table = table.merge(rows.reset_index(drop=True), how="cross")
    return table


def check_unused(exp: Experiment, given: Iterable[str]) -> None:
    """Refuse a setting the experiment gives (in the file, by --set or as a swept key) that no
    episode reads, by its `PARAMS` entry's `used_by` and `used_when` (`vsexp.params`).

    A swept controller.type (or a swept condition key) makes a setting fine as soon as one
    episode reads it. Vectorised over the episode table, which is consulted only when a key the
    rules read is swept. Raises SpecError naming the key, the controller type and what to do.
    """
    import pandas as pd

    sw = exp.sweep
    block = {k: b for b in ("grid", "zip", "random") for k in getattr(sw, b)}
    rule_keys = {"controller.type", *(c for p in PARAMS.values() for c in p.used_when)}
    varying = sorted(k for k in rule_keys if k in block)
    table = _combinations(exp, varying) if varying else pd.DataFrame(index=[0])

    def column(key: str) -> pd.Series:
        if key in block:
            return table[key]
        return pd.Series([exp.base[key]] * len(table), index=table.index, dtype=object)

    def values(key: str, rows: pd.Series) -> list[Any]:
        if key not in block:
            return [exp.base[key]]
        return [decode_cell(key, v) for v in pd.unique(table.loc[rows, key])]

    everywhere = pd.Series(True, index=table.index)
    for key in dict.fromkeys([*given, *block]):
        part = pose_part(key)  # a pose's part is read where its pose is
        p = PARAMS[part[0] if part else key]
        name = f"sweep.{block[key]}.{key}" if key in block else key
        typed = column("controller.type").isin(p.used_by)
        if not typed.any():
            types = values("controller.type", everywhere)
            raise exp.source.error(
                name, f"not used by {_where('controller.type', types, 'controller.type' in block)}"
                f" (used by {', '.join(p.used_by)}); remove it")
        reads = typed.copy()
        for cond, admissible in p.used_when.items():
            ok = column(cond).isin(admissible)
            if not (typed & ok).any():
                raise exp.source.error(
                    name, f"not used with {_where(cond, values(cond, typed), cond in block)} "
                    f"(used only with {_needs(cond, admissible)}); remove it")
            reads &= ok
        if not reads.any():
            needs = " and ".join(_needs(c, a) for c, a in p.used_when.items())
            raise exp.source.error(name, f"no episode reads it (used only by {', '.join(p.used_by)}"
                                   f" with {needs}); remove it")
