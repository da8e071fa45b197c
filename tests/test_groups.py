"""The figures' group-by (`report.groups`) against pandas' own, and dots drawn in chunks.

The band and domain figures once grouped with pandas (`groupby(..., sort=False)`, its mean and
quantiles); `Groups` must give the same groups in the same order, named by the same values
(0.0 and -0.0 as pandas names them), and the same numbers bit for bit, or the figures change.
"""

from __future__ import annotations

import io

import matplotlib as mpl
import numpy as np
import pandas as pd
import pytest

from vsexp.plot import draw
from vsexp.report import plots
from vsexp.report.groups import groups

QS = [0.1, 0.5, 0.9]


def _keys(n: int, rng: np.random.Generator) -> np.ndarray:
    """Few distinct float keys, with NaN, 0.0 and -0.0 among them (-0.0 in some rows before
    any 0.0 and after it in others)."""
    x = rng.choice(np.array([-0.0, 0.0, 0.5, 1.5, np.nan, 2.0]), n)
    x[:2] = rng.permutation([-0.0, 0.0])
    return x


def _bits(a: np.ndarray) -> np.ndarray:
    """Floats as their bits (NaN as NaN), so -0.0 and 0.0 compare unequal."""
    return np.asarray(a, dtype=np.float64).view(np.int64)


@pytest.mark.parametrize("seed", range(6))
def test_one_key_groups_and_quantiles_are_pandas(seed):
    rng = np.random.default_rng(seed)
    n = 400
    x = _keys(n, rng)
    y = rng.choice(np.array([-0.0, 0.0, 1.0, 2.5, np.nan, -3.0]), n)  # ties of either zero
    want = pd.Series(y).groupby(pd.Series(x), sort=False).quantile(QS).unstack()
    by = groups([pd.Series(x)])
    assert np.array_equal(_bits(by.keys[0]), _bits(want.index.to_numpy()))  # order, names
    assert np.array_equal(_bits(by.quantiles(y, QS)), _bits(want.to_numpy()), equal_nan=True)
    number = by.lookup()
    assert [number[k] for k in want.index] == list(range(len(want)))
    assert number[-0.0] == number[0.0]  # either zero finds the zeros' group, as in an index


@pytest.mark.parametrize("seed", range(6))
def test_two_keys_groups_and_means_are_pandas(seed):
    """A pair key: groups in order of first appearance, a row with either key NaN in none,
    each group named by the value first seen in its column (a zero by the whole column's
    first zero, even one in a row dropped for the other key's NaN)."""
    rng = np.random.default_rng(seed)
    n = 500
    x, y = _keys(n, rng), _keys(n, rng)
    hit = rng.random(n) < 0.6
    want = pd.Series(hit.astype(float)).groupby([pd.Series(x), pd.Series(y)], sort=False).mean()
    by = groups([x, y])
    for j in (0, 1):
        assert np.array_equal(_bits(by.keys[j]),
                              _bits(want.index.get_level_values(j).to_numpy()))
    assert np.array_equal(_bits(by.mean(hit)), _bits(want.to_numpy()))
    assert by.sizes().sum() == (~np.isnan(x) & ~np.isnan(y)).sum()


def test_text_keys_are_factorized_as_pandas_does():
    x = pd.Series(["b", None, "a", "b", "c", "a", None], dtype=object)
    y = np.arange(7.0)
    want = pd.Series(y).groupby(x, sort=False).quantile([0.5]).unstack()
    by = groups([x])
    assert list(by.keys[0]) == list(want.index) == ["b", "a", "c"]
    assert np.array_equal(by.quantiles(y, [0.5]), want.to_numpy())


def test_start_fractions_are_the_groupby_of_the_rounded_starts():
    """The domain's dots: the (x, y) starts rounded to 12 decimals, each with the fraction of
    its episodes that converged, in pandas' group order (the dots' draw order follows it)."""
    rng = np.random.default_rng(3)
    n = 3000
    x = rng.normal(size=n // 3).repeat(3) + rng.choice([0.0, 1e-14], n)  # equal once rounded
    df = pd.DataFrame({"a": x, "b": np.tile(rng.normal(size=n // 3), 3),
                       "status": rng.choice(["converged", "max_iter"], n)})
    df.loc[5, "a"] = np.nan
    hit = (df["status"] == "converged").astype(float)
    cells = hit.groupby([df["a"].round(12), df["b"].round(12)], sort=False).mean()
    xy, fraction = plots.start_fractions(df, "a", "b", "converged")
    assert np.array_equal(xy, np.column_stack([cells.index.get_level_values(i).to_numpy()
                                               for i in (0, 1)]))
    assert np.array_equal(fraction, cells.to_numpy())


def _png(chunked: bool, n: int) -> bytes:
    rng = np.random.default_rng(0)
    xy, v = rng.normal(size=(n, 2)), rng.random(n)
    kw = {"s": 12, "alpha": 0.75, "cmap": plots.FRACTION_CMAP, "vmin": 0, "vmax": 1,
          "linewidths": 0}
    with mpl.rc_context(draw.STYLE):
        fig = draw.new_figure(7.2, 3.2)
        axes = fig.subplots(1, 2).ravel()
        for ax in axes:
            sc = (plots.ChunkedDots.scatter(ax, lambda: (xy, v), (xy[:, 0], xy[:, 1]), **kw)
                  if chunked else ax.scatter(xy[:, 0], xy[:, 1], c=v, **kw))
            ax.locator_params(nbins=5)
        fig.colorbar(sc, ax=list(axes))
        out = io.BytesIO()
        fig.savefig(out, format="png", metadata={"Software": None})
    return out.getvalue()


def test_dots_drawn_in_chunks_are_the_scatter_of_them_all(monkeypatch):
    """Ten chunks of dots, made when the figure is drawn and drawn one after another, give
    the PNG of one scatter of every dot, byte for byte: the same data limits (from the
    columns, before any dot is made), colours and order of drawing."""
    monkeypatch.setattr(plots.ChunkedDots, "CHUNK", 500)
    assert _png(True, 5000) == _png(False, 5000)
