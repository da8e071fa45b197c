"""`vsexp keys`: every setting an experiment may give, without writing a file.

One row a key of `vsexp.config.params.PARAMS` and each pose part (`config.keys.PART_PARAMS`): its
type, unit, default, bounds, the controller types that read it (and when), and how it may be
swept. The README's settings table is this command's `--format markdown` output
(tests/test_keys.py holds the two equal). Attached to the main group through
`vsexp.cli._PLUGINS`; it imports the parameter table alone (numpy, no pandas, no engine).
"""

from __future__ import annotations

from typing import Any

import click

from vsexp.common.setting import Param

EPILOG = """\b
Examples:
  vsexp keys                         every setting
  vsexp keys controller.             the controller's settings (a prefix)
  vsexp keys --format markdown       the README's table
\b
Columns: type (choice: one of the words under bounds); default ("none": unset, the
meaning says what then applies); read by (the controller types whose episodes read it, and
"when" another key has a value: any other setting is refused, even at its default);
sweep: "any block" (grid, zip, and every [sweep.random] distribution), "values" (grid,
zip and random choice), "values, perturb" (poses: random perturb too); "one batch a
value": each value is its own engine batch (a structural key).
"""

_PIPE = " \\| "  # between a choice's words: a pipe, escaped for Markdown

COLUMNS = ("key", "type", "unit", "default", "bounds", "read by", "sweep")

_TYPES = {"float": "float", "int": "int", "str": "choice", "floats": "list of numbers",
          "pose": "pose", "points": "list of points", "depth": "depth", "gain": "gain",
          "history": "history", "path": "file", "axes": "list of axes"}

# what an unset (None) default means, where the meaning is another value
_UNSET = {"camera.u0": "image centre", "camera.v0": "image centre", "model.f": "camera.f",
          "model.u0": "camera.u0", "model.v0": "camera.v0"}

_KIND_BOUNDS = {
    "pose": "x, y and z each within ±1e+06 m",
    "points": "[x, y, z] rows",
    "depth": "'true', 'estimate', 'filtered', > 0, or one > 0 per target point",
    "gain": "> 0, or six >= 0",
    "history": "'none', 'full' or every k-th step, k >= 1",
    "floats": "finite numbers",
    "path": "an image file OpenCV reads",
    "axes": "distinct names of vx, vy, vz, wx, wy, wz; at least one",
}


def _number(x: float) -> str:
    return "inf" if x == float("inf") else f"{x:g}"


def _default(p: Param) -> str:
    from vsexp.config.params import DEFAULT_ETERM, DEFAULT_GAIN
    from vsexp.geometry.targets import DESIRED_POSE

    per_law = {"controller.gain": DEFAULT_GAIN, "controller.eterm": DEFAULT_ETERM}
    if p.key in per_law:
        return "by law: " + ", ".join(f"{law} {_number(v)}" for law, v in per_law[p.key].items())
    if p.key == "desired.pose":
        return DESIRED_POSE
    if p.default is None:
        return _UNSET.get(p.key, "none")
    if isinstance(p.default, float):
        return _number(p.default)
    return str(p.default)


def _bounds(p: Param) -> str:
    if p.kind == "str":
        return _PIPE.join(p.choices)
    if p.key == "desired.pstar":
        return "[u, v] rows, one per target point"
    if p.kind in _KIND_BOUNDS:
        return _KIND_BOUNDS[p.kind]
    parts = []
    if p.minimum is not None:
        parts.append(f"{'>' if p.exclusive_minimum else '>='} {_number(p.minimum)}")
    if p.maximum is not None:
        parts.append(f"<= {_number(p.maximum)}")
    if p.extra.get("allow_inf"):
        parts.append("inf allowed")
    return ", ".join(parts) or "any finite number"


