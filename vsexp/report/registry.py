"""The figure registry: every report generator, by the chapter's figure name.

A generator is a function from loaded experiments to one matplotlib figure. Registering it with
the experiments it needs lets `vsexp report` check that those results exist before drawing, and
lets the HTML page put each figure beside the experiment that made it.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

from matplotlib.figure import Figure

from vsexp.common.errors import VsexpError


@dataclass(frozen=True)
class FigureSpec:
    """One registered figure: file stem, caption, the experiments it draws on, its generator."""

    name: str
    caption: str
    needs: tuple[str, ...]
    draw: Callable[..., Figure]


REGISTRY: dict[str, FigureSpec] = {}


def register(name: str, caption: str, needs: tuple[str, ...]) -> Callable:
    """Decorator adding a generator `draw(*experiments) -> Figure` under `name`.

    The generator receives one loaded experiment per entry of `needs`, in that order.
    """

    def wrap(fn: Callable[..., Figure]) -> Callable[..., Figure]:
        if name in REGISTRY:
            raise ValueError(f"figure {name!r} registered twice")
        REGISTRY[name] = FigureSpec(name, caption, tuple(needs), fn)
        return fn

    return wrap


def _key(name: str) -> tuple:
    """Sort figures in chapter order: fig15_4 < fig15_7a < fig15_10."""
    return tuple(int(p) if p.isdigit() else p for p in re.findall(r"\d+|[a-z]+", name))


def names() -> list[str]:
    """Every registered figure name in chapter order."""
    return sorted(REGISTRY, key=_key)


def resolve(requested: list[str]) -> list[str]:
    """Turn user names ('fig15_5', '15.5', '15.7' for all its panels) into registered names."""
    out: list[str] = []
    for raw in requested:
        key = raw.strip().lower().removesuffix(".png").removesuffix(".svg").removesuffix(".pdf")
        key = key.replace(".", "_").replace("-", "_")
        if not key.startswith("fig"):
            key = "fig" + key
        matches = [n for n in names() if n == key or re.fullmatch(re.escape(key) + "[a-z]", n)]
        if not matches:
            raise VsexpError(f"unknown figure {raw!r}; known figures: {', '.join(names())}")
        out.extend(m for m in matches if m not in out)
    return out


def for_experiment(experiment: str) -> list[str]:
    """Names of the figures drawn (at least in part) from one experiment."""
    return [n for n in names() if experiment in REGISTRY[n].needs]
