"""Drawing registered figures to files: load what each needs once, draw, save, close.

Kept apart from the generators so that loading, error collection and file writing are the same
for every figure, and a failure in one figure leaves the others drawn.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib as mpl

from vsexp.errors import VsexpError
from vsexp.report import data, draw
from vsexp.report.registry import REGISTRY

FORMATS = ("png", "svg", "pdf")


@dataclass
class Rendered:
    """What a render call produced: files written and, per figure that could not be, why."""

    written: list[Path] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)


def render(names: list[str], out: Path, fmt: str = "png",
           results: Path = Path("results")) -> Rendered:
    """Draw each named figure from the experiments under `results` into `out/<name>.<fmt>`.

    Missing or incomplete results do not stop the other figures; they are collected in
    `Rendered.failed` so the caller can report them all at once.
    """
    if fmt not in FORMATS:
        raise VsexpError(f"unknown figure format {fmt!r}: expected one of {', '.join(FORMATS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    loaded: dict[str, data.Experiment | VsexpError] = {}
    done = Rendered()
    for name in names:
        spec = REGISTRY[name]
        try:
            exps = []
            for need in spec.needs:
                if need not in loaded:
                    try:
                        loaded[need] = data.load(need, Path(results))
                    except VsexpError as e:
                        loaded[need] = e
                got = loaded[need]
                if isinstance(got, VsexpError):
                    raise got
                exps.append(got)
            with mpl.rc_context(draw.STYLE):
                fig = spec.draw(*exps)
                path = out / f"{name}.{fmt}"
                tmp = path.with_name(f".{path.name}.tmp")
                fig.savefig(tmp, format=fmt, metadata=_metadata(fmt))
                os.replace(tmp, path)
            done.written.append(path)
        except VsexpError as e:
            done.failed[name] = str(e)
    return done


def _metadata(fmt: str) -> dict | None:
    """File metadata without dates, so the same results give byte-identical figures."""
    if fmt == "png":
        return {"Software": None}
    if fmt == "svg":
        return {"Date": None}
    return {"CreationDate": None}