def _read_by(p: Param, every: tuple[str, ...]) -> str:
    from vsexp.config.params import IBVS_TYPES

    who = ("every law" if set(p.used_by) == set(every)
           else "every IBVS law" if set(p.used_by) == set(IBVS_TYPES) else ", ".join(
               t + (" (when " + "; ".join(f"{k} = " + " or ".join(map(str, v))
                                         for k, v in p.used_when_by[t].items()) + ")"
                    if t in p.used_when_by else "") for t in p.used_by))
    if p.laws:  # a law's own setting (`LawType.settings`), or one only some laws read
        who = " or ".join(p.laws) + " (controller.law)" + (
            "" if set(p.used_by) >= set(IBVS_TYPES) else f" on {who}")
    conditions = [f"{k} = " + " or ".join("unset" if v is None else str(v) for v in values)
                  for k, values in p.used_when.items()]
    return who + (f" (when {'; '.join(conditions)})" if conditions else "")


def _sweep(p: Param) -> str:
    from vsexp.config.params import NUMERIC_KINDS

    how = ("any block" if p.kind in NUMERIC_KINDS
           else "values, perturb" if p.kind == "pose" else "values")
    return how + ("; one batch a value" if p.structural else "")


def rows(prefix: str = "") -> list[tuple[str, ...]]:
    """One row (COLUMNS) a setting whose key starts with `prefix`, in the table's order, each
    pose followed by its parts."""
    from vsexp.config.keys import PART_PARAMS
    from vsexp.config.params import CONTROLLER_TYPES, PARAMS, UNITS

    params: list[Param] = []
    for key, p in PARAMS.items():
        params.append(p)
        parts = [q for k, q in PART_PARAMS.items() if k.rpartition(".")[0] == key]
        params.extend(Param(q.key, q.kind, q.default, q.doc, minimum=q.minimum,
                            maximum=q.maximum, used_by=p.used_by, used_when=p.used_when)
                      for q in parts)
    out = []
    for p in params:
        if not p.key.startswith(prefix):
            continue
        unit = UNITS[p.key] if p.key in UNITS else ("rad" if p.key.endswith(
            ("roll", "pitch", "yaw")) else "m")
        default = "the pose's own" if p.key not in PARAMS else _default(p)
        out.append((p.key, _TYPES[p.kind], unit, default, _bounds(p),
                    _read_by(p, CONTROLLER_TYPES), _sweep(p)))
    return out


def markdown(table: list[tuple[str, ...]]) -> str:
    """`table` as a Markdown table (keys in code spans)."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + " --- |" * len(COLUMNS)]
    lines += ["| " + " | ".join((f"`{r[0]}`", *r[1:])) + " |" for r in table]
    return "\n".join(lines)


def text(table: list[tuple[str, ...]], meanings: dict[str, str]) -> str:
    """`table` as a block a setting: key, type and unit; its meaning; then the other columns."""
    lines = []
    for key, kind, unit, default, bounds, read_by, sweep in table:
        lines.append(f"{key}  {kind}" + (f", {unit}" if unit else ""))
        if meanings.get(key):
            lines.append(f"    {meanings[key]}")
        bounds = bounds.replace(_PIPE, " | ")
        lines.append(f"    default {default}; {bounds}; read by "
                     f"{read_by}; sweep: {sweep}")
    return "\n".join(lines)


@click.command("keys", epilog=EPILOG)
@click.argument("prefix", required=False, default="")
@click.option("--format", "fmt", type=click.Choice(["text", "markdown"]), default="text",
              show_default=True, help="A block a setting, with its meaning, or "
              "the README's Markdown table.")
def keys(prefix: str, fmt: str) -> None:
    """List every setting an experiment may give (those whose key starts with PREFIX)."""
    from vsexp.common.errors import VsexpError
    from vsexp.config.keys import KEYS, param, suggest

    table = rows(prefix)
    if not table:
        raise VsexpError(f"no setting starts with {prefix!r}{suggest(prefix, KEYS)}")
    meanings: dict[str, Any] = {r[0]: param(r[0]).doc for r in table}
    click.echo(markdown(table) if fmt == "markdown" else text(table, meanings))
