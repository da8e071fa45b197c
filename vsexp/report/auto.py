"""The figures chosen from a sweep's shape, for an experiment that lists none (`[report]`).

- status fractions against each swept axis (bars);
- medians with 10-90 % bands of steps, final feature error, final pose error and retreat
  against each numeric axis, one line per value of a second axis (band) and one panel per
  value of a third (facet); a metric that is the same in every episode (no retreat anywhere,
  no known pose) gets no panel;
- for two swept axes, heatmaps of the converged fraction and the median steps, faceted by a
  third;
- for random starts, a convergence domain: the varying parts of the initial pose as axes,
  one dot per start coloured by the fraction of its episodes (over the other settings) that
  converged (scatter), so no setting's dot hides another's.

An axis is a swept key with a finite set of values that varies in the runs; the keys of a
`[sweep.zip]` group are one axis (their `plotspec.zip_column`). A swept pose whose values
differ in one part only (a rotation angle) is plotted by that part, a number. An axis that a
figure neither draws, colours nor facets is pooled, and its title says so
(`plots.full_title`).
"""

from __future__ import annotations

from itertools import pairwise

import pandas as pd

from vsexp.config.plotspec import POSE_PARTS, Plot, pose_keys, zip_column, zip_groups
from vsexp.report.data import varies
from vsexp.report.frame import is_numeric
from vsexp.store.manifest import Manifest

BAND_METRICS = ("steps", "final_err_px", "pose_err_t", "retreat")
MAX_HUE_VALUES = 10
MAX_FACET_PANELS = 12  # a third axis is faceted when its panels stay this few, else pooled


def _varying_parts(frame: pd.DataFrame, key: str) -> list[str]:
    cols = [f"{key}.{p}" for p in POSE_PARTS]
    return [c for c in cols if c in frame and varies(frame[c].round(9))]


def axes(frame: pd.DataFrame, manifest: Manifest) -> list[str]:
    """The finite swept axes that vary, a pose replaced by its one varying part and a zip
    group's keys by its one column."""
    finite = manifest.group_keys
    for keys in zip_groups((manifest.resolved or {}).get("sweep")):
        column = zip_column(keys)
        if column in frame and any(k in finite for k in keys):
            at = min(finite.index(k) for k in keys if k in finite)
            finite = [k for k in finite if k not in keys]
            finite.insert(at, column)
    out = []
    for k in finite:
        if k not in frame or not varies(frame[k]):
            continue
        if k in pose_keys():
            parts = _varying_parts(frame, k)
            out.append(parts[0] if len(parts) == 1 else k)
        else:
            out.append(k)
    return list(dict.fromkeys(out))  # a pose part swept itself and found in its pose: once


def _domain_pairs(parts: list[str]) -> list[tuple[str, str]]:
    """The (x, y) panels of a convergence domain over varying pose parts: each translation
    against the next, each angle against the next (x-y, y-z; roll-pitch, pitch-yaw), and a lone
    part of one kind against the first of the other, so no panel mixes metres with radians
    unless it must."""
    t = [p for p in parts if p.rsplit(".", 1)[1] in ("x", "y", "z")]
    r = [p for p in parts if p not in t]
    pairs = [*pairwise(t), *pairwise(r)]
    lone, other = (t, r) if len(t) == 1 else (r, t)
    if len(lone) == 1 and other:
        pairs.append((lone[0], other[0]) if lone is t else (other[0], lone[0]))
    return pairs


def _name(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_")


def choose(frame: pd.DataFrame, manifest: Manifest) -> list[Plot]:
    """The plots for this experiment's sweep shape, each with a file name."""
    ax = axes(frame, manifest)
    plots = [Plot("bars", x=(a,), y=("status",), name=f"status_by_{_name(a)}",
                  title=f"Episode outcomes against {a}") for a in ax]
    for a in ax:
        if not is_numeric(frame, a):
            continue
        others = [b for b in ax if b != a and frame[b].nunique() <= MAX_HUE_VALUES]
        hue = others[0] if others else None
        ys = tuple(m for m in BAND_METRICS if m in frame and varies(frame[m]))
        if not ys:
            continue
        facet = _facet([b for b in others if b != hue], frame, len(ys))
        plots.append(Plot("band", x=(a,), y=ys, hue=hue, facet=facet,
                          name=f"metrics_by_{_name(a)}",
                          title=f"Medians and 10–90 % bands against {a}"
                          + (f", one line per {hue}" if hue else "")
                          + (f", one row of panels per {facet}" if facet else "")))
    if len(ax) >= 2:
        x, y = (ax[0], ax[1]) if is_numeric(frame, ax[0]) else (ax[1], ax[0])
        facet = _facet([b for b in ax if b not in (x, y)], frame, 2)
        plots.append(Plot("heatmap", x=(x,), y=(y,), z=("converged", "steps"), facet=facet,
                          name=f"heatmap_{_name(x)}_{_name(y)}",
                          title=f"Converged fraction and median steps over {x} and {y}"
                          + (f", one pair of panels per {facet}" if facet else "")))
    swept = manifest.swept or []
    finite = set(manifest.group_keys)
    for k in swept:
        if k in finite or k not in pose_keys():
            continue
        pairs = _domain_pairs(_varying_parts(frame, k))
        if pairs:
            plots.append(Plot("scatter", x=tuple(p[0] for p in pairs),
                              y=tuple(p[1] for p in pairs), hue="converged",
                              name=f"domain_{_name(k)}",
                              title=f"Convergence domain: random {k}, each start coloured by "
                              "the fraction of its episodes that converged"))
    return plots


def _facet(candidates: list[str], frame: pd.DataFrame, per_value: int) -> str | None:
    """The first axis whose values make at most `MAX_FACET_PANELS` panels, or None (pooled)."""
    for b in candidates:
        if frame[b].nunique() * per_value <= MAX_FACET_PANELS:
            return b
    return None
