"""Sweeps: expand an experiment into an episode table, one row per episode.

Syntax (the `[sweep]` table of an experiment file; keys are
`vsexp.config.params` keys, quoted or nested)::

    [sweep]
    repeats = 3                      # every parameter set 3 times, each with its own seed
    "noise.sigma" = [0, 1]           # shorthand: a key directly under [sweep] is a grid axis

    [sweep.grid]                     # Cartesian product of the axes
    "controller.gain" = [0.04, 0.08, 0.16]             # explicit values
    "noise.sigma" = { linspace = [0, 2, 5] }          # numpy.linspace(0, 2, 5)
    "camera.f" = { logspace = [-3, -2, 3] }           # numpy.logspace: exponents of 10
    "initial.pose" = ["SE3(1,1,-3)*SE3.Rz(0.6)", { t = [0, 0, -2] }]
    "initial.pose.yaw" = { linspace = [0, 3.1, 9] }  # a part of a pose (keys.PART_PARAMS)

    [sweep.zip]                      # paired axes: value i of each goes together; equal lengths
    "controller.depth" = [1.0, 3.0, 10.0]
    "controller.eterm" = [0.5, 0.5, 1.0]

    [sweep.random]                   # `count` random draws, seeded by the master seed
    count = 100
    "controller.gain" = { uniform = [0.02, 0.2] }      # uniform on [a, b]
    "noise.sigma" = { normal = [1.0, 0.2] }           # mean, standard deviation
    "camera.f" = { loguniform = [4e-3, 16e-3] }       # log-uniform on [a, b], 0 < a
    "controller.jacobian" = { choice = ["current", "mean"] }   # equally likely (repeat to weight)
    "initial.pose" = { perturb = "SE3(1,1,-3)*SE3.Rz(0.6)", translation = 0.2, rotation = 0.1 }

The blocks combine as a product: grid (product of its axes) x zip x random (count rows) x
repeats, at most 10,000,000 episodes, counted from the sizes as written (a range's size is its third
number) before any value is made. A key may be swept by one block only. A part of a pose
(`initial.pose.x` ... `.yaw`) is a float key: each episode's pose is its base value (or its own
swept value) written as x, y, z, roll, pitch, yaw with the swept parts replaced
(`poses.with_parts`): with the pose drawn by `perturb`, a swept part replaces that part of
each draw, whose other parts are kept (`part_notes`, which `vsexp plan` prints). `perturb`
moves the pose's origin by an offset drawn uniformly in a ball of radius `translation` (m, world
frame) and rotates it about its own origin by an angle drawn uniformly in [0, rotation] (rad)
about an axis drawn uniformly on the sphere. Each
random key draws from its own stream (master seed and key name), so adding a key leaves the others'
draws unchanged; every draw is checked against the key's bounds.

The table (`expand`) has columns `episode_id`, `seed`, `group` and one per swept key:

- `episode_id`: readable identity, the sorted `key=value` pairs of the grid and zip values, then
  `draw=i` for the random block and `rep=i` (always present, so adding repeats keeps old ids):
  `controller.gain=0.08,noise.sigma=0.5,rep=0`.
- `seed`: uint64, a hash of the master seed and `episode_id`, so an episode's random numbers never
  depend on its row position, chunk or worker.
- `group`: a short hash of the structural values (`params.STRUCTURAL_KEYS`): episodes of one group
  can share a vectorised batch.
- swept columns: numbers as numbers; poses as `poses.format_pose` strings; a column mixing strings
  and numbers (`controller.depth = ["true", 1.0]`) or holding lists stores JSON text ("1.0",
  "[0.1, ...]") beside the kind's own words ("true"). `episode_params` decodes them. A pose with
  swept parts has a column of its own beside theirs: the pose the episode starts from.

The table is never made whole for a run: `Expansion` gives the plan numpy columns (text as codes
into the few strings of an axis; a pose built of parts is left to its parts) and, when a chunk is
sent, its `EpisodeChunk`: ids and columns, every pose a matrix, made without writing or reading
pose text (the worker composes a pose built of parts and writes its stored text).
`validate_episodes` checks each distinct combination of the values a check reads, in batches,
never each row.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from vsexp.common.errors import Source, SpecError
from vsexp.common.values import canonical_json
from vsexp.config.keys import (
    KEYS,
    MAX_DISTANCE,
    PART_PARAMS,
    canonical,
    check_combination,
    check_focal_scale,
    check_value,
    decode_cell,
    depths_in_camera,
    flatten,
    id_text,
    param,
    pose_part,
    suggest,
)
from vsexp.config.params import NUMERIC_KINDS, PARAMS, STRUCTURAL_KEYS, defaults
from vsexp.config.poses import (
    POSE_PARTS,
    format_parts,
    format_poses,
    parse_pose,
    parse_poses,
    parts_text,
    pose_of_parts,
    rounded_parts,
    with_parts,
)
from vsexp.geometry import se3, targets

if TYPE_CHECKING:
    from vsexp.config.spec import Experiment


BLOCKS = ("repeats", "grid", "zip", "random")
RANGES = ("linspace", "logspace")
DISTRIBUTIONS = ("uniform", "normal", "loguniform", "choice", "perturb")
_MAX_EPISODES = 10_000_000
_INLINE = 10_000  # a range with more values is resolved (and hashed) as written, not expanded
_POSE_BATCH = 1 << 16
"""Random poses composed at once: their matrices are temporary, 128 bytes a draw, so a sweep
of 10^7 draws never holds them all."""


@dataclass(frozen=True, eq=False)
class Sweep:
    """A parsed, validated `[sweep]`: values of the grid and zip axes (lists, or numpy arrays for
    ranges), random distributions."""

    repeats: int = 1
    grid: dict[str, Any] = field(default_factory=dict)
    zip: dict[str, Any] = field(default_factory=dict)
    count: int = 0
    random: dict[str, dict[str, Any]] = field(default_factory=dict)
    ranges: dict[str, dict[str, Any]] = field(default_factory=dict)  # axes written as ranges

    def swept_keys(self) -> list[str]:
        """Swept parameter keys in order: grid, zip, random."""
        return [*self.grid, *self.zip, *self.random]

    def columns(self) -> list[str]:
        """The episode table's parameter columns: the swept keys, then each pose whose parts
        are swept (its canonical value, built from the parts) when the pose itself is not."""
        swept = self.swept_keys()
        poses = [pose_part(k)[0] for k in swept if k in PART_PARAMS]
        return [*swept, *(p for p in dict.fromkeys(poses) if p not in swept)]

    def __len__(self) -> int:
        n = math.prod(len(v) for v in self.grid.values()) * self.repeats
        n *= len(next(iter(self.zip.values()))) if self.zip else 1
        return n * (self.count if self.random else 1)

    def values_of(self, key: str) -> list[Any] | None:
        """The finite set of values a key takes (grid, zip or `choice`), None if continuous."""
        if key in self.grid:
            return _as_list(self.grid[key])
        if key in self.zip:
            return _as_list(self.zip[key])
        if key in self.random and self.random[key]["dist"] == "choice":
            return self.random[key]["values"]
        return None

    def resolved(self) -> dict[str, Any]:
        """JSON-able form: expanded axis values (a range of more than `_INLINE` values as
        written), distributions with canonical poses."""
        def axes(block: dict[str, Any]) -> dict[str, Any]:
            return {k: self.ranges[k] if k in self.ranges and len(v) > _INLINE else _as_list(v)
                    for k, v in block.items()}

        random = {"count": self.count, **self.random} if self.random else {}
        return {"repeats": self.repeats, "grid": axes(self.grid), "zip": axes(self.zip),
                "random": random}


def part_notes(sweep: Sweep) -> list[str]:
    """What `vsexp plan` says where a swept pose part meets a swept pose: the part replaces that
    part of each of the pose's values (of each draw, for `perturb`), the pose written as x, y,
    z, roll, pitch, yaw (`poses.with_parts`); the pose's other parts are kept."""
    swept = sweep.swept_keys()
    notes = []
    for pose in dict.fromkeys(pose_part(k)[0] for k in swept if k in PART_PARAMS):
        if pose not in swept:
            continue
        parts = [k.rpartition(".")[2] for k in swept if k in PART_PARAMS and
                 pose_part(k)[0] == pose]
        drawn = sweep.random.get(pose, {}).get("dist") == "perturb"
        each = f"each {pose} the perturbation draws" if drawn else f"each swept {pose}"
        kept = [p for p in POSE_PARTS if p not in parts]
        notes.append(f"{', '.join(f'{pose}.{p}' for p in parts)} replace"
                     f"{'s' if len(parts) == 1 else ''} that part of {each}, written as "
                     f"SE3(x,y,z)*SE3.RPY(roll,pitch,yaw): "
                     + ("the draw's own " if drawn else "its own ") + ", ".join(parts)
                     + " " + ("is" if len(parts) == 1 else "are") + " discarded"
                     + (f", its {', '.join(kept)} kept" if kept else ""))
    return notes


