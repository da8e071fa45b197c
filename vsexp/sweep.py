"""Sweeps: expand an experiment into an episode table, one row per episode.

Syntax (the `[sweep]` table of an experiment file; keys are `vsexp.params` keys, quoted or nested)::

    [sweep]
    repeats = 3                      # every parameter set 3 times, each with its own seed
    "noise.sigma" = [0, 1]           # shorthand: a key directly under [sweep] is a grid axis

    [sweep.grid]                     # Cartesian product of the axes
    "controller.gain" = [0.04, 0.08, 0.16]             # explicit values
    "noise.sigma" = { linspace = [0, 2, 5] }          # numpy.linspace(0, 2, 5)
    "camera.f" = { logspace = [-3, -2, 3] }           # numpy.logspace: exponents of 10
    "initial.pose" = ["SE3(1,1,-3)*SE3.Rz(0.6)", { t = [0, 0, -2] }]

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
repeats. A key may be swept by one block only. `perturb` moves the pose's origin by an offset drawn
uniformly in a ball of radius `translation` (m, world frame) and rotates it about its own origin by
an angle drawn uniformly in [0, rotation] (rad) about an axis drawn uniformly on the sphere. Each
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
  "[0.1, ...]") beside the kind's own words ("true"). `episode_params` decodes them.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from vsexp import se3
from vsexp.errors import Source, SpecError
from vsexp.params import PARAMS, STRUCTURAL_KEYS
from vsexp.poses import format_poses, parse_pose
from vsexp.spec import (
    MAX_DISTANCE,
    Experiment,
    canonical,
    canonical_json,
    check_combination,
    check_value,
    decode_cell,
    depths_in_camera,
    flatten,
    goal_points,
    suggest,
)

BLOCKS = ("repeats", "grid", "zip", "random")
RANGES = ("linspace", "logspace")
DISTRIBUTIONS = ("uniform", "normal", "loguniform", "choice", "perturb")
_MAX_EPISODES = 10_000_000
_NUMERIC_KINDS = ("float", "depth", "gain")  # kinds a continuous distribution may draw


@dataclass(frozen=True, eq=False)
class Sweep:
    """A parsed, validated `[sweep]`: values of the grid and zip axes, random distributions."""

    repeats: int = 1
    grid: dict[str, list[Any]] = field(default_factory=dict)
    zip: dict[str, list[Any]] = field(default_factory=dict)
    count: int = 0
    random: dict[str, dict[str, Any]] = field(default_factory=dict)

    def swept_keys(self) -> list[str]:
        """Swept parameter keys in order: grid, zip, random."""
        return [*self.grid, *self.zip, *self.random]

    def __len__(self) -> int:
        n = math.prod(len(v) for v in self.grid.values()) * self.repeats
        n *= len(next(iter(self.zip.values()))) if self.zip else 1
        return n * (self.count if self.random else 1)

    def values_of(self, key: str) -> list[Any] | None:
        """The finite set of values a key takes (grid, zip or `choice`), None if continuous."""
        if key in self.grid:
            return self.grid[key]
        if key in self.zip:
            return self.zip[key]
        if key in self.random and self.random[key]["dist"] == "choice":
            return self.random[key]["values"]
        return None

    def resolved(self) -> dict[str, Any]:
        """JSON-able form: expanded axis values, distributions with canonical poses."""
        random = {"count": self.count, **self.random} if self.random else {}
        return {"repeats": self.repeats, "grid": self.grid, "zip": self.zip, "random": random}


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
        elif k in PARAMS or (isinstance(v, Mapping) and any(p.startswith(f"{k}.") for p in PARAMS)
                             and not _is_axis_spec(v)):
            for key, spec in flatten({k: v}, "", src, "sweep").items():
                _put(out, "grid", key, spec, src, f"sweep.{key}")
        else:
            raise src.error(f"sweep.{k}", "unknown key" + suggest(k, (*BLOCKS, *PARAMS))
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
    elif rest.split(".", 1)[0] in ("grid", "zip", "random") and rest.split(".", 1)[-1] in PARAMS:
        block, param = rest.split(".", 1)
        flat[block][param] = value
    elif rest in PARAMS:
        flat["grid"][rest] = value
    else:
        options = ["sweep.repeats", "sweep.random.count",
                   *(f"sweep.{b}.{p}" for b in ("grid", "zip", "random") for p in PARAMS)]
        raise SpecError("--set", key, "unknown sweep key" + suggest(key, options)
                        + "; expected sweep.repeats, sweep.random.count or "
                        "sweep.<grid|zip|random>.<parameter key>")
    return flat


def _int(v: Any, where: str, src: Source, what: str, lo: int = 1) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v < lo or v > _MAX_EPISODES:
        raise src.error(where, f"got {v!r}; expected {what}")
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


def _axis(key: str, spec: Any, src: Source, where: str, distinct: bool = True) -> list[Any]:
    """Values of one grid or zip axis: a list, or {linspace|logspace = [a, b, n]}.

    Grid values must be distinct (a repeated value would repeat an episode id); zip axes may
    repeat values as long as the paired rows differ.
    """
    if isinstance(spec, list):
        if not spec:
            raise src.error(where, "empty list; expected at least one value")
        values = spec
    elif isinstance(spec, Mapping) and len(spec) == 1 and next(iter(spec)) in RANGES:
        name, args = next(iter(spec.items()))
        if (not isinstance(args, list) or len(args) != 3
                or not all(isinstance(a, int | float) and not isinstance(a, bool) for a in args)
                or not isinstance(args[2], int) or not 1 <= args[2] <= _MAX_EPISODES
                or not all(math.isfinite(a) for a in args)):
            raise src.error(where, f"got {name} = {args!r}; expected {name} = [start, stop, n] "
                            "with n a positive integer")
        fn = np.linspace if name == "linspace" else np.logspace
        values = [float(x) for x in fn(args[0], args[1], args[2])]
        if PARAMS[key].kind == "int":
            if not all(x.is_integer() for x in values):
                raise src.error(where, f"{name} gives non-integer values for an integer key; "
                                "expected an explicit list")
            values = [int(x) for x in values]
    else:
        raise src.error(where, f"got {spec!r}; expected a list of values or "
                        "{linspace = [a, b, n]} / {logspace = [a, b, n]}"
                        + (suggest(next(iter(spec)), RANGES) if isinstance(spec, Mapping)
                           and spec else ""))
    values = _checked(key, values, where, src)
    seen = [canonical_json(v) for v in values]
    if distinct and len(set(seen)) != len(seen):
        dup = next(v for v in seen if seen.count(v) > 1)
        raise src.error(where, f"value {dup} appears twice; expected distinct values")
    return values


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
    kind = PARAMS[key].kind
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
    if kind not in _NUMERIC_KINDS:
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
    """Validate a flattened sweep (`flatten_sweep`); None (no [sweep]) is one episode."""
    if flat is None:
        return Sweep()
    repeats = _int(flat.get("repeats", 1), "sweep.repeats", src, "a positive integer")
    grid = {k: _axis(k, v, src, f"sweep.grid.{k}") for k, v in flat["grid"].items()}
    zipped = {k: _axis(k, v, src, f"sweep.zip.{k}", False) for k, v in flat["zip"].items()}
    if zipped:
        first, n = next(iter(zipped)), len(next(iter(zipped.values())))
        for k, v in zipped.items():
            if len(v) != n:
                raise src.error(f"sweep.zip.{k}", f"{len(v)} values; expected {n}, as many as "
                                f"sweep.zip.{first} (zip pairs the axes value by value)")
        rows = [canonical_json(t) for t in zip(*zipped.values(), strict=True)]
        if len(set(rows)) != len(rows):
            raise src.error("sweep.zip", "two positions pair the same values; expected "
                            "distinct combinations")
    random = {k: _distribution(k, v, src, f"sweep.random.{k}") for k, v in flat["random"].items()}
    count = 0
    if random or "random_count" in flat:
        if "random_count" not in flat:
            raise src.error("sweep.random.count", "missing; expected the number of draws")
        count = _int(flat["random_count"], "sweep.random.count", src, "a positive integer")
        if not random:
            raise src.error("sweep.random", "count without distributions; expected at least one "
                            "key = {uniform|normal|loguniform|choice|perturb = ...} (use "
                            "sweep.repeats for identical episodes)")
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
    sweep = Sweep(repeats=repeats, grid=grid, zip=zipped, count=count, random=random)
    if len(sweep) > _MAX_EPISODES:
        raise src.error("sweep", f"{len(sweep)} episodes; expected at most {_MAX_EPISODES}")
    return sweep


# --------------------------------------------------------------------------- expansion


def id_text(v: Any) -> str:
    """A value as written in an episode id: numbers to 12 significant digits, lists as JSON."""
    if isinstance(v, float):
        return format(v, ".12g")
    if isinstance(v, list):
        return json.dumps(v, separators=(",", ":"))
    return str(v)


def _column(key: str, values: list[Any]) -> np.ndarray:
    """Cells of one column for the distinct values of an axis (see module docstring)."""
    kind = PARAMS[key].kind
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


def _draw(key: str, d: dict[str, Any], n: int, seed: int) -> tuple[np.ndarray, Any]:
    """n draws of one random key: (cells, pose matrices (n, 4, 4) or None)."""
    rng = _rng(seed, key)
    dist = d["dist"]
    if dist == "uniform":
        return rng.uniform(*d["uniform"], size=n), None
    if dist == "normal":
        return rng.normal(*d["normal"], size=n), None
    if dist == "loguniform":
        lo, hi = np.log(d["loguniform"])
        return np.exp(rng.uniform(lo, hi, size=n)), None
    if dist == "choice":
        idx = rng.integers(len(d["values"]), size=n)
        return _column(key, d["values"])[idx], None
    T0 = parse_pose(d["perturb"])
    direction = rng.normal(size=(n, 3))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    offset = direction * (d["translation"] * np.cbrt(rng.uniform(size=(n, 1))))
    axis = rng.normal(size=(n, 3))
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-300)
    angle = rng.uniform(0.0, d["rotation"], size=n)
    T = T0 @ se3.angle_axis(angle, axis)
    T[:, :3, 3] = T0[:3, 3] + offset
    return np.array(format_poses(T), dtype=object), T


@dataclass
class _Expansion:
    table: pd.DataFrame
    poses: dict[str, np.ndarray]  # swept pose keys: matrices (B, 4, 4), row-aligned
    draws: dict[str, np.ndarray]  # random keys: the raw draws, row-aligned


def _expand(exp: Experiment) -> _Expansion:
    """The expansion of `exp`, computed once per Experiment (it is immutable)."""
    if "expansion" not in exp.cache:
        exp.cache["expansion"] = _compute_expansion(exp)
    return exp.cache["expansion"]


def _compute_expansion(exp: Experiment) -> _Expansion:
    sw = exp.sweep
    # blocks of the product: per block its size, and per key (cells, id texts or None, poses)
    sizes: list[int] = []
    blocks: list[dict[str, tuple[np.ndarray, np.ndarray | None, np.ndarray | None]]] = []

    def axis(key: str, values: list[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        texts = np.array([f"{key}={id_text(v)}" for v in values], dtype=object)
        poses = np.stack([parse_pose(v) for v in values]) if PARAMS[key].kind == "pose" else None
        return _column(key, values), texts, poses

    for key, values in sw.grid.items():
        sizes.append(len(values))
        blocks.append({key: axis(key, values)})
    if sw.zip:
        sizes.append(len(next(iter(sw.zip.values()))))
        blocks.append({k: axis(k, v) for k, v in sw.zip.items()})
    j_random = None
    if sw.random:
        j_random = len(blocks)
        sizes.append(sw.count)
        block = {}
        for k, d in sw.random.items():
            cells, T = _draw(k, d, sw.count, exp.seed)
            if T is None and PARAMS[k].kind == "pose":  # a choice among poses
                T = np.stack([parse_pose(c) for c in cells])
            block[k] = (cells, None, T)
        blocks.append(block)
    sizes.append(sw.repeats)

    idx = np.indices(sizes).reshape(len(sizes), -1)  # row r takes item idx[j, r] of block j
    columns: dict[str, np.ndarray] = {}
    poses: dict[str, np.ndarray] = {}
    named: list[tuple[str, np.ndarray]] = []
    for j, block in enumerate(blocks):
        for k, (cells, texts, T) in block.items():
            columns[k] = cells[idx[j]]
            if texts is not None:
                named.append((k, texts[idx[j]]))
            if T is not None:
                poses[k] = T[idx[j]]
    draws = {k: columns[k] for k in sw.random}

    pieces = [t for _, t in sorted(named, key=lambda p: p[0])]
    if j_random is not None:
        pieces.append(np.array([f"draw={i}" for i in range(sw.count)], dtype=object)[idx[j_random]])
    pieces.append(np.array([f"rep={i}" for i in range(sw.repeats)], dtype=object)[idx[-1]])
    ids = pieces[0]
    for p in pieces[1:]:
        ids = ids + "," + p

    seeds = np.array([int.from_bytes(hashlib.blake2b(f"{exp.seed}|{i}".encode(),
                                                     digest_size=8).digest(), "little")
                      for i in ids], dtype=np.uint64)
    table = pd.DataFrame({"episode_id": ids, "seed": seeds,
                          "group": _groups(exp, columns, len(ids)), **columns})
    for k in ("episode_id", "group", *columns):  # text columns as strings: Parquet-friendly
        if table[k].dtype == object:
            table[k] = table[k].astype(str)
    return _Expansion(table, poses, draws)


def _groups(exp: Experiment, columns: dict[str, np.ndarray], n: int) -> np.ndarray:
    """Short hash of the structural values of every row, computed once per distinct combination."""
    swept = [k for k in STRUCTURAL_KEYS if k in columns]

    def digest(values: dict[str, Any]) -> str:
        payload = {k: canonical(k, values.get(k, exp.base[k])) for k in STRUCTURAL_KEYS}
        return hashlib.sha256(canonical_json(payload).encode()).hexdigest()[:10]

    if not swept:
        return np.full(n, digest({}), dtype=object)
    frame = pd.DataFrame({k: columns[k] for k in swept})
    codes, uniques = pd.MultiIndex.from_frame(frame).factorize()
    labels = [digest({k: decode_cell(k, v) for k, v in zip(swept, u, strict=True)})
              for u in uniques]
    return np.array(labels, dtype=object)[codes]


def expand(exp: Experiment) -> pd.DataFrame:
    """The episode table of an experiment (module docstring), in deterministic row order."""
    return _expand(exp).table.copy()


def episode_params(exp: Experiment, row: Mapping[str, Any]) -> dict[str, Any]:
    """Every PARAMS key for one episode: the base values with the row's swept values decoded."""
    params = dict(exp.base)
    for k in exp.sweep.swept_keys():
        params[k] = decode_cell(k, row[k])
    return params


