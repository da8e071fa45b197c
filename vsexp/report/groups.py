"""Group-wise statistics of a frame's columns, as pandas' group-by computes them, in less memory.

pandas' `groupby` of 10^7 rows by two float columns (a convergence domain's starts, nearly all
distinct) builds a hash table of each column's values, of their pairs and a MultiIndex: over a
gigabyte. `Groups` finds the same groups by a stable sort of the keys (numpy's lexsort, about
8 bytes a row besides its index) and keeps pandas' rules, so a figure drawn from it is the one
pandas drew:

- a row with a missing key (NaN, None) is in no group (`dropna=True`);
- groups come in the order of their first row (`sort=False`);
- equal keys are one group, 0.0 and -0.0 too, and a group's key is the value first seen in its
  column among those equal to it (pandas' factorisation keeps the first of ±0);
- a group's quantile interpolates linearly between two order statistics of its non-NaN values,
  as pandas' `group_quantile` does, and of two tied values, -0.0 and 0.0, picks the one pandas'
  selection picks (`_group_quantiles`).

A text (or other non-float) key is numbered by `pandas.factorize` first, pandas' own step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

_CHUNK = 1 << 20  # sorted keys compared this many at a time (bounded temporaries)


@dataclass(frozen=True)
class Groups:
    """The groups of a table's rows by some key columns (module docstring).

    `rows` (m,): the rows with every key present, group after group in the keys' sorted order,
    each group's rows ascending; `bounds` (g + 1,): group i (in that order) is
    `rows[bounds[i]:bounds[i + 1]]`; `appearance` (g,): the groups in order of their first row,
    the order every method returns them in; `keys`: the key columns, one value per group."""

    rows: np.ndarray
    bounds: np.ndarray
    appearance: np.ndarray
    keys: tuple[np.ndarray, ...]

    def __len__(self) -> int:
        return len(self.appearance)

    def sizes(self) -> np.ndarray:
        """(g,) rows per group."""
        return np.diff(self.bounds)[self.appearance]

    def sum(self, x: np.ndarray) -> np.ndarray:
        """(g,) per group, the sum of `x` (n,) over its rows (integers exactly: booleans count)."""
        x = np.asarray(x)
        dtype = np.int64 if x.dtype.kind in "biu" else np.float64
        if not len(self):
            return np.zeros(0, dtype=dtype)
        return np.add.reduceat(x[self.rows], self.bounds[:-1], dtype=dtype)[self.appearance]

    def mean(self, x: np.ndarray) -> np.ndarray:
        """(g,) per group, the mean of boolean or 0/1 `x` (n,), a sum over a count as pandas'
        `mean` divides them (exact: no rounding in a sum of ones)."""
        return self.sum(x) / self.sizes()

    def quantiles(self, x: np.ndarray, qs: Sequence[float]) -> np.ndarray:
        """(g, len(qs)) per group, the qs-quantiles of the non-NaN values of `x` (n,), NaN for a
        group with none: pandas' `group_quantile` (linear interpolation between the order
        statistics below and above), bit for bit (`_group_quantiles`)."""
        x = np.asarray(x, dtype=np.float64)
        out = np.full((len(self), len(qs)), np.nan)
        for i, g in enumerate(self.appearance.tolist()):
            values = x[self.rows[self.bounds[g]:self.bounds[g + 1]]]  # in row order
            values = values[~np.isnan(values)]
            if len(values):
                out[i] = _group_quantiles(values, qs)
        return out

    def lookup(self) -> dict[Any, int]:
        """Each group's key (a value, or a tuple of values for several key columns) -> its
        number in `appearance` order; 0.0 and -0.0 find the same group, as in a pandas index."""
        cells = zip(*(k.tolist() for k in self.keys), strict=True)
        if len(self.keys) == 1:
            return {c[0]: i for i, c in enumerate(cells)}
        return {c: i for i, c in enumerate(cells)}


def groups(columns: Sequence[np.ndarray | pd.Series]) -> Groups:
    """The groups of rows that agree on every column of `columns` (each (n,)), as
    `pandas.Series.groupby(list(columns), sort=False)` forms them (module docstring)."""
    sortable, named = [], []
    for column in columns:
        x = np.asarray(column)
        if x.dtype.kind == "f":
            sortable.append(x)
            named.append(None)
        else:
            codes, uniques = pd.factorize(x)  # pandas' own numbering; a missing value: -1
            sortable.append(np.where(codes < 0, np.nan, codes.astype(np.float64)))
            named.append(np.asarray(uniques, dtype=object))
    n = len(sortable[0]) if sortable else 0
    present = np.ones(n, dtype=bool)
    for x in sortable:
        present &= ~np.isnan(x)
    kept = None if present.all() else np.flatnonzero(present)
    del present
    order = np.lexsort([x if kept is None else x[kept] for x in reversed(sortable)])
    rows = _index(order if kept is None else kept[order])  # stable: a group's rows ascending
    del order, kept
    bounds = _index(np.flatnonzero(np.append(_new_groups(sortable, rows), True)))
    first = rows[bounds[:-1]]  # each group's first row
    appearance = _index(np.argsort(first, kind="stable"))
    first = first[appearance]
    keys = tuple(_first_seen(x, x[first]) if names is None else names[x[first].astype(np.intp)]
                 for x, names in zip(sortable, named, strict=True))
    return Groups(rows, bounds, appearance, keys)


def _new_groups(sortable: list[np.ndarray], rows: np.ndarray) -> np.ndarray:
    """(m,) whether each of `rows` (the keys sorted) begins a group: where any key changes."""
    new = np.zeros(len(rows), dtype=bool)
    new[:1] = True
    for start in range(1, len(rows), _CHUNK):
        at = rows[start - 1:start + _CHUNK]
        for x in sortable:
            cells = x[at]
            new[start:start + len(cells) - 1] |= cells[1:] != cells[:-1]
    return new


def _index(a: np.ndarray) -> np.ndarray:
    """Row or group numbers as int32 where they fit (half the bytes of numpy's int64)."""
    return a.astype(np.int32) if not len(a) or a.max() < 2**31 - 1 else a


def _first_seen(column: np.ndarray, values: np.ndarray) -> np.ndarray:
    """`values` (each the key of one group, from `column`) with a zero replaced by the zero
    first seen in `column`, as pandas names the group of 0.0 and -0.0."""
    zero = values == 0
    if not zero.any():
        return values
    first = column[int(np.argmax(column == 0))]
    return np.where(zero, first, values)


def _group_quantiles(values: np.ndarray, qs: Sequence[float]) -> list[float]:
    """The qs-quantiles of one group's values (no NaN, in row order) as pandas'
    `group_quantile` computes them: the order statistic at q (n - 1), truncated, or the linear
    interpolation to the next. Only the sign of a zero can depend on which of equal values a
    selection picks, so values sorted by numpy give pandas' numbers unless the group holds
    both 0.0 and -0.0; then pandas' own in-place selection (`_kth_smallest`) is replayed, q
    after q, on a copy of the values (in Python: a slow path for a rare group)."""
    zero = values == 0
    both = bool(zero.any()) and 0 < np.count_nonzero(np.signbit(values[zero])) < zero.sum()
    ordered = values.tolist() if both else np.sort(values)
    kth = (lambda k: _kth_smallest(ordered, k)) if both else ordered.__getitem__
    out = []
    for q in qs:
        at = q * float(len(values) - 1)
        low = float(kth(int(at)))
        frac = at % 1
        out.append(low if frac == 0.0 else low + (float(kth(int(at) + 1)) - low) * frac)
    return out


def _kth_smallest(a: list[float], k: int) -> float:
    """The k-th smallest of `a`, which it reorders in place, by pandas' `kth_smallest_c`
    (Wirth's selection with Hoare's partition), step for step: which of two equal values
    (0.0, -0.0) ends at `a[k]` is the one pandas returns."""
    left, m = 0, len(a) - 1
    while left < m:
        x, i, j = a[k], left, m
        while True:
            while a[i] < x:
                i += 1
            while x < a[j]:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i, j = i + 1, j - 1
            if i > j:
                break
        if j < k:
            left = i
        if k < i:
            m = j
    return a[k]
