"""Decimation of long traces to what a figure can show (a min/max envelope per pixel column), and the
windowed statistics the figures draw of noisy per-step traces (moving average, windowed RMS).

A line of 80,000 samples drawn into a few hundred pixel columns costs the renderer every segment but
shows, per column, only the vertical span from the smallest to the largest value. Keeping exactly
those two samples per column (in their time order) draws the same pixels, spikes included, at a
fraction of the cost.
"""

from __future__ import annotations

import numpy as np

__all__ = ["envelope", "figure_columns", "moving_average", "windowed_rms", "windowed_max"]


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


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` samples (shorter windows at the ends).

    Sample i averages ``values[i - window + 1 + h : i + h + 1]``, h = (window - 1) // 2, clipped to the
    series (the alignment of ``np.convolve(..., mode="same")``), from a running sum: O(n), not O(n window).

    Parameters
    ----------
    values : ndarray, shape (n,)
    window : int
        Samples per average (>= 1).

    Returns
    -------
    ndarray, shape (n,)
    """
    n = len(values)
    sums = np.concatenate(([0.0], np.cumsum(values, dtype=float)))
    centre = np.arange(n)
    low = np.clip(centre - (window - 1 - (window - 1) // 2), 0, n)
    high = np.clip(centre + (window - 1) // 2 + 1, 0, n)
    return (sums[high] - sums[low]) / (high - low)


def windowed_rms(values: np.ndarray, window: int) -> np.ndarray:
    """Centred root mean square over ``window`` samples, aligned as :func:`moving_average`; shape (n,)."""
    return np.sqrt(np.maximum(moving_average(np.square(values, dtype=float), window), 0.0))


def windowed_max(values: np.ndarray, window: int) -> np.ndarray:
    """Centred running maximum over ``window`` samples, aligned as :func:`moving_average` (shorter
    windows at the ends); shape (n,). O(n window): for the few thousand samples of a zoomed panel."""
    n = len(values)
    if n == 0:
        return np.asarray(values, dtype=float)
    before = window - 1 - (window - 1) // 2
    padded = np.pad(np.asarray(values, dtype=float), (before, window - 1 - before), constant_values=-np.inf)
    return np.lib.stride_tricks.sliding_window_view(padded, window).max(axis=1)