# --------------------------------------------------------------------------- episode checks


def _check_draws(exp: Experiment, draws: dict[str, np.ndarray]) -> None:
    """Every continuous random draw within its key's bounds (vectorised over draws)."""
    for k, x in draws.items():
        if exp.sweep.random[k]["dist"] in ("choice", "perturb"):
            continue
        p = PARAMS[k]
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


_COMBINATION_KEYS = ("controller.type", "target.type", "target.n", "target.side",
                     "target.radius", "target.points", "desired.pstar", "desired.pose",
                     "controller.depth", "controller.gain")
_TARGET_KEYS = ("target.type", "target.n", "target.side", "target.radius", "target.points")


def validate_episodes(exp: Experiment) -> None:
    """Checks that need the expanded sweep: draws in bounds, settings that agree, and every goal
    point in front of the camera at every episode's initial pose. Raises SpecError."""
    ex = _expand(exp)
    t = ex.table
    dup = t["episode_id"].duplicated()
    if dup.any():  # values that differ only beyond the 12 digits an id keeps
        raise exp.source.error("sweep", f"two episodes share the id {t['episode_id'][dup].iloc[0]}"
                               "; expected values that differ within 12 significant digits")
    _check_draws(exp, ex.draws)
    swept = exp.sweep.swept_keys()
    block = {k: "grid" for k in exp.sweep.grid} | {k: "zip" for k in exp.sweep.zip} | {
        k: "random" for k in exp.sweep.random}
    names = {k: f"{block[k]}.{k}" for k in swept}
    continuous = {k for k, d in exp.sweep.random.items() if d["dist"] in
                  ("uniform", "normal", "loguniform")}
    varying = [k for k in _COMBINATION_KEYS if k in swept and k not in continuous]
    rows = t.drop_duplicates(varying) if varying else t.iloc[:1]
    for _, row in rows.iterrows():
        params = episode_params(exp, row)
        try:
            check_combination(params, exp.source, row["episode_id"] if varying else "",
                              [k for k in swept if k in varying])
        except SpecError as e:  # name the block of a swept culprit: sweep.grid.<key>
            key = e.key
            if key and key.startswith("sweep."):
                key = "sweep." + names[key.removeprefix("sweep.")]
            raise exp.source.error(key, e.message) from None

    if exp.base["controller.type"] == "flowfield" and "controller.type" not in swept:
        return
    T_init = ex.poses.get("initial.pose")
    random_poses = any(k in exp.sweep.random for k in ("initial.pose", "target.pose"))
    if T_init is None:
        T_init = np.broadcast_to(parse_pose(exp.base["initial.pose"]), (len(t), 4, 4))
    T_goal = ex.poses.get("target.pose")
    tkeys = [k for k in _TARGET_KEYS if k in swept]
    groups = t.groupby(tkeys, sort=False).indices if tkeys else {(): np.arange(len(t))}
    for _, where in groups.items():
        params = episode_params(exp, t.iloc[where[0]])
        local = goal_points(params)
        G = T_goal[where] if T_goal is not None else parse_pose(params["target.pose"])[None]
        P = np.einsum("bij,nj->bni", G[:, :3, :3], local) + G[:, None, :3, 3]
        Z = depths_in_camera(P, T_init[where])
        if "controller.type" in swept:
            Z[(t["controller.type"].to_numpy()[where] == "flowfield")] = 1.0
        bad = Z <= 0
        if random_poses:  # a wide random spread may put a few starts behind the target: those
            # episodes end as behind_camera at step 0 instead of refusing the whole sweep
            bad &= False
        if bad.any():
            m, pt = np.argwhere(bad)[0]
            culprit = next((k for k in ("initial.pose", "target.pose") if k in swept), None)
            key = f"sweep.{names[culprit]}" if culprit else "initial.pose"
            eid = t["episode_id"].iloc[where[m]]
            at = f" (episode {eid})" if swept else ""
            raise exp.source.error(key, f"goal point {pt} is behind the camera at the initial "
                                   f"pose (Z = {Z[m, pt]:.3g} m in the camera frame){at}; "
                                   "expected every point in front (Z > 0)")

