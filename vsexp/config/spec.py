"""Load and validate an experiment file: TOML in, a checked `Experiment` out.

Layout of a file::

    name = "ibvs-gain"            # default: the file's stem; letters, digits, '_', '-', '.'
    description = "..."
    seed = 0                      # master seed: every episode's seed derives from it
    [camera]  [model]  [target]  [controller]  [initial]  [desired]  [noise]  [record]
    ...                           # the dotted keys of `config.params.PARAMS`, e.g. controller.gain
    [sweep]                       # see `vsexp.config.sweep`
    [expect]                      # see `vsexp.config.expect`

`--set key=value` overrides (`load_experiment(path, overrides)`) take a dotted key (a base key such
as `controller.gain`, `seed`, `sweep.repeats`, `sweep.grid.noise.sigma`, one field of a random
distribution such as `sweep.random.initial.pose.rotation`, `expect.median_steps.max`)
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

import hashlib
import os
import stat
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vsexp.common.errors import Source, SpecError
from vsexp.common.values import canonical_json, jsonable
from vsexp.config import expect as expect_mod
from vsexp.config import sweep as sweep_mod
from vsexp.config.expect import Expect
from vsexp.config.keys import (
    KEYS,
    PART_PARAMS,
    TOP_KEYS,
    _show,
    apply_parts,
    canonical,
    check_top,
    check_value,
    decode_cell,
    flatten,
    parse_override,
    parse_toml,
    pose_part,
    retired_message,
    suggest,
)
from vsexp.config.params import PARAMS, RETIRED_TYPES, reader
from vsexp.config.sweep import Sweep

# Used for spec_hash when the package does not define vsexp.ENGINE_VERSION.
FALLBACK_ENGINE_VERSION = "0"

SECTIONS = tuple(dict.fromkeys(k.split(".", 1)[0] for k in PARAMS))

_MAX_FILE = 1 << 20  # an experiment file is a page of text; refuse anything absurd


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
    return _parse(path, text)


def _parse(path: Path, text: str) -> tuple[str, dict[str, Any]]:
    """Text and TOML of an experiment file's text."""
    try:
        return text, parse_toml(text, "the file")
    except tomllib.TOMLDecodeError as e:
        raise SpecError(path, None, f"TOML syntax error: {e}") from None
    except ValueError as e:  # nested too deep for the checks' recursion
        raise SpecError(path, None, str(e)) from None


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
    # the hash as vsexp made it before it hashed base poses bit for bit (`compute_hash`): the
    # same as spec_hash unless a base pose holds digits its canonical text rounds away
    legacy_hash: str = ""
    overrides: tuple[str, ...] = ()
    source: Source = field(default_factory=lambda: Source("<spec>"))
    # the expanded sweep, computed once (validation, planning and running all need it)
    cache: dict[str, Any] = field(default_factory=lambda: _Memo(), repr=False)
    report: Any = None  # the [report] table (`vsexp.config.plotspec.Report`), None when not given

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


def exact_poses(base: Mapping[str, Any]) -> dict[str, str]:
    """The base poses whose canonical text (`canonical`: 12 decimals) is not, bit for bit, the
    pose the engine receives (it parses the text as written): key -> the float64 bytes of that
    (4, 4) matrix, little-endian, in hex. Swept poses are canonical already (the engine reads
    the sweep's text), and so are poses given by parts."""
    import numpy as np

    from vsexp.config.keys import param
    from vsexp.config.poses import parse_pose

    out = {}
    for k, v in base.items():
        if v is None or param(k).kind != "pose":
            continue
        T = np.asarray(parse_pose(v, key=k), dtype="<f8")
        if T.tobytes() != np.asarray(parse_pose(canonical(k, v), key=k), dtype="<f8").tobytes():
            out[k] = T.tobytes().hex()
    return out


