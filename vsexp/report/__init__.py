"""Figures and the HTML page drawn from stored results (`vsexp report`).

`render` draws registered figures (see `registry` and `chapter`) from the result database and
writes one file each; `page.write` builds `results/index.html` from `answer` (the expectations'
summarised sentences) and `blocks` (tables, folds, prose); `files` writes and reads every figure,
listing and page without following links or leaving its folder. Nothing here simulates. Figures
are plain `matplotlib.figure.Figure` objects on the Agg canvas: no pyplot, no global backend.

Importing the package is cheap (the command-line plugins `cli` and `plot_cli` live here, and
`vsexp --help` must not load matplotlib or pandas): the chapter's figures are registered when
`REGISTRY`, `names` or `resolve` is first asked for, or when `render` or `page` is imported.
"""

from __future__ import annotations

from typing import Any

__all__ = ["REGISTRY", "names", "resolve"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from vsexp.report import chapter, registry  # noqa: F401  (chapter registers its figures)

        return getattr(registry, name)
    raise AttributeError(f"module 'vsexp.report' has no attribute {name!r}")
