"""`results/index.html`: one self-contained page over every stored experiment and its figures.

Per experiment: its description, the experiment file as written, a summary table computed from
the result database, its expectations re-checked against the stored runs, and the figures drawn
from it, embedded as base64 so the page opens anywhere without a network or the folder beside it.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from vsexp.common.errors import VsexpError
from vsexp.report import registry
from vsexp.report.render import LISTING, NOTHING_TO_PLOT, chapter_experiments, read_listing

MIME = {"png": "image/png", "svg": "image/svg+xml", "pdf": "application/pdf"}

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0 auto;
max-width:1180px;padding:1.5em;color:#222;line-height:1.45}
h1{font-size:1.6em;margin-bottom:.2em} h2{font-size:1.25em;border-bottom:2px solid #ddd;
padding-bottom:.2em;margin-top:2.2em} h3{font-size:1.02em;margin:1.2em 0 .4em}
pre{background:#f6f8fa;border:1px solid #e3e6ea;padding:.7em;overflow:auto;font-size:.82em}
.tbl{max-width:100%;overflow-x:auto;margin:.4em 0}
table{border-collapse:collapse;font-size:.85em} th,td{border:1px solid #d0d4d9;
padding:.25em .55em;text-align:right} th{background:#f0f2f5} td.l,th.l{text-align:left}
.pass{color:#176f2c;font-weight:600} .fail{color:#b3261e;font-weight:600}
.missing{color:#8a5a00} figure{margin:1em 0} figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.88em;color:#444;margin-top:.3em} nav a{margin-right:.8em}
details summary{cursor:pointer;color:#245;margin:.4em 0}
.desc{white-space:pre-wrap}
h1.part{font-size:1.45em;margin-top:2em;color:#245;border-bottom:3px solid #245}
"""


def _fmt(x: Any) -> str:
    """A table cell: numbers to 4 significant digits, NaN as a dash, text escaped."""
    if isinstance(x, float | np.floating):
        if not np.isfinite(x):
            return "–" if np.isnan(x) else str(x)
        return f"{x:.4g}"
    return html.escape(str(x))


def summary(runs: pd.DataFrame, swept: list[str]) -> pd.DataFrame:
    """`vsexp show`'s summary: one row per setting of the swept parameters (one group-by, so
    every number sits in its own group's row)."""
    from vsexp.store.summary import group_columns, summarize

    return summarize(runs, group_columns(runs, swept))


def table_html(df: pd.DataFrame, left: tuple[str, ...] = ()) -> str:
    """A DataFrame as a plain HTML table, text columns left-aligned."""
    head = "".join(f'<th class="{"l" if c in left else ""}">{html.escape(str(c))}</th>'
                   for c in df.columns)
    body = []
    for _, r in df.iterrows():
        cells = "".join(f'<td class="{"l" if c in left else ""}">{_fmt(r[c])}</td>'
                        for c in df.columns)
        body.append(f"<tr>{cells}</tr>")
    return (f'<div class="tbl"><table><thead><tr>{head}</tr></thead>'
            f"<tbody>{''.join(body)}</tbody></table></div>")


def stored_expect(manifest: dict) -> Any:
    """The [expect] table the stored results were run with (as `vsexp check` judges them)."""
    from vsexp.config.expect import from_resolved

    expect = from_resolved(manifest.get("expect"), f"the manifest of {manifest.get('name')}")
    return expect if len(expect) else None


def expectations_html(manifest: dict, runs: pd.DataFrame) -> str:
    """The experiment's [expect] table re-checked on the stored runs, each outcome marked."""
    from vsexp.config import expect as ex

    try:
        expect = stored_expect(manifest)
        if expect is None:
            return "<p>No expectations.</p>"
        outcomes = ex.check(expect, runs)
    except (VsexpError, KeyError, TypeError, ValueError) as e:
        return f'<p class="fail">Could not check expectations: {html.escape(str(e))}</p>'
    items = []
    for o in outcomes:
        line = ex.format_outcomes([o]).splitlines()[0]
        text = line.split(None, 1)[1] if " " in line else line
        mark = '<span class="pass">held</span>' if o.ok else '<span class="fail">FAILED</span>'
        items.append(f"<li>{mark} — <code>{html.escape(text)}</code></li>")
    held = sum(o.ok for o in outcomes)
    cls = "pass" if held == len(outcomes) else "fail"
    return (answer_html(outcomes)
            + f'<p class="{cls}">{held} of {len(outcomes)} expectations hold.</p>'
            f"<ul>{''.join(items)}</ul>")