def compute_hash(resolved: Mapping[str, Any], exact: Mapping[str, str] | None = None) -> str:
    """sha256 of what decides the results: seed, base values, sweep and the engine version, and
    `exact` (`exact_poses`): the bits of each base pose its canonical text does not give, so
    that SE3.Rz(0.6) and SE3.Rz(0.6000000000001) are two experiments (without `exact`, the hash
    of older versions: both alike, though the engine computes different numbers).

    Name, description and [expect] are left out: editing them changes no stored number, so it
    must not force a rerun. Base values equal to their defaults are left out too, so a release
    that adds a setting keeps every stored experiment's hash; a release that changes a default
    bumps `vsexp.ENGINE_VERSION` instead. `exact` is in the payload only where it is not empty,
    so every experiment whose poses round-trip keeps the hash older versions gave it.
    """
    import vsexp

    version = getattr(vsexp, "ENGINE_VERSION", FALLBACK_ENGINE_VERSION)
    defaults = {k: jsonable(canonical(k, p.default)) for k, p in PARAMS.items()}
    base = {k: v for k, v in resolved["base"].items() if defaults.get(k, object()) != v}
    payload = {"seed": resolved["seed"], "base": base, "sweep": resolved["sweep"],
               "engine_version": version, **({"exact": dict(exact)} if exact else {})}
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


def load_experiment(path: str | Path, overrides: Sequence[str] = (), text: str | None = None,
                    without: Sequence[str] = ()) -> Experiment:
    """Read, override and validate an experiment file; raise SpecError on the first mistake.
    `text`: the file's text as stored (a manifest's), instead of reading `path`; `without`:
    top-level tables left out (a variation of a study has no [expect] nor [report] of its
    own: `vsexp.run.across`)."""
    path = Path(path)
    text, raw = _read(path) if text is None else _parse(path, text)
    raw = {k: v for k, v in raw.items() if k not in without}
    if "analysis" in raw:  # a camera-model analysis, not a servo sweep: vsexp.analysis
        from vsexp.config.study import load_study

        return load_study(path, text, raw, overrides)
    parsed = [parse_override(o) for o in overrides]
    src = Source(path, {k for k, _ in parsed})
    _refuse_retired(raw, src)

    top: dict[str, Any] = {}
    given: dict[str, Any] = {}
    sweep_raw: dict[str, Any] = {}
    expect_raw: dict[str, Any] = {}
    for k, v in raw.items():
        if k == "report":  # the figures a study wants: vsexp.config.plotspec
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
    name, description, seed = check_top(top, path, src)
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

    from vsexp.config.plotspec import parse_report

    report = parse_report(raw["report"], src, sweep, base) if "report" in raw else None
    exp = Experiment(name=name, description=description, path=path, text=text, base=base,
                     sweep=sweep, expect=expect, seed=seed, overrides=tuple(overrides), source=src,
                     report=report)
    resolved = exp.resolved()
    object.__setattr__(exp, "spec_hash", compute_hash(resolved, exact_poses(base)))
    object.__setattr__(exp, "legacy_hash", compute_hash(resolved))
    sweep_mod.validate_episodes(exp)
    check_unused(exp, given)
    _check_across_read(exp)
    return exp