def _as_list(values: Any) -> list[Any]:
    return values.tolist() if isinstance(values, np.ndarray) else values


# --------------------------------------------------------------------------- parsing


def flatten_sweep(raw: Mapping[str, Any], src: Source) -> dict[str, Any]:
    """Normalise the raw [sweep] table into {repeats, grid: {key: spec}, zip, random}."""
    out: dict[str, Any] = {"grid": {}, "zip": {}, "random": {}}
    for k, v in raw.items():
        if k == "repeats":
            out["repeats"] = v
        elif k in ("grid", "zip", "random"):
            if not isinstance(v, Mapping):
                raise src.error(f"sweep.{k}", f"got {v!r}; expected a table [sweep.{k}]")
            body = dict(v)
            if k == "random" and "count" in body:
                out["random_count"] = body.pop("count")
            for key, spec in flatten(body, "", src, f"sweep.{k}").items():
                _put(out, k, key, spec, src, f"sweep.{k}.{key}")
        elif k in KEYS or (isinstance(v, Mapping) and any(p.startswith(f"{k}.") for p in PARAMS)
                           and not _is_axis_spec(v)):
            for key, spec in flatten({k: v}, "", src, "sweep").items():
                _put(out, "grid", key, spec, src, f"sweep.{key}")
        else:
            raise src.error(f"sweep.{k}", "unknown key" + suggest(k, (*BLOCKS, *KEYS))
                            + "; expected repeats, grid, zip, random or a parameter key")
    return out


def _is_axis_spec(v: Mapping[str, Any]) -> bool:
    return any(r in v for r in (*RANGES, *DISTRIBUTIONS))


def _put(flat: dict[str, Any], block: str, key: str, spec: Any, src: Source, where: str) -> None:
    if key in flat[block]:
        raise src.error(where, f"'{key}' is already an axis of sweep.{block}")
    flat[block][key] = spec


def apply_override(flat: dict[str, Any] | None, key: str, value: Any, src: Source) -> dict:
    """Apply one `--set sweep...=value` to a flattened sweep (created if the file had none)."""
    flat = flat if flat is not None else {"grid": {}, "zip": {}, "random": {}}
    rest = key.removeprefix("sweep.")
    if rest == "repeats":
        flat["repeats"] = value
    elif rest == "random.count":
        flat["random_count"] = value
    elif rest.split(".", 1)[0] in ("grid", "zip", "random") and rest.split(".", 1)[-1] in KEYS:
        block, key = rest.split(".", 1)
        flat[block][key] = value
    elif rest in KEYS:
        flat["grid"][rest] = value
    else:
        options = ["sweep.repeats", "sweep.random.count",
                   *(f"sweep.{b}.{p}" for b in ("grid", "zip", "random") for p in KEYS)]
        raise SpecError("--set", key, "unknown sweep key" + suggest(key, options)
                        + "; expected sweep.repeats, sweep.random.count or "
                        "sweep.<grid|zip|random>.<parameter key>")
    return flat


def _int(v: Any, where: str, src: Source, what: str, lo: int = 1) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v < lo or v > _MAX_EPISODES:
        raise src.error(where, f"got {v!r}; expected {what} (a sweep has at most "
                        f"{_MAX_EPISODES:,} episodes)")
    return v


def _checked(key: str, values: list[Any], where: str, src: Source) -> list[Any]:
    """Each value checked for `key` and made canonical; errors name the sweep path and index."""
    out = []
    for i, v in enumerate(values):
        try:
            out.append(canonical(key, check_value(key, v, src)))
        except SpecError as e:
            raise src.error(where, f"value {i}: {e.message}") from None
    return out


def _range(key: str, spec: Any, src: Source, where: str) -> tuple[str, float, float, int] | None:
    """(name, start, stop, n) of a {linspace|logspace = [a, b, n]} axis, None for a list; its size
    is known before any value is made."""
    if isinstance(spec, list):
        if not spec:
            raise src.error(where, "empty list; expected at least one value")
        return None
    if isinstance(spec, Mapping) and len(spec) == 1 and next(iter(spec)) in RANGES:
        name, args = next(iter(spec.items()))
        if (not isinstance(args, list) or len(args) != 3
                or not all(isinstance(a, int | float) and not isinstance(a, bool) for a in args)
                or not isinstance(args[2], int) or not 1 <= args[2] <= _MAX_EPISODES
                or not all(math.isfinite(a) for a in args)):
            raise src.error(where, f"got {name} = {_short(args)}; expected {name} = [start, stop, "
                            f"n] with n a positive integer, at most {_MAX_EPISODES:,}")
        return name, float(args[0]), float(args[1]), int(args[2])
    parts = [f"{key}.{p}" for p in spec if f"{key}.{p}" in PART_PARAMS] \
        if isinstance(spec, Mapping) else []
    if parts:  # `initial.pose.yaw = [...]` unquoted is TOML for a table {yaw = [...]}
        raise src.error(where, f"got {_short(spec)}; to sweep a part of a pose, quote the dotted "
                        f'key: "{parts[0]}" = [...]')
    raise src.error(where, f"got {_short(spec)}; expected a list of values or "
                    "{linspace = [a, b, n]} / {logspace = [a, b, n]}"
                    + (suggest(str(next(iter(spec))), RANGES) if isinstance(spec, Mapping)
                       and spec else ""))


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _size(key: str, spec: Any, src: Source, where: str) -> int:
    r = _range(key, spec, src, where)
    return len(spec) if r is None else r[3]


def _numeric(key: str, x: np.ndarray, where: str, src: Source) -> np.ndarray:
    """A range's values checked for `key` all at once (the checks `check_value` makes of one);
    int kinds become int64. Raises on the first bad value, naming its index."""
    kind = param(key).kind
    if kind == "int":
        bad = ~np.isfinite(x) | (x != np.round(x))
        if bad.any():
            raise src.error(where, "the range gives non-integer values for an integer key; "
                            "expected an explicit list")
    if kind in ("float", "int"):
        p = param(key)
        bad = ~np.isfinite(x)
        if p.minimum is not None:
            bad |= ~(x > p.minimum) if p.exclusive_minimum else ~(x >= p.minimum)
        if p.maximum is not None:
            bad |= ~(x <= p.maximum)
    elif kind in ("depth", "gain"):
        bad = ~(np.isfinite(x) & (x > 0))
    else:
        return None
    if kind == "int":
        bad |= ~(np.abs(x) < 2.0**63)  # int64, whatever the key's own bounds
    if bad.any():  # check_value says what is wrong with the first culprit
        i = int(np.argmax(bad))
        try:
            check_value(key, int(x[i]) if kind == "int" and np.isfinite(x[i]) else float(x[i]),
                        src)
        except SpecError as e:
            raise src.error(where, f"value {i}: {e.message}") from None
        raise src.error(where, f"value {i}: {x[i]:g} is out of range")
    return x.astype(np.int64) if kind == "int" else x


