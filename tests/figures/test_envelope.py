"""The min/max envelope per pixel column keeps what a figure shows: every column's extremes, spikes
included."""

from __future__ import annotations

import numpy as np
import pytest

from smcimm.figures.envelope import envelope


def _columns_of(times: np.ndarray, t: np.ndarray, columns: int) -> np.ndarray:
    """The pixel column of each of ``times`` on a plot of the range of ``t``."""
    return np.minimum(((times - t[0]) / (t[-1] - t[0]) * columns).astype(int), columns - 1)


@pytest.mark.parametrize("n,columns", [(80_000, 960), (10_001, 7), (5_000, 2_000), (3_001, 1)])
def test_envelope_keeps_the_minimum_and_maximum_of_every_column(n, columns):
    rng = np.random.default_rng(n)
    t = np.arange(n) * 1e-4
    y = rng.standard_normal(n)
    y[n // 3] = 50.0  # a one-sample spike stays visible
    te, ye = envelope(t, y, columns)
    assert len(te) == len(ye) == 2 * len(np.unique(_columns_of(t, t, columns)))
    assert 50.0 in ye and np.all(np.diff(te) >= 0)  # in time order
    full, kept = _columns_of(t, t, columns), _columns_of(te, t, columns)
    for c in np.unique(full)[:: max(1, columns // 50)]:
        assert ye[kept == c].min() == y[full == c].min() and ye[kept == c].max() == y[full == c].max()
    # every kept point is a sample of the series, at its own time
    assert np.array_equal(ye, y[np.round(te / 1e-4).astype(int)])


def test_envelope_is_exact_for_short_series():
    t, y = np.arange(100) * 0.1, np.sin(np.arange(100))
    te, ye = envelope(t, y, 50)
    assert np.array_equal(te, t) and np.array_equal(ye, y)
    assert ye is not y
