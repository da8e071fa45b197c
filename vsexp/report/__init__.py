"""Figures and the HTML page drawn from stored results (`vsexp report`).

`render` draws registered figures (see `registry` and `chapter`) from the result database and
writes one file each; `page.write` builds `results/index.html`. Nothing here simulates. Figures
are plain `matplotlib.figure.Figure` objects on the Agg canvas: no pyplot, no global backend.
"""

from __future__ import annotations

from vsexp.report import chapter  # noqa: F401  (registers the chapter's figures)
from vsexp.report.registry import REGISTRY, names, resolve
from vsexp.report.render import render

__all__ = ["REGISTRY", "names", "render", "resolve"]
