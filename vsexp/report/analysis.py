"""The report of a camera-model analysis (`vsexp.analysis`): its figure, and its page section,
whose sentences the analysis makes from the stored table (every number from the table)."""

from __future__ import annotations

import html
from pathlib import Path

import matplotlib as mpl
import pandas as pd

from vsexp.config.study import stored_settings
from vsexp.plot import draw
from vsexp.report.blocks import folded_table
from vsexp.report.data import Experiment
from vsexp.report.files import save, write_listing
from vsexp.store.manifest import Manifest

KEYS = ["episode_index", "episode_id"]  # the store's row keys, not the analysis's columns


def table(exp: Experiment) -> pd.DataFrame:
    """The stored analysis table without the store's row keys."""
    return exp.runs.drop(columns=[k for k in KEYS if k in exp.runs.columns])


def render(exp: Experiment, folder: Path, fmt: str) -> list[Path]:
    """Draw the analysis's figure into `folder` (`<analysis>.<fmt>`) and list it for the page."""
    analysis, settings = stored_settings(exp.manifest)
    with mpl.rc_context(draw.STYLE):
        fig = analysis.figure(table(exp), settings)
        title = fig._suptitle.get_text() if fig._suptitle is not None else analysis.name
        path = save(fig, Path(folder) / f"{analysis.name}.{fmt}", fmt)
    write_listing(Path(folder), [[analysis.name, title]])
    return [path]


def section_html(manifest: Manifest, runs: pd.DataFrame) -> tuple[str, str]:
    """The answer in sentences from the stored numbers, and the table's summary: (answer,
    summary), which the page places around the expectations' verdicts."""
    analysis, settings = stored_settings(manifest)
    data = runs.drop(columns=[k for k in KEYS if k in runs.columns])
    if data.empty:
        return "<p>No rows stored.</p>", ""
    said = "".join(f"<li>{html.escape(s)}</li>" for s in analysis.sentences(data, settings))
    summary = analysis.summary(data)
    return (f"<p>Analysis <code>{html.escape(analysis.name)}</code> of the camera model "
            f"({len(data)} configurations, no servo episodes): "
            f"{html.escape(' '.join(analysis.doc.split()))}</p>"
            f'<h3>What the table shows</h3><ul class="answer">{said}</ul>',
            "<h3>Summary</h3>" + folded_table(summary, left=(str(summary.columns[0]),)))