def answer_html(outcomes: list) -> str:
    """A study's answer: one sentence per expectation, its claim and the stored numbers
    (`vsexp.config.expect.sentences`), where the expectations make claims; '' where none does."""
    from vsexp.config import expect as ex

    if not any(o.claim for o in outcomes):
        return ""
    said = "".join(f"<li>{html.escape(s)}</li>" for s in ex.sentences(outcomes))
    return f'<h3>What the stored numbers show</h3><ul class="answer">{said}</ul>'


def source_text(manifest: dict) -> str:
    """The experiment file as written, from the manifest (falls back to the resolved spec)."""
    text = manifest.get("experiment_text")
    if isinstance(text, str) and text.strip():
        return text
    return json.dumps(manifest.get("resolved", {}), indent=2)


def figure_html(path: Path, caption: str, anchor: str | None = None,
                page_dir: Path | None = None) -> str:
    """One figure embedded as base64 (PNG, SVG) or linked (PDF, relative to `page_dir`, the
    page's folder), with its caption; `anchor` is its element id (default: the file's stem)."""
    fmt = path.suffix.lstrip(".")
    if fmt == "pdf":
        href = os.path.relpath(path, page_dir) if page_dir is not None else path.name
        body = f'<a href="{html.escape(href)}">{html.escape(path.name)}</a>'
    else:
        data = base64.b64encode(path.read_bytes()).decode()
        body = f'<img alt="{html.escape(path.stem)}" src="data:{MIME[fmt]};base64,{data}">'
    title = path.stem.replace("fig15_", "Fig. 15.")
    return (f'<figure id="{html.escape(anchor or path.stem)}">{body}<figcaption>'
            f"<b>{html.escape(title)}</b> {html.escape(caption)}</figcaption></figure>")


def _order(names: list[str]) -> list[str]:
    """Chapter experiments in the order of their first figure, then the rest by name."""
    first: dict[str, int] = {}
    for i, fig in enumerate(registry.names()):
        for need in registry.REGISTRY[fig].needs:
            first.setdefault(need, i)
    return sorted(names, key=lambda n: (first.get(n, 10**6), n))


EXERCISE_NAME = re.compile(r"ex\d*_")  # ex_chaumette_rotation, ex10_photometric
PARTS = (("chapter", "The chapter's experiments"), ("exercises", "Exercise studies"),
         ("own", "Your experiments"))


def part_of(name: str, manifest: dict | None) -> str:
    """Which part of the page an experiment belongs to: the chapter's (a registered figure
    needs it), an exercise study (its file lies under experiments/exercises/, or its name is
    `ex_...` or `exN_...`, as the shipped ones are), or the user's own (`explore_gains` too)."""
    if name in chapter_experiments() or name.startswith("ch15_"):
        return "chapter"
    where = str((manifest or {}).get("experiment_file") or "").replace("\\", "/")
    if "experiments/exercises/" in where or EXERCISE_NAME.match(name):
        return "exercises"
    return "own"


def build(results: Path, figures: Path, fmt: str = "png") -> str:
    """The whole page as a string, from every experiment stored under `results`: the chapter's
    experiments first, then the exercise studies, then the user's own, each in its section."""
    from vsexp.store import store

    stored = dict(store.list_experiments(results)) if Path(results).is_dir() else {}
    names = _order(sorted(set(stored) | chapter_experiments()))
    groups = {key: [n for n in names if part_of(n, stored.get(n)) == key] for key, _ in PARTS}
    nav = "".join(f"<p><b>{title}:</b> " + " ".join(
        f'<a href="#{html.escape(n)}">{html.escape(n)}</a>' for n in groups[key]) + "</p>"
        for key, title in PARTS if groups[key])
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'>"
             f"<title>vsexp: stored experiments</title><style>{CSS}</style></head><body>",
             "<h1>vsexp: the chapter's figures and every stored experiment</h1>",
             "<p>Every figure below was drawn by <code>vsexp report</code> from the Parquet "
             "results of the experiment beside it; nothing here was re-simulated.</p>",
             f"<nav>{nav}</nav>", _overview(figures, fmt, stored)]
    shown: set[str] = set()  # a figure drawn from two experiments is embedded once
    for key, title in PARTS:
        if not groups[key]:
            continue
        parts.append(f'<h1 class="part" id="part-{key}">{html.escape(title)}</h1>')
        for name in groups[key]:
            parts.append(_experiment_html(results, figures, fmt, name, stored.get(name), shown))
    parts.append("</body></html>")
    return "\n".join(parts)