def _check_across_read(exp: Experiment) -> None:
    """An `across` parameter key no episode reads is refused as `--set` refuses it
    (`check_unused`), naming the expectation: its variations would not load. So is an [expect]
    asking for more than `MAX_VARIATIONS` variations (each a run of its own)."""
    from vsexp.config.expect import across

    if not any(spec.across for spec in across.specs(exp.expect)):
        return
    resolved = exp.resolved()
    found = across.distinct(across.variations(exp.expect,
                                              lambda k: across.own_value(k, resolved)))
    if len(found) > across.MAX_VARIATIONS:
        raise exp.source.error("expect", f"its across fields ask for {len(found)} variations, "
                               f"each a run of its own; expected at most "
                               f"{across.MAX_VARIATIONS}")
    for spec in across.specs(exp.expect):
        for key, _ in spec.across:
            if key not in KEYS:
                continue
            try:
                check_unused(exp, [key])
            except SpecError as e:
                name = getattr(spec, "name", None) or f"compare.{spec.metric}"
                raise exp.source.error(f"expect.{name}.across.{key}", e.message) from None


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

    The sweep is a product of blocks (`vsexp.config.sweep.Expansion`), so the combinations are the
    product of each block's distinct rows over its own keys: never the whole episode table.
    """
    import pandas as pd

    from vsexp.config.sweep import expansion

    ex = expansion(exp)
    table = pd.DataFrame(index=[0])
    for j in sorted({ex.where[k] for k in keys}):
        own = [k for k in keys if ex.where[k] == j]
        rows = pd.DataFrame({k: ex.blocks[j].cells[k] for k in own})
        rows = rows.loc[~rows.astype(str).duplicated()]  # cells may be lists: compare as text
        table = table.merge(rows.reset_index(drop=True), how="cross")
    return table


def _readers(p: Any, types: Any, laws: Any) -> tuple[Any, Any]:
    """Per episode (pandas Series of controller.type and controller.law): whether its controller
    type reads the setting `p` (`used_by`), and whether its law does too (`laws`; see
    `params.reader`), decided once per distinct pair."""
    import pandas as pd

    pairs = list(zip(types, laws, strict=True))
    who = {pair: reader(*pair) for pair in set(pairs)}
    by_type = pd.Series([who[pair][1] in p.used_by for pair in pairs], index=types.index)
    by_law = pd.Series([not p.laws or who[pair][0] in p.laws for pair in pairs],
                       index=types.index)
    return by_type, by_type & by_law


def check_unused(exp: Experiment, given: Iterable[str]) -> None:
    """Refuse a setting the experiment gives (in the file, by --set or as a swept key) that no
    episode reads, by its `PARAMS` entry's `used_by` and `used_when` (`vsexp.config.params`).

    A swept controller.type (or a swept condition key) makes a setting fine as soon as one
    episode reads it. Vectorised over the episode table, which is consulted only when a key the
    rules read is swept. Raises SpecError naming the key, the controller type and what to do.
    """
    import pandas as pd

    sw = exp.sweep
    block = {k: b for b in ("grid", "zip", "random") for k in getattr(sw, b)}
    rule_keys = {"controller.law", "controller.type",
                 *(c for p in PARAMS.values() for c in p.used_when),
                 *(c for p in PARAMS.values() for w in p.used_when_by.values() for c in w)}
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
        by_type, typed = _readers(p, column("controller.type"), column("controller.law"))
        if not by_type.any():
            types = values("controller.type", everywhere)
            laws = values("controller.law", everywhere)
            under = "" if laws == ["auto"] else \
                f" with {_where('controller.law', laws, 'controller.law' in block)}"
            raise exp.source.error(
                name, f"not used by {_where('controller.type', types, 'controller.type' in block)}"
                f"{under} (used by {', '.join(p.used_by)}); remove it")
        if not typed.any():
            chosen = values("controller.law", everywhere)
            raise exp.source.error(
                name, f"not used by {_where('controller.law', chosen, 'controller.law' in block)}"
                f" (used by controller.law = {' or '.join(repr(n) for n in p.laws)}); remove it")
        reads = typed.copy()
        for cond, admissible in p.used_when.items():
            ok = column(cond).isin(admissible)
            if not (typed & ok).any():
                raise exp.source.error(
                    name, f"not used with {_where(cond, values(cond, typed), cond in block)} "
                    f"(used only with {_needs(cond, admissible)}); remove it")
            reads &= ok
        for kind, conds in p.used_when_by.items():  # conditions of one type's episodes alone
            of_kind = column("controller.type") == kind
            for cond, admissible in conds.items():
                before = reads & of_kind
                reads &= ~of_kind | column(cond).isin(admissible)
                if before.any() and not reads.any():
                    raise exp.source.error(
                        name, f"not used with {_where(cond, values(cond, before), cond in block)}"
                        f" (used by {kind} only with {_needs(cond, admissible)}); remove it")
        if not reads.any():
            needs = " and ".join(_needs(c, a) for c, a in p.used_when.items())
            raise exp.source.error(name, f"no episode reads it (used only by {', '.join(p.used_by)}"
                                   f" with {needs}); remove it")