def _axis(key: str, spec: Any, src: Source, where: str, distinct: bool = True) -> Any:
    """Values of one grid or zip axis: a list, or {linspace|logspace = [a, b, n]} (a numpy array,
    checked all at once, so a range of millions of values costs little).

    Grid values must be distinct (a repeated value would repeat an episode id); zip axes may
    repeat values as long as the paired rows differ.
    """
    r = _range(key, spec, src, where)
    if r is not None:
        name, a, b, n = r
        x = (np.linspace if name == "linspace" else np.logspace)(a, b, n)
        values = _numeric(key, x, where, src)
        if values is None:  # a range for a non-numeric key: check_value explains
            values = _checked(key, [float(v) for v in x[:1]], where, src)
    else:
        values = _checked(key, spec, where, src)
    if distinct:
        _distinct(values, where, src)
    return values


def _distinct(values: Any, where: str, src: Source) -> None:
    """Distinct values (ids that would still collide are found by `validate_episodes`)."""
    if isinstance(values, np.ndarray):
        s = _sorted(values)[1]
        same = np.flatnonzero(s[1:] == s[:-1])
        if len(same):
            raise src.error(where, f"value {id_text(s[same[0]].item())} appears twice; expected "
                            "distinct values")
        return
    seen = [canonical_json(v) for v in values]
    if len(set(seen)) != len(seen):
        dup = next(v for v in seen if seen.count(v) > 1)
        raise src.error(where, f"value {dup} appears twice; expected distinct values")


