"""The page's HTML blocks: tables (long ones folded), folded lists and reflowed prose.

Kept below `page` and `analysis` (both build sections from them) so neither imports the other.
Every text is escaped here; callers pass plain strings.
"""

from __future__ import annotations

import html
import re
from typing import Any

import numpy as np
import pandas as pd

TOP_ROWS = 12  # rows of a table shown before the fold
MAX_ROWS = 600  # rows written at all; the rest are named with the command that lists them
TOP_ITEMS = 6  # items of a list shown before the fold


def cell(x: Any) -> str:
    """A table cell: numbers to 4 significant digits, NaN as a dash, text escaped."""
    if isinstance(x, float | np.floating):
        if not np.isfinite(x):
            return "–" if np.isnan(x) else str(x)
        return f"{x:.4g}"
    return html.escape(str(x))


def table_html(df: pd.DataFrame, left: tuple[str, ...] = ()) -> str:
    """A DataFrame as a plain HTML table, text columns left-aligned."""
    cls = ['l' if c in left else '' for c in df.columns]
    head = "".join(f'<th class="{k}">{html.escape(str(c))}</th>' for c, k in zip(df.columns, cls,
                                                                                   strict=True))
    body = ["<tr>" + "".join(f'<td class="{k}">{cell(v)}</td>' for v, k in zip(row, cls,
                                                                             strict=True))
            + "</tr>" for row in df.itertuples(index=False, name=None)]
    return (f'<div class="tbl"><table><thead><tr>{head}</tr></thead>'
            f"<tbody>{''.join(body)}</tbody></table></div>")


def folded_table(df: pd.DataFrame, left: tuple[str, ...] = (), top: int = TOP_ROWS,
                 more: str = "") -> str:
    """A table's first `top` rows, the next ones (up to MAX_ROWS in all) folded in a
    `<details>`; `more` says where the rest beyond MAX_ROWS can be read (a command)."""
    if len(df) <= top:
        return table_html(df, left)
    shown = table_html(df.iloc[:top], left)
    rest = df.iloc[top:MAX_ROWS]
    cut = len(df) - top - len(rest)
    tail = (f"<p>{cut} more rows are not on the page{': ' + html.escape(more) if more else ''}"
            "</p>" if cut else "")
    return (shown + f'<details class="rows"><summary>{len(df) - top} more rows (of {len(df)})'
            f"</summary>{table_html(rest, left)}{tail}</details>")


def folded_list(items: list[str], summary: str, top: int = TOP_ITEMS, escape: bool = True) -> str:
    """A bulleted list, its first `top` items shown and the rest folded under `summary`."""
    lis = [f"<li>{html.escape(i) if escape else i}</li>" for i in items]
    if len(lis) <= top:
        return f"<ul>{''.join(lis)}</ul>"
    return (f"<ul>{''.join(lis[:top])}</ul><details><summary>{html.escape(summary)}</summary>"
            f"<ul>{''.join(lis[top:])}</ul></details>")


_ITEM = re.compile(r"^\s*(?:[-*•]|\d+[.)])\s+")


def prose_html(text: str) -> str:
    """Text written with hard line breaks (a TOML description) as paragraphs that reflow: lines
    join into one paragraph, a blank line starts a new one, and a line that starts with '-',
    '*' or '1.' starts a list item (the lines below it, up to the next item or blank line,
    continue it)."""
    out: list[str] = []
    for para in re.split(r"\n\s*\n", text.strip()):
        lines = [ln for ln in para.splitlines() if ln.strip()]
        if not lines:
            continue
        blocks: list[tuple[str, list[str]]] = []  # ("p" | "li", words)
        for ln in lines:
            if _ITEM.match(ln):
                blocks.append(("li", [_ITEM.sub("", ln).strip()]))
            elif blocks:
                blocks[-1][1].append(ln.strip())
            else:
                blocks.append(("p", [ln.strip()]))
        items: list[str] = []
        for kind, words in blocks:
            joined = html.escape(" ".join(words))
            if kind == "li":
                items.append(f"<li>{joined}</li>")
                continue
            if items:
                out.append(f"<ul>{''.join(items)}</ul>")
                items = []
            out.append(f'<p class="desc">{joined}</p>')
        if items:
            out.append(f"<ul class=\"desc\">{''.join(items)}</ul>")
    return "".join(out)
