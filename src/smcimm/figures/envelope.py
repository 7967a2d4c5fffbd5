"""Decimation of long traces to what a figure can show: a min/max envelope per pixel column.

A line of 80,000 samples drawn into a few hundred pixel columns costs the renderer every segment but
shows, per column, only the vertical span from the smallest to the largest value. Keeping exactly
those two samples per column (in their time order) draws the same pixels, spikes included, at a
fraction of the cost.
"""

from __future__ import annotations

import numpy as np

__all__ = ["envelope", "figure_columns"]


def figure_columns(fig) -> int:
    """Pixel columns of a matplotlib figure's full width: no axes of it has more."""
    return max(1, int(np.ceil(fig.get_figwidth() * fig.dpi)))


def envelope(t: np.ndarray, y: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """The samples of ``y`` that a plot ``columns`` pixels wide shows: per column its minimum and maximum.

    The time range ``[t[0], t[-1]]`` is cut into ``columns`` equal columns; each non-empty column
    contributes its smallest and its largest sample, at their own times and in time order (the same
    sample twice when a column holds one). Series of at most ``2 * columns`` samples are returned whole.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times, non-decreasing [s].
    y : ndarray, shape (n,)
        Values.
    columns : int
        Pixel columns of the plot (>= 1).

    Returns
    -------
    t, y : ndarray, shape (2 m,) each
        ``m`` the number of non-empty columns; or copies of the inputs for short series.
    """
    t, y = np.asarray(t), np.asarray(y)
    n = len(t)
    if n <= 2 * columns:
        return t.copy(), y.copy()
    span = float(t[-1] - t[0])
    column = (
        np.minimum(((t - t[0]) / span * columns).astype(np.int64), columns - 1)
        if span > 0
        else np.zeros(n, dtype=np.int64)
    )
    starts = np.flatnonzero(np.r_[True, column[1:] != column[:-1]])
    lengths = np.diff(np.r_[starts, n])
    # the columns side by side, padded to the longest one (padding never chosen)
    index = starts[:, None] + np.arange(lengths.max())
    inside = index < (starts + lengths)[:, None]
    values = y[np.minimum(index, n - 1)]
    low = np.where(inside, values, np.inf).argmin(axis=1)
    high = np.where(inside, values, -np.inf).argmax(axis=1)
    picked = (starts[:, None] + np.sort(np.column_stack((low, high)), axis=1)).ravel()
    return t[picked], y[picked]