def _sorted(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(order, x[order]) ascending; a range is monotonic already, so it is not sorted again."""
    d = np.diff(x)
    if (d >= 0).all():
        return np.arange(len(x)), x
    if (d <= 0).all():
        return np.arange(len(x))[::-1], x[::-1]
    order = np.argsort(x, kind="stable")
    return order, x[order]


def _pair(args: Any, where: str, src: Source, what: str) -> tuple[float, float]:
    if (not isinstance(args, list) or len(args) != 2
            or not all(isinstance(a, int | float) and not isinstance(a, bool)
                       and math.isfinite(a) for a in args)):
        raise src.error(where, f"got {args!r}; expected {what} (finite numbers)")
    return float(args[0]), float(args[1])


def _distribution(key: str, spec: Any, src: Source, where: str) -> dict[str, Any]:
    """A validated distribution {dist: name, ...} for one random key."""
    if not isinstance(spec, Mapping) or not any(d in spec for d in DISTRIBUTIONS):
        hint = suggest(next(iter(spec)), DISTRIBUTIONS) if isinstance(spec, Mapping) and spec \
            else ""
        raise src.error(where, f"got {spec!r}{hint}; expected a table with one of "
                        + ", ".join(DISTRIBUTIONS))
    names = [d for d in DISTRIBUTIONS if d in spec]
    if len(names) > 1:
        raise src.error(where, f"both {names[0]} and {names[1]}; expected one distribution")
    dist = names[0]
    allowed = {"perturb", "translation", "rotation"} if dist == "perturb" else {dist}
    extra = [k for k in spec if k not in allowed]
    if extra:
        raise src.error(where, f"unexpected field '{extra[0]}'" + suggest(extra[0], allowed)
                        + f" for {dist}; fields: " + ", ".join(sorted(allowed)))
    kind = param(key).kind
    if dist == "choice":
        values = spec["choice"]
        if not isinstance(values, list) or not values:
            raise src.error(where, "choice needs a non-empty list of values")
        return {"dist": "choice", "values": _checked(key, values, where, src)}
    if dist == "perturb":
        if kind != "pose":
            raise src.error(where, f"perturb applies to poses; '{key}' is a {kind}")
        try:
            centre = canonical(key, check_value(key, spec["perturb"], src))
        except SpecError as e:
            raise src.error(where, f"perturb: {e.message}") from None
        spreads = {}
        for s, top, unit in (("translation", MAX_DISTANCE, "m"), ("rotation", 2 * math.pi, "rad")):
            x = spec.get(s, 0.0)
            if not isinstance(x, int | float) or isinstance(x, bool) or not 0 <= x <= top:
                raise src.error(where, f"{s} = {x!r}; expected a number in [0, {top:g}] ({unit})")
            spreads[s] = float(x)
        # every pose it can draw lies within `translation` of the centre: the pose key's bound
        reach = float(np.linalg.norm(parse_pose(centre)[:3, 3])) + spreads["translation"]
        if reach > MAX_DISTANCE:
            raise src.error(where, f"perturb can draw poses {reach:.3g} m from the origin; "
                            f"expected every pose within {MAX_DISTANCE:g} m: reduce translation")
        return {"dist": "perturb", "perturb": centre, **spreads}
    if kind not in NUMERIC_KINDS:
        raise src.error(where, f"{dist} draws real numbers; '{key}' is a {kind}: use choice")
    a, b = _pair(spec[dist], where, src, {
        "uniform": "uniform = [low, high]", "normal": "normal = [mean, std]",
        "loguniform": "loguniform = [low, high] with 0 < low"}[dist])
    if dist in ("uniform", "loguniform") and not a <= b:
        raise src.error(where, f"{dist} = [{a:g}, {b:g}]; expected low <= high")
    if dist == "loguniform" and not a > 0:
        raise src.error(where, f"loguniform = [{a:g}, {b:g}]; expected 0 < low")
    if dist == "normal" and not b >= 0:
        raise src.error(where, f"normal = [{a:g}, {b:g}]; expected std >= 0")
    # what the distribution can produce must be a value of the key: the ends of a uniform or
    # log-uniform range (the low end can be drawn), the mean of a normal; `_check_draws` then
    # checks every draw, which a normal's tails need
    ends = {"uniform": ("low", a, "high", b), "loguniform": ("low", a, "high", b),
            "normal": ("mean", a)}[dist]
    for name, x in zip(ends[::2], ends[1::2], strict=True):
        try:
            check_value(key, x, src)
        except SpecError as e:
            raise src.error(where, f"{dist} {name}: {e.message}") from None
    with np.errstate(over="ignore"):
        span = np.float64(b) - np.float64(a) if dist == "uniform" else np.float64(b)
        if dist == "loguniform":
            span = np.log(np.float64(b)) - np.log(np.float64(a))
    if not np.isfinite(span):
        raise src.error(where, f"{dist} = [{a:g}, {b:g}]; expected a range whose width is a "
                        "finite number")
    return {"dist": dist, dist: [a, b]}


def parse_sweep(flat: dict[str, Any] | None, src: Source) -> Sweep:
    """Validate a flattened sweep (`flatten_sweep`); None (no [sweep]) is one episode.

    The number of episodes is checked first, from the sizes of the axes as written (a range's
    size is its third number), before any value is made or checked.
    """
    if flat is None:
        return Sweep()
    repeats = _int(flat.get("repeats", 1), "sweep.repeats", src, "a positive integer")
    sizes = {f"grid.{k}": _size(k, v, src, f"sweep.grid.{k}") for k, v in flat["grid"].items()}
    zip_sizes = {k: _size(k, v, src, f"sweep.zip.{k}") for k, v in flat["zip"].items()}
    if zip_sizes:
        first, n = next(iter(zip_sizes.items()))
        for k, m in zip_sizes.items():
            if m != n:
                raise src.error(f"sweep.zip.{k}", f"{m} values; expected {n}, as many as "
                                f"sweep.zip.{first} (zip pairs the axes value by value)")
        sizes["zip"] = n
    count = 0
    if flat["random"] or "random_count" in flat:
        if "random_count" not in flat:
            raise src.error("sweep.random.count", "missing; expected the number of draws")
        count = _int(flat["random_count"], "sweep.random.count", src, "a positive integer")
        if not flat["random"]:
            raise src.error("sweep.random", "count without distributions; expected at least one "
                            "key = {uniform|normal|loguniform|choice|perturb = ...} (use "
                            "sweep.repeats for identical episodes)")
        sizes["random.count"] = count
    sizes["repeats"] = repeats
    total = math.prod(sizes.values())
    if total > _MAX_EPISODES:
        shown = " x ".join(f"{n:,} ({k})" for k, n in sizes.items() if n > 1)
        raise src.error("sweep", f"{total:,} episodes ({shown}); expected at most "
                        f"{_MAX_EPISODES:,} episodes")

    grid = {k: _axis(k, v, src, f"sweep.grid.{k}") for k, v in flat["grid"].items()}
    zipped = {k: _axis(k, v, src, f"sweep.zip.{k}", False) for k, v in flat["zip"].items()}
    if zipped:
        cols = list(zipped.values())
        if all(isinstance(c, np.ndarray) for c in cols):
            distinct = len(np.unique(np.stack(cols, axis=1), axis=0)) == len(cols[0])
        else:
            rows = [canonical_json([_plain(c[i]) for c in cols]) for i in range(len(cols[0]))]
            distinct = len(set(rows)) == len(rows)
        if not distinct:
            raise src.error("sweep.zip", "two positions pair the same values; expected "
                            "distinct combinations")
    random = {k: _distribution(k, v, src, f"sweep.random.{k}") for k, v in flat["random"].items()}
    blocks = {"grid": grid, "zip": zipped, "random": random}
    seen: dict[str, str] = {}
    for b, axes in blocks.items():
        for k in axes:
            if k in seen:
                raise src.error(f"sweep.{b}.{k}", f"already swept in sweep.{seen[k]}; expected "
                                "each key in one block")
            seen[k] = b
    if not seen and "repeats" not in flat:
        raise src.error("sweep", "empty sweep; expected repeats, a grid, zip or random axis "
                        "(or remove [sweep] for a single episode)")
    ranges = {k: dict(v) for b in ("grid", "zip") for k, v in flat[b].items()
              if isinstance(v, Mapping)}
    return Sweep(repeats=repeats, grid=grid, zip=zipped, count=count, random=random,
                 ranges=ranges)


def _plain(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


# --------------------------------------------------------------------------- expansion


def _column(key: str, values: Any) -> np.ndarray:
    """Cells of one column for the distinct values of an axis (see module docstring)."""
    if isinstance(values, np.ndarray):
        return values
    kind = param(key).kind
    if kind == "int":
        return np.array(values, dtype=np.int64)
    if all(isinstance(v, float) for v in values):
        return np.array(values, dtype=np.float64)
    if all(isinstance(v, str) for v in values):
        return np.array(values, dtype=object)
    return np.array([v if isinstance(v, str) else json.dumps(v) for v in values], dtype=object)


def _rng(seed: int, key: str) -> np.random.Generator:
    """The stream of one random key: depends on the master seed and the key name only."""
    tag = int.from_bytes(hashlib.blake2b(key.encode(), digest_size=8).digest(), "little")
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(tag,)))


def _draw(key: str, d: dict[str, Any], n: int, seed: int) -> np.ndarray:
    """The cells of n draws of one random key."""
    rng = _rng(seed, key)
    dist = d["dist"]
    with np.errstate(over="ignore", invalid="ignore"):  # `_check_draws` refuses non-finite draws
        if dist == "uniform":
            return rng.uniform(*d["uniform"], size=n)
        if dist == "normal":
            return rng.normal(*d["normal"], size=n)
        if dist == "loguniform":
            lo, hi = np.log(d["loguniform"])
            return np.exp(rng.uniform(lo, hi, size=n))
    if dist == "choice":
        return _column(key, d["values"])[_choice(key, d, n, seed)]
    return np.array(format_parts(_perturbed(d, n, rng)), dtype=object)


def _perturbed(d: dict[str, Any], n: int, rng: np.random.Generator) -> np.ndarray:
    """n draws of a `perturb` distribution as `poses.rounded_parts` (n, 6).

    The stream holds four blocks, each of all n draws (3n normals of the offset's direction, n
    uniforms of its radius, 3n normals of the rotation's axis, n uniforms of its angle); they
    are made `_POSE_BATCH` rows at a time, from a copy of the stream at each block's start (a
    numpy Generator's draws in pieces are its draws at once), so no array of every draw is made
    but the result."""
    T0 = parse_pose(d["perturb"])
    blocks: list[Callable[[np.random.Generator, int], np.ndarray]] = [
        lambda g, m: g.normal(size=(m, 3)), lambda g, m: g.uniform(size=(m, 1)),
        lambda g, m: g.normal(size=(m, 3)), lambda g, m: g.uniform(0.0, d["rotation"], size=m)]
    streams = []
    for i, draw in enumerate(blocks):  # each block's start: the stream past the blocks before
        streams.append(copy.deepcopy(rng) if i < len(blocks) - 1 else rng)
        if i < len(blocks) - 1:
            for start in range(0, n, _POSE_BATCH):
                draw(rng, min(_POSE_BATCH, n - start))
    out = np.empty((n, 6))
    for start in range(0, n, _POSE_BATCH):  # each row alone: the same numbers in any batch
        direction, radius, axis, angle = (draw(g, min(_POSE_BATCH, n - start))
                                          for draw, g in zip(blocks, streams, strict=True))
        direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
        offset = direction * (d["translation"] * np.cbrt(radius))
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
        T = T0 @ se3.angle_axis(angle, axis)
        T[:, :3, 3] = T0[:3, 3] + offset
        out[start:start + _POSE_BATCH] = rounded_parts(T)
    return out


_MIX = np.uint64(0x9E3779B97F4A7C15)  # odd 64-bit constants of a multiplicative hash
_AVALANCHE = np.uint64(0xBF58476D1CE4E5B9)
_PAIRS = 1 << 16  # rows hashed, or compared, at once


def distinct_rows(x: np.ndarray) -> int:
    """How many distinct rows (by their bits) an array (n, k) of floats has, exactly, in about
    two n-long integer arrays of extra memory (np.unique(x, axis=0) copies and sorts the rows
    themselves): each row hashed to 64 bits and the distinct hashes counted; the rows whose hash
    repeats are ordered by it, neighbours of one hash compared, and a run of one hash holding
    different rows (a collision) counted by np.unique of its rows alone."""
    n = len(x)
    if n == 0:
        return 0
    bits = np.ascontiguousarray(x, dtype=np.float64).view(np.uint64).reshape(n, -1)
    h = np.empty(n, dtype=np.uint64)
    for start in range(0, n, _PAIRS):
        h[start:start + _PAIRS] = _row_hashes(bits[start:start + _PAIRS])
    s = np.sort(h)
    repeated = np.unique(s[1:][s[1:] == s[:-1]])
    count = n - int(np.count_nonzero(s[1:] == s[:-1]))
    del s
    if not len(repeated):
        return count
    rows = np.flatnonzero(np.isin(h, repeated))
    rows = rows[np.argsort(h[rows], kind="stable")]
    h = h[rows]
    same = np.flatnonzero(h[1:] == h[:-1])  # rows[i] and rows[i + 1] share a hash
    differ = []
    for start in range(0, len(same), _PAIRS):
        i = same[start:start + _PAIRS]
        unequal = (bits[rows[i]] != bits[rows[i + 1]]).any(axis=1)
        differ.extend(i[unequal].tolist())
    for value in np.unique(h[differ]):  # a collision: count its run's rows exactly
        run = rows[np.flatnonzero(h == value)]
        count += len(np.unique(bits[run], axis=0)) - 1
    return count


def _row_hashes(bits: np.ndarray) -> np.ndarray:
    """A 64-bit hash (m,) of each row of bits (m, k)."""
    h = np.zeros(len(bits), dtype=np.uint64)
    for j in range(bits.shape[1]):
        h ^= bits[:, j]
        h *= _MIX
        h ^= h >> np.uint64(29)
    h *= _AVALANCHE
    return h ^ (h >> np.uint64(32))


def _choice(key: str, d: dict[str, Any], n: int, seed: int) -> np.ndarray:
    """The positions in `d["values"]` of n draws of a choice."""
    return _rng(seed, key).integers(len(d["values"]), size=n)


@dataclass
class _Block:
    """One factor of the sweep's product: `size` items, and per key one cell per item."""

    name: str  # "grid", "zip", "random" or "repeats"
    size: int
    cells: dict[str, np.ndarray]
    named: bool  # its keys' values appear in episode ids (grid and zip)


def _same_value(a: Any, b: Any) -> bool:
    try:
        return bool(a == b) and type(a) is type(b)
    except (TypeError, ValueError):
        return False


@dataclass
class EpisodeChunk:
    """Some rows of the episode table as columns: what the runner sends a worker for one chunk.

    Numpy arrays only (they pickle as a few buffers, to a local worker or a Dask one), n rows:

    - keys: `episode_id`, `episode_index`, `group` (n,) each; `seeds` hashes the ids with
      `master_seed` (in the worker: a hash per episode is no work for the parent);
    - settings: each swept `vsexp.config.params` key as the worker runs it: numbers (n,), decoded
      values (n,) objects, a pose (n, 4, 4) matrices;
    - constants: the settings no column sweeps that a worker needs (poses as (4, 4) matrices);
    - stored: the swept columns as the runs table stores them (numbers, text);
    - parts: each pose built of its swept parts: (its base matrices, (4, 4) or (n, 4, 4), and
      {part index: its column in `stored`}); the worker composes it (`poses.with_parts`), as
      the plan's checks did, and makes its matrices and its stored text from the same numbers;
    - texts: each random pose's draws as `poses.rounded_parts` (n, 6), 48 bytes a row: the
      worker composes its matrices (`poses.pose_of_parts`, as `Expansion` would) and writes its
      stored text (`poses.format_parts`, as the sweep wrote it), so the parent, which serves
      every worker, does neither.
    """

    keys: dict[str, np.ndarray]
    master_seed: int
    settings: dict[str, np.ndarray]
    constants: dict[str, Any]
    stored: dict[str, np.ndarray]
    parts: dict[str, tuple[np.ndarray, dict[int, str]]]
    texts: dict[str, np.ndarray] = field(default_factory=dict)
    _made: dict[str, Any] = field(default_factory=dict, repr=False)

    def __len__(self) -> int:
        return len(self.keys["episode_id"])

    def seeds(self) -> np.ndarray:
        """Per-episode seeds (n,) uint64 (`episode_seeds`)."""
        if "seeds" not in self._made:
            self._made["seeds"] = episode_seeds(self.master_seed, self.keys["episode_id"])
        return self._made["seeds"]

    def rounded_parts(self, pose: str) -> np.ndarray:
        """(n, 6): a pose built of its parts, as `poses.rounded_parts`."""
        if pose not in self._made:
            base, index = self.parts[pose]
            T = with_parts(base, {i: self.stored[k].astype(float) for i, k in index.items()})
            self._made[pose] = rounded_parts(T)
        return self._made[pose]

    def table(self) -> pd.DataFrame:
        """One column per setting key present (swept or not the default), one row per episode;
        a pose key holds a (4, 4) matrix per row: what `batch.run_chunk` takes."""
        n = len(self)
        cols: dict[str, Any] = {}
        for k, v in self.constants.items():
            cols[k] = _filled(v, n)
        for k, v in self.settings.items():
            cols[k] = _per_row(v) if v.ndim == 3 else v
        for k in self.parts:
            cols[k] = _per_row(pose_of_parts(self.rounded_parts(k)))
        for k, drawn in self.texts.items():  # composed here, in the worker, not by the parent
            cols[k] = _per_row(pose_of_parts(drawn))
        return pd.DataFrame(cols, index=pd.RangeIndex(n))

    def stored_columns(self, columns: list[str]) -> dict[str, Any]:
        """The runs table's key and swept `columns` (in that order) as stored, a column each (a
        numpy array; a pose built of parts or drawn at random as its canonical text, an Arrow
        string array, written without a str per row)."""
        data: dict[str, Any] = {"episode_id": self.keys["episode_id"],
                                "episode_index": self.keys["episode_index"],
                                "seed": self.seeds(), "group": self.keys["group"]}
        for k in columns:
            if k in self.parts or k in self.texts:
                data[k] = parts_text(self.rounded_parts(k) if k in self.parts else self.texts[k])
            else:
                data[k] = self.stored[k]
        return data


def episode_seeds(master_seed: int, ids: Any) -> np.ndarray:
    """Per-episode seeds: a hash of the master seed and the episode id."""
    return np.array([int.from_bytes(hashlib.blake2b(f"{master_seed}|{i}".encode(),
                                                    digest_size=8).digest(), "little")
                     for i in ids], dtype=np.uint64)


def _per_row(M: np.ndarray) -> np.ndarray:
    """(n,) objects, row i the (4, 4) view M[i] of matrices (n, 4, 4)."""
    out = np.empty(len(M), dtype=object)
    for i in range(len(M)):
        out[i] = M[i]
    return out


def _filled(v: Any, n: int) -> np.ndarray:
    """A constant as a column of n rows: numbers as numbers, anything else as objects."""
    if isinstance(v, bool | int | float):
        return np.full(n, v)
    out = np.empty(n, dtype=object)
    out.fill(v)
    return out


class Expansion:
    """The episode table of an experiment, without making it: rows are computed when asked for.

    Row r takes item (r // stride_j) % size_j of block j (grid axes in order, the zip block,
    the random block, repeats; the last varies fastest). The sweep's product is never expanded
    into Python objects: `frame` gives parameter columns as numpy arrays (a string column holds
    references to its block's few strings), `rows` gives the full rows of some episodes, with
    their ids and seeds, for one chunk at a time.
    """

    def __init__(self, exp: Experiment) -> None:
        sw = exp.sweep
        self.exp = exp
        self.blocks: list[_Block] = [_Block("grid", len(v), {k: _column(k, v)}, True)
                                     for k, v in sw.grid.items()]
        if sw.zip:
            self.blocks.append(_Block("zip", len(next(iter(sw.zip.values()))),
                                      {k: _column(k, v) for k, v in sw.zip.items()}, True))
        self._codes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._matrices: dict[str, np.ndarray] = {}
        # random poses: their draws' rounded parts (count, 6), 48 bytes a draw; the text and
        # the matrices are made for the rows asked for, a chunk at a time
        self._drawn: dict[str, np.ndarray] = {}
        if sw.random:
            cells = {}
            for k, d in sw.random.items():
                if d["dist"] == "perturb":  # numbers only: no text, no matrices of every draw
                    cells[k] = self._drawn[k] = _perturbed(d, sw.count, _rng(exp.seed, k))
                    continue
                cells[k] = _draw(k, d, sw.count, exp.seed)
                if d["dist"] == "choice":  # codes from the few values, not from the draws
                    values = _column(k, d["values"])
                    vcodes, uniq = pd.factorize(values)
                    self._codes[k] = (np.asarray(uniq), vcodes[_choice(k, d, sw.count,
                                                                       exp.seed)])
            self.blocks.append(_Block("random", sw.count, cells, False))
        self.blocks.append(_Block("repeats", sw.repeats, {}, False))
        sizes = [b.size for b in self.blocks]
        self.n = math.prod(sizes)
        self.strides = [math.prod(sizes[j + 1:]) for j in range(len(sizes))]
        self.where = {k: j for j, b in enumerate(self.blocks) for k in b.cells}
        self.swept = sw.swept_keys()
        self.columns = sw.columns()
        # poses built of their swept parts (and of their own swept values, if swept too)
        self.derived = list(dict.fromkeys(pose_part(k)[0] for k in self.swept
                                          if k in PART_PARAMS))
        self._memo: dict[str, Any] = {}  # constants, decoded text columns
        self._group_labels: np.ndarray | None = None
        self._group_codes: np.ndarray | None = None

    def __len__(self) -> int:
        return self.n

    def items(self, j: int, pos: np.ndarray) -> np.ndarray:
        """Item of block j at each row position."""
        return (pos // self.strides[j]) % self.blocks[j].size

    def block_of(self, key: str) -> _Block:
        return self.blocks[self.where[key]]

    def cells(self, key: str, pos: np.ndarray) -> np.ndarray:
        """The column `key` at row positions `pos`."""
        if key in self.derived:
            return self._pose_of_parts(key, pos)
        j = self.where[key]
        return self.blocks[j].cells[key][self.items(j, pos)]

    def _pose_of_parts(self, pose: str, pos: np.ndarray) -> np.ndarray:
        """Canonical strings of a pose built from its swept parts (`keys.apply_parts`)."""
        T, inverse = self._parts_poses(pose, pos)
        return np.array(format_poses(T), dtype=object)[inverse]

    def _parts_poses(self, pose: str, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T (m, 4, 4), inverse): the pose built from its parts at rows `pos` is T[inverse],
        each distinct combination of the items involved composed once."""
        parts = {k: pose_part(k)[1] for k in self.swept if k in PART_PARAMS
                 and pose_part(k)[0] == pose}
        js = sorted({self.where[k] for k in parts} | ({self.where[pose]} if pose in self.where
                                                      else set()))
        code = np.zeros(len(pos), dtype=np.int64)
        for j in js:
            code = code * self.blocks[j].size + self.items(j, pos)
        uniq, inverse = np.unique(code, return_inverse=True)
        rep = np.zeros(len(uniq), dtype=np.int64)  # a row position for each combination
        rest = uniq.copy()
        for j in reversed(js):
            rep += (rest % self.blocks[j].size) * self.strides[j]
            rest //= self.blocks[j].size
        T = self._swept_matrices(pose, rep) if pose in self.where else self._base_matrix(pose)
        values = {i: self.cells(k, rep).astype(float) for k, i in parts.items()}
        return with_parts(T, values).reshape(-1, 4, 4), inverse.reshape(-1)

    def n_poses(self, pose: str, pos: np.ndarray) -> int:
        """How many distinct poses (as their canonical text tells them apart) a pose built of
        its parts, or drawn at random, takes at rows `pos`, counted without writing the text."""
        if pose in self._drawn and pose not in self.derived:
            drawn = self._drawn[pose]
            if len(pos) == self.n:  # every row: every draw
                return distinct_rows(drawn)
            return distinct_rows(drawn[np.unique(self.items(self.where[pose], pos))])
        T, inverse = self._parts_poses(pose, pos)
        return len(np.unique(rounded_parts(T)[np.unique(inverse)], axis=0))

    def matrices(self, pose: str, pos: np.ndarray) -> np.ndarray:
        """The pose column `pose` at rows `pos` as matrices (len(pos), 4, 4); each block item is
        parsed once."""
        if pose in self.derived:
            T, inverse = self._parts_poses(pose, pos)
            return T[inverse]
        if pose in self.where:
            return self._swept_matrices(pose, pos)
        return np.broadcast_to(self._base_matrix(pose), (len(pos), 4, 4))

    def _base_matrix(self, pose: str) -> np.ndarray:
        """A pose's base value (4, 4), parsed once."""
        key = f"base {pose}"
        if key not in self._matrices:
            self._matrices[key] = parse_pose(self.exp.base[pose] or targets.DESIRED_POSE)
        return self._matrices[key]

    def _swept_matrices(self, pose: str, pos: np.ndarray) -> np.ndarray:
        """A swept pose's own values (before its parts) at rows `pos`, each item parsed once."""
        j = self.where[pose]
        if pose in self._drawn:  # composed from the draws' parts, as their text reads back
            return pose_of_parts(self._drawn[pose][self.items(j, pos)])
        if pose not in self._matrices:
            self._matrices[pose] = parse_poses(self.blocks[j].cells[pose], key=pose)
        return self._matrices[pose][self.items(j, pos)]

    def groups(self) -> tuple[np.ndarray, np.ndarray]:
        """(labels, codes): the structural group of every row as codes into labels."""
        if self._group_codes is None:
            self._group_labels, self._group_codes = self._groups()
        return self._group_labels, self._group_codes

    def _groups(self) -> tuple[np.ndarray, np.ndarray]:
        exp = self.exp
        swept = [k for k in STRUCTURAL_KEYS if k in self.where]

        def digest(values: dict[str, Any]) -> str:
            payload = {k: canonical(k, values.get(k, exp.base[k])) for k in STRUCTURAL_KEYS}
            return hashlib.sha256(canonical_json(payload).encode()).hexdigest()[:10]

        if not swept:
            return np.array([digest({})], dtype=object), np.zeros(self.n, dtype=np.int64)
        js = sorted({self.where[k] for k in swept})
        code = np.zeros(self.n, dtype=np.int64)
        for j in js:  # per block: items with the same structural values share a code
            item_codes = self.item_codes(j, [k for k in swept if self.where[k] == j])
            code = code * (int(item_codes.max()) + 1) + item_codes[self.items(j, np.arange(
                self.n))]
        codes, _ = pd.factorize(code, sort=False)  # groups in order of first appearance
        first_rows = pd.Series(np.arange(self.n)).groupby(codes, sort=True).first().to_numpy()
        labels = []
        for r in first_rows:
            values = {k: decode_cell(k, self.cells(k, np.array([r]))[0]) for k in swept}
            labels.append(digest(values))
        return np.array(labels, dtype=object), codes

    def ids(self, pos: np.ndarray) -> np.ndarray:
        """Episode ids (module docstring) at row positions `pos`; each piece of text is written
        once per distinct item among `pos`, not once per episode."""
        pos = np.asarray(pos, dtype=np.int64)
        pieces: list[tuple[str, np.ndarray]] = []
        for j, b in enumerate(self.blocks):
            if b.named:
                items, inverse = np.unique(self.items(j, pos), return_inverse=True)
                for k in b.cells:
                    values = self._values(k)
                    texts = np.array([f"{k}={id_text(_plain(values[i]))}" for i in items],
                                     dtype=object)
                    pieces.append((k, texts[inverse.reshape(-1)]))
        out = [p for _, p in sorted(pieces, key=lambda p: p[0])]
        for j, b in enumerate(self.blocks):
            if b.name in ("random", "repeats"):
                word = "draw" if b.name == "random" else "rep"
                items, inverse = np.unique(self.items(j, pos), return_inverse=True)
                texts = np.array([f"{word}={i}" for i in items.tolist()], dtype=object)
                out.append(texts[inverse.reshape(-1)])
        if len(out) == 1:
            return out[0]
        return np.array([",".join(t) for t in zip(*out, strict=True)], dtype=object)

    def _values(self, key: str) -> Any:
        sw = self.exp.sweep
        return sw.grid[key] if key in sw.grid else sw.zip[key]

    def seeds(self, ids: np.ndarray) -> np.ndarray:
        """Per-episode seeds: a hash of the master seed and the episode id."""
        return episode_seeds(self.exp.seed, ids)

    def frame(self, pos: np.ndarray, categorical: bool = True, keys: list[str] | None = None,
              derived_text: bool = True) -> pd.DataFrame:
        """The plan's view of rows `pos`: episode_index, group and the parameter columns (those
        of `keys` only, if given).

        Text columns are categorical (codes into the block's strings): a plan of millions of
        episodes then holds no per-row Python objects; `categorical=False` gives plain objects.
        `derived_text=False` leaves out each pose built of its parts that is not swept itself,
        and each pose drawn at random, whose text would be written per distinct combination of
        parts or per draw (a chunk's worker writes it; `EpisodeChunk`): a plan then holds no
        per-episode string.
        """
        labels, codes = self.groups()
        pos = np.asarray(pos, dtype=np.int64)
        data = {"episode_index": pos, "group": _text(labels, codes[pos], categorical)}
        for k in self.columns if keys is None else [k for k in self.columns if k in keys]:
            if k in self.derived and not derived_text and k not in self.swept:
                continue
            if k in self.derived:
                T, inverse = self._parts_poses(k, pos)
                uniq, codes = np.unique(np.array(format_poses(T), dtype=str), return_inverse=True)
                data[k] = _text(uniq.astype(object), codes.reshape(-1)[inverse], categorical)
            elif k in self._drawn:  # a string per draw, written here: not in a plan
                if derived_text:
                    text = format_parts(self._drawn[k][self.items(self.where[k], pos)])
                    data[k] = pd.Series(text, dtype=object)
            elif k in self.where and self.block_of(k).cells[k].dtype == object:
                j = self.where[k]
                uniq, inverse = self._categories(k)
                data[k] = _text(uniq, inverse[self.items(j, pos)], categorical)
            else:
                data[k] = self.cells(k, pos)
        return pd.DataFrame(data)

    def _categories(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(distinct values, code of each item) of a column's block cells."""
        if key not in self._codes and key in self._drawn:  # rows of parts: their texts
            uniq, codes = np.unique(self._drawn[key], axis=0, return_inverse=True)
            self._codes[key] = (np.array(format_parts(uniq), dtype=object), codes.reshape(-1))
        if key not in self._codes:
            codes, uniq = pd.factorize(self.block_of(key).cells[key])
            self._codes[key] = (np.asarray(uniq), codes)
        return self._codes[key]

    def item_codes(self, j: int, keys: list[str],
                   same: Callable[[str, np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        """A code per item of block j, equal for items whose values of `keys` are equal;
        `same(key, values)` may map a key's distinct values to coarser ones first."""
        code = np.zeros(self.blocks[j].size, dtype=np.int64)
        for k in keys:
            values, codes = self._categories(k)
            if same is not None:
                coarse, values = pd.factorize(same(k, values))
                codes = coarse[codes]
            code, _ = pd.factorize(code * max(1, len(values)) + codes)
        return code

    def chunk(self, pos: np.ndarray) -> EpisodeChunk:
        """Rows `pos` as the columns a worker runs and stores (`EpisodeChunk`): numbers as
        numbers, text decoded once per distinct value, every pose a matrix (each block value
        parsed once) or, for a pose built of parts, its base and its parts' columns."""
        pos = np.asarray(pos, dtype=np.int64)
        labels, codes = self.groups()
        keys = {"episode_id": self.ids(pos), "episode_index": pos, "group": labels[codes[pos]]}
        settings: dict[str, np.ndarray] = {}
        stored: dict[str, np.ndarray] = {}
        parts: dict[str, tuple[np.ndarray, dict[int, str]]] = {}
        texts: dict[str, np.ndarray] = {}
        for k in self.columns:
            if k in self.derived:
                base = (self._swept_matrices(k, pos) if k in self.where
                        else self._base_matrix(k))
                parts[k] = (base, {pose_part(p)[1]: p for p in self.swept
                                   if p in PART_PARAMS and pose_part(p)[0] == k})
                continue
            j = self.where[k]
            items = self.items(j, pos)
            if k in self._drawn:  # its matrices and its text: made from its parts by the worker
                texts[k] = self._drawn[k][items]
                continue
            stored[k] = self.blocks[j].cells[k][items]
            if k not in PARAMS:
                continue  # a pose's part: its pose holds it
            if param(k).kind == "pose":
                settings[k] = self._swept_matrices(k, pos)
            elif stored[k].dtype == object:
                uniq, inverse = self._categories(k)
                settings[k] = self._decoded(k, uniq)[inverse[items]]
            else:
                settings[k] = stored[k]
        return EpisodeChunk(keys, self.exp.seed, settings, self._constants(), stored, parts,
                            texts)

    def _decoded(self, key: str, values: np.ndarray) -> np.ndarray:
        """`decode_cell` of each of a text column's distinct values, as objects (n,), once."""
        if f"decoded {key}" not in self._memo:
            out = np.empty(len(values), dtype=object)
            for i, v in enumerate(values):
                out[i] = decode_cell(key, v)
            self._memo[f"decoded {key}"] = out
        return self._memo[f"decoded {key}"]

    def _constants(self) -> dict[str, Any]:
        """The settings no column sweeps that a worker needs: those whose value is not the
        default (a worker fills the defaults), and every pose that is set, as a matrix."""
        if "constants" not in self._memo:
            base, default = self.exp.base, defaults()
            out: dict[str, Any] = {}
            for k, v in base.items():
                if k in self.columns or k not in PARAMS:
                    continue
                if param(k).kind == "pose":
                    if v is not None:
                        out[k] = parse_pose(v, key=k)
                elif not _same_value(v, default[k]):
                    out[k] = v
            self._memo["constants"] = out
        return self._memo["constants"]

    def rows(self, pos: np.ndarray, index: bool = True) -> pd.DataFrame:
        """Full rows at positions `pos`: episode_id, [episode_index,] seed, group, parameters."""
        pos = np.asarray(pos, dtype=np.int64)
        ids = self.ids(pos)
        frame = self.frame(pos, categorical=False)
        frame.insert(0, "episode_id", ids)
        frame.insert(2 if index else 1, "seed", self.seeds(ids))
        if not index:
            frame = frame.drop(columns="episode_index")
        for k in ("episode_id", "group", *self.columns):  # text columns as str: Parquet-friendly
            if frame[k].dtype == object:
                frame[k] = frame[k].astype(str)
        return frame


def _text(values: np.ndarray, codes: np.ndarray, categorical: bool) -> Any:
    return pd.Categorical.from_codes(codes, values) if categorical else values[codes]


def expansion(exp: Experiment) -> Expansion:
    """The expansion of `exp`, made once per Experiment (it is immutable)."""
    if "expansion" not in exp.cache:
        exp.cache["expansion"] = Expansion(exp)
    return exp.cache["expansion"]


def expand(exp: Experiment) -> pd.DataFrame:
    """The whole episode table of an experiment (module docstring), in deterministic row order:
    for tests and small sweeps; the runner asks `expansion(exp)` for one chunk at a time."""
    ex = expansion(exp)
    return ex.rows(np.arange(len(ex)), index=False)


def episode_params(exp: Experiment, row: Mapping[str, Any]) -> dict[str, Any]:
    """Every PARAMS key for one episode: the base values with the row's parameter columns decoded
    (a pose whose parts are swept has its own column, the pose built of them; a plan's rows,
    which leave that column out, keep its base value)."""
    params = dict(exp.base)
    for k in exp.sweep.columns():
        if k in PARAMS and k in row:
            params[k] = decode_cell(k, row[k])
    return params


# --------------------------------------------------------------------------- episode checks


def _check_draws(exp: Experiment, draws: dict[str, np.ndarray]) -> None:
    """Every continuous random draw within its key's bounds (vectorised over draws)."""
    for k, x in draws.items():
        if exp.sweep.random[k]["dist"] in ("choice", "perturb"):
            continue
        p = param(k)
        x = np.asarray(x, dtype=float)
        bad = ~np.isfinite(x)
        want = []
        if p.kind in ("depth", "gain"):
            bad |= ~(x > 0)
            want.append("> 0")
        elif p.minimum is not None:
            bad |= ~(x > p.minimum) if p.exclusive_minimum else ~(x >= p.minimum)
            want.append(f"{'>' if p.exclusive_minimum else '>='} {p.minimum:g}")
        if p.maximum is not None:
            bad |= ~(x <= p.maximum)
            want.append(f"<= {p.maximum:g}")
        want = " and ".join([*want, "finite"])
        if bad.any():
            raise exp.source.error(
                f"sweep.random.{k}",
                f"{int(bad.sum())} of {len(x)} draws are outside the allowed range (first: "
                f"{x[bad][0]:g}); expected every draw {want}: narrow the distribution")


_COMBINATION_KEYS = ("controller.law", "controller.type", "target.type", "target.n", "target.side",
                     "target.radius", "target.points", "desired.pstar", "desired.pose",
                     "controller.depth", "controller.gain", "controller.jacobian",
                     "target.subset",
                     "target.subset_size")
_TARGET_KEYS = ("target.type", "target.n", "target.side", "target.radius", "target.points")
_BATCH = 8192  # combinations checked at once: bounds the memory of the checks
# keys whose numbers all behave alike in check_combination (only 'estimate', a list's length or
# all-zero gains matter there; check_value has checked each number)
_ANY_NUMBER = ("controller.gain", "controller.depth")


def _check_ids(ex: Expansion) -> None:
    """No two episodes share an id: within each named block, no two items write the same text
    (ids are the product of the blocks' texts)."""
    for j, b in enumerate(ex.blocks):
        if not b.named:
            continue
        values = [ex._values(k) for k in b.cells]
        if len(values) == 1 and isinstance(values[0], np.ndarray):
            x = values[0]
            order, s = _sorted(x)
            near = np.flatnonzero(np.abs(np.diff(s)) <= 1e-11 * np.maximum(np.abs(s[:-1]),
                                                                           np.abs(s[1:])))
            pair = next((i for i in near if id_text(_plain(s[i])) == id_text(_plain(s[i + 1]))),
                        None)
            dup = None if pair is None else int(max(order[pair], order[pair + 1]))
        elif b.size <= 200_000:  # a long zip of ranges: its values are distinct (parse_sweep)
            texts = [",".join(id_text(_plain(v[i])) for v in values) for i in range(b.size)]
            first: dict[str, int] = {}
            dup = next((i for i, t in enumerate(texts) if first.setdefault(t, i) != i), None)
        else:
            dup = None
        if dup is not None:
            eid = ex.ids(np.array([dup * ex.strides[j]]))[0]
            raise ex.exp.source.error("sweep", f"two episodes share the id {eid}; expected "
                                      "values that differ within 12 significant digits")


def _combinations(ex: Expansion, keys: list[str]) -> Iterator[np.ndarray]:
    """Row positions, in batches, of one row for each distinct combination of the values of
    `keys` (parameter columns; a pose built of parts counts with its parts)."""
    involved: dict[int, list[str]] = {}
    for k in keys:
        cols = [k] if k in ex.where else []
        if k in ex.derived:
            cols += [p for p in ex.swept if p in PART_PARAMS and pose_part(p)[0] == k]
        for c in cols:
            involved.setdefault(ex.where[c], []).append(c)
    reps = []  # per block: the first item of each distinct combination of its keys
    js = sorted(involved)
    for j in js:
        codes = ex.item_codes(j, involved[j], _coarse)
        reps.append(np.sort(np.unique(codes, return_index=True)[1]))
    sizes = [len(r) for r in reps]
    total = math.prod(sizes)
    for start in range(0, total, _BATCH):
        flat = np.arange(start, min(total, start + _BATCH))
        pos = np.zeros(len(flat), dtype=np.int64)
        for j, r, idx in zip(js, reps, np.unravel_index(flat, sizes) if js else (), strict=True):
            pos += r[idx] * ex.strides[j]
        yield pos


def _coarse(key: str, values: np.ndarray) -> np.ndarray:
    """Distinct values of a key as check_combination tells them apart: any number is alike."""
    if key not in _ANY_NUMBER:
        return values
    if values.dtype.kind == "f":
        return np.zeros(len(values))
    return np.array(["0" if isinstance(v, float) or _is_number_text(v) else v for v in values],
                    dtype=object)


def _is_number_text(v: str) -> bool:
    try:
        x = json.loads(v)
    except ValueError:
        return False
    return isinstance(x, int | float) and not isinstance(x, bool)


def validate_episodes(exp: Experiment) -> None:
    """Checks that need the expanded sweep: ids distinct, draws in bounds, settings that agree,
    and every goal point in front of the camera at every episode's initial pose; each made once
    per distinct combination of the values it reads, never per row. Raises SpecError."""
    ex = expansion(exp)
    _check_ids(ex)
    _check_draws(exp, {k: ex.block_of(k).cells[k] for k in exp.sweep.random})
    sw = exp.sweep
    block = {k: "grid" for k in sw.grid} | {k: "zip" for k in sw.zip} | {
        k: "random" for k in sw.random}
    names = {k: f"{block[k]}.{k}" for k in ex.swept}
    for pose in (p for p in ex.derived if p not in names):  # blame its first swept part
        names[pose] = names[next(p for p in ex.swept if p in PART_PARAMS
                                 and pose_part(p)[0] == pose)]
    continuous = {k for k, d in sw.random.items() if d["dist"] in
                  ("uniform", "normal", "loguniform")}
    varying = [k for k in _COMBINATION_KEYS if k in ex.columns and k not in continuous]
    for pos in _combinations(ex, varying):
        frame = ex.rows(pos) if varying else None
        for r in range(len(pos)):
            params = episode_params(exp, frame.iloc[r]) if varying else dict(exp.base)
            try:
                check_combination(params, exp.source, frame["episode_id"].iloc[r] if varying
                                  else "", [k for k in ex.columns if k in varying])
            except SpecError as e:  # name the block of a swept culprit: sweep.grid.<key>
                key = e.key
                if key and key.startswith("sweep."):
                    key = "sweep." + names[key.removeprefix("sweep.")]
                raise exp.source.error(key, e.message) from None
    _check_in_front(ex, names)
    _check_focal(ex, names)


def _check_focal(ex: Expansion, names: dict[str, str]) -> None:
    """The focal length in pixels within `keys.FOCAL_PX` for every value the sweep gives
    camera.f, model.f and camera.rho (over their product: their extremes may meet)."""
    exp = ex.exp
    spans: dict[str, tuple[float, float] | None] = {}
    for key in ("camera.f", "model.f", "camera.rho"):
        if key in ex.swept:
            x = np.asarray(ex.block_of(key).cells[key], dtype=float)
            x = x[np.isfinite(x)]
            spans[key] = (float(x.min()), float(x.max())) if len(x) else None
        else:
            spans[key] = None if exp.base[key] is None else (exp.base[key], exp.base[key])
    check_focal_scale(spans, exp.source, {k: f"sweep.{n}" for k, n in names.items()})


def _check_in_front(ex: Expansion, names: dict[str, str]) -> None:
    """Every goal point in front of the camera at every episode's initial pose."""
    exp = ex.exp
    poses = ("initial.pose", "target.pose")
    if any(k in poses or (k in PART_PARAMS and pose_part(k)[0] in poses)
           for k in exp.sweep.random):
        return  # a wide random spread may put a few starts behind the target: those episodes
        # end as behind_camera at step 0 instead of refusing the whole sweep
    keys = [k for k in (*poses, *_TARGET_KEYS, "controller.type") if k in ex.columns]
    tkeys = [k for k in _TARGET_KEYS if k in ex.columns]
    for pos in _combinations(ex, keys):
        frame = ex.frame(pos, keys=[*tkeys, "controller.type"])
        T_init = ex.matrices("initial.pose", pos)
        T_goal = ex.matrices("target.pose", pos)
        groups = frame.groupby(tkeys, sort=False).indices if tkeys else {(): np.arange(len(pos))}
        for where in groups.values():
            params = episode_params(exp, frame.iloc[where[0]])
            P = targets.goal_points_of(params, T_goal[where])
            Z = depths_in_camera(P, T_init[where])
            bad = Z <= 0
            if bad.any():
                m, pt = np.argwhere(bad)[0]
                culprit = next((k for k in poses if k in ex.columns), None)
                key = f"sweep.{names[culprit]}" if culprit else "initial.pose"
                eid = ex.ids(pos[where[m:m + 1]])[0] if ex.swept else ""
                at = f" (episode {eid})" if ex.swept else ""
                raise exp.source.error(key, f"goal point {pt} is behind the camera at the "
                                       f"initial pose (Z = {Z[m, pt]:.3g} m in the camera "
                                       f"frame){at}; expected every point in front (Z > 0)")