def _overview(figures: Path, fmt: str, stored: dict) -> str:
    """A table of every chapter figure: what it shows, the experiment(s) it comes from, and
    whether it has been drawn."""
    rows = []
    for fig in registry.names():
        spec = registry.REGISTRY[fig]
        links = ", ".join(f'<a href="#{html.escape(n)}">{html.escape(n)}</a>'
                          + ("" if n in stored else ' <span class="missing">(not run)</span>')
                          for n in spec.needs)
        drawn = (figures / f"{fig}.{fmt}").exists()
        state = "drawn" if drawn else '<span class="missing">not drawn</span>'
        title = fig.replace("fig15_", "Fig. 15.")
        rows.append(f'<tr><td class="l">{title}</td><td class="l">{html.escape(spec.caption)}'
                    f'</td><td class="l">{links}</td><td class="l">{state}</td></tr>')
    return ("<h2>Figures</h2><div class='tbl'><table><thead><tr><th class='l'>figure</th>"
            "<th class='l'>shows</th><th class='l'>experiment</th><th class='l'>state</th></tr>"
            "</thead><tbody>" + "".join(rows) + "</tbody></table></div>")


def _experiment_html(results: Path, figures: Path, fmt: str, name: str,
                     manifest: dict | None, shown: set[str]) -> str:
    out = [f'<h2 id="{html.escape(name)}">{html.escape(name)}</h2>']
    if manifest is None:
        stem = name.removeprefix("ch15_")
        out.append(f'<p class="missing">Not run yet: <code>vsexp run '
                   f'experiments/chapter/{html.escape(stem)}.toml</code></p>')
        return "\n".join(out)
    from vsexp.store import store

    desc = manifest.get("description") or (manifest.get("resolved") or {}).get("description")
    out.append(f'<p class="desc">{html.escape(str(desc or "").strip())}</p>')
    if manifest.get("experiment_file"):
        out.append(f"<p>File: <code>{html.escape(str(manifest['experiment_file']))}</code>; "
                   f"state: {html.escape(str(manifest.get('state', '?')))}; "
                   f"{'rows' if manifest.get('analysis') else 'episodes'}: "
                   f"{manifest.get('episodes', '?')}</p>")
    runs, _ = store.load(name, results=results)
    if manifest.get("analysis"):  # a camera-model analysis: its sentences and summary
        from vsexp.report.analysis import section_html

        out.append(section_html(manifest, runs))
    else:
        out.append("<h3>Summary</h3>")
        swept = list(manifest.get("group_by", manifest.get("swept")) or [])
        out.append(table_html(summary(runs, swept), left=tuple(swept))
                   if not runs.empty else "<p>No episodes stored.</p>")
    out.append("<h3>Expectations</h3>")
    out.append(expectations_html(manifest, runs))
    out.append("<details><summary>Experiment file</summary>"
               f"<pre>{html.escape(source_text(manifest))}</pre></details>")
    figs = registry.for_experiment(name)
    if not figs:
        out.append(_plots_html(figures / name, fmt, name, results))
        return "\n".join(out)
    out.append("<h3>Figures</h3>")
    for fig in figs:
        path = figures / f"{fig}.{fmt}"
        if path.exists():
            if fig in shown:
                out.append(f'<p>{fig.replace("fig15_", "Fig. 15.")}: see <a href="#{fig}">'
                           "above</a>.</p>")
            else:
                out.append(figure_html(path, registry.REGISTRY[fig].caption,
                                       page_dir=results))
                shown.add(fig)
        else:
            out.append(f'<p class="missing">{fig}: not drawn yet (<code>vsexp report '
                       f"{fig}</code>)</p>")
    return "\n".join(out)


def _plots_html(folder: Path, fmt: str, name: str, page_dir: Path) -> str:
    """The figures `vsexp report NAME` drew into `folder`, in the order of its listing."""
    drawn = read_listing(folder)
    if not drawn and (folder / LISTING).is_file():  # drawn, and there was nothing to plot
        return f'<h3>Figures</h3><p class="missing">{html.escape(NOTHING_TO_PLOT)}</p>'
    listed = [(folder / f"{stem}.{fmt}", title) for stem, title in drawn]
    listed = [(p, t) for p, t in listed if p.exists()]
    if not listed:
        return (f'<h3>Figures</h3><p class="missing">No figures drawn yet (<code>vsexp report '
                f"{html.escape(name)}</code>)</p>")
    return "<h3>Figures</h3>" + "".join(figure_html(p, t, f"{name}-{p.stem}", page_dir)
                                     for p, t in listed)


def write(results: Path, figures: Path, fmt: str = "png") -> Path:
    """Write `results/index.html` atomically and return its path."""
    from vsexp.store.store import write_bytes_atomic

    target = Path(results) / "index.html"
    write_bytes_atomic(target, build(Path(results), Path(figures), fmt).encode())
    return target
