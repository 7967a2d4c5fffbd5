"""PNG figures matching Figures 3-9 of the paper, drawn from one seed's timeseries (matplotlib, Agg).

* Figures 3-5: desired position, velocity, acceleration.
* Figure 6: true and estimated (IMM, (3.7)) probability of every mode, one panel per mode, the
  intervals where that mode is the true one shaded.
* Figures 7-9: position [mm], velocity [mm/s] and acceleration [m/s^2] tracking error e = x_d - x
  (true state), SMC and SMC-IMM in separate panels on shared axes (overlaid, the noise-driven traces
  hide each other).

Every title names the scenario and the seed; fault intervals (true mode other than the nominal first
one) are shaded and labelled on Figures 3-5 and 7-9. Traces are decimated to what the PNG shows, the
min/max envelope per pixel column (spikes stay): the noisy per-step ones drawn as the band from
minimum to maximum, the smooth ones as lines through it. Legends sit outside the axes.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure  # no pyplot: figures are only written to files (Agg canvas)

from smcimm.figures.canvas import save_png, sparse_ticks
from smcimm.figures.envelope import envelope, figure_columns
from smcimm.io.matrices import plant_states

if TYPE_CHECKING:
    from smcimm.sim.timeseries import Timeseries

__all__ = ["FIGURE_FILES", "ERROR_UNITS", "mode_intervals", "build_figures", "write_figures"]

#: Figure number of the paper -> file name.
FIGURE_FILES = {
    3: "fig3_desired_position.png",
    4: "fig4_desired_velocity.png",
    5: "fig5_desired_acceleration.png",
    6: "fig6_mode_probabilities.png",
    7: "fig7_position_error.png",
    8: "fig8_velocity_error.png",
    9: "fig9_acceleration_error.png",
}
#: Error figures, by the plant's SI unit of the state: (unit label, scale from SI). Millimetres where the
#: SI values need four decimals.
ERROR_UNITS = {"m": ("mm", 1e3), "m/s": ("mm/s", 1e3), "m/s^2": ("m/s²", 1.0)}
_SMOOTHING_WINDOW_S = 0.05  # [s] moving average drawn over the per-step traces (Figures 6-9)
_COLUMN_STROKE_PX = 2.0  # [px] narrowest stroke of a decimated trace
_FAULT_COLOURS = ("tab:orange", "tab:purple", "tab:green", "tab:brown", "tab:pink")
_CONTROLLERS = (("smc", "SMC", "tab:red"), ("smc_imm", "SMC-IMM", "tab:blue"))


def mode_intervals(t: np.ndarray, mode: np.ndarray, sample_time: float) -> list[tuple[int, float, float]]:
    """Runs of constant true mode as (mode index, start s, end s); end = last step's t + T."""
    changes = np.flatnonzero(np.diff(mode)) + 1
    starts = np.concatenate(([0], changes))
    ends = np.concatenate((changes, [len(mode)]))
    return [(int(mode[s]), float(t[s]), float(t[e - 1] + sample_time)) for s, e in zip(starts, ends)]


def _shade_faults(ax, intervals, mode_names: Sequence[str], label: bool = True) -> None:
    """Shade (and label at the top of the axes) every non-nominal interval."""
    for index, start, end in intervals:
        if index == 0:
            continue
        colour = _FAULT_COLOURS[(index - 1) % len(_FAULT_COLOURS)]
        ax.axvspan(start, end, color=colour, alpha=0.15, linewidth=0)
        if label:
            ax.text(
                0.5 * (start + end),
                0.98,
                f"{mode_names[index]} fault",
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="top",
                fontsize=8,
                color=colour,
            )


def _band(ax, t: np.ndarray, y: np.ndarray, colour: str, alpha: float, label: str | None = None):
    """Draw a noisy per-step trace as the band its dense line paints: per pixel column, from its minimum
    to its maximum sample (:func:`~smcimm.figures.envelope.envelope`, spikes included), one filled polygon.

    Agg fills that polygon (two edges per scan line) many times faster than it strokes the zigzag of
    the envelope through the band (every segment crosses it). A series too short to decimate is drawn
    as its line.
    """
    te, ye = envelope(t, y, figure_columns(ax.figure))
    if len(te) == len(t):
        return ax.plot(te, ye, color=colour, alpha=alpha, linewidth=0.8, label=label)
    pairs = ye.reshape(-1, 2)
    return ax.fill_between(
        te.reshape(-1, 2).mean(axis=1),
        pairs.min(axis=1),
        pairs.max(axis=1),
        color=colour,
        alpha=alpha,
        linewidth=0,
        label=label,
    )


def _trace(ax, t: np.ndarray, y: np.ndarray, **style):
    """Plot ``y`` over ``t`` decimated to its min/max envelope per pixel column of the figure.

    A dense trace fills its columns with zigzags; its envelope is one vertical stroke per column, so
    thin strokes are widened to two pixels to cover the column as the full trace does.
    """
    te, ye = envelope(t, y, figure_columns(ax.figure))
    if len(te) < len(t):
        style["linewidth"] = max(style.get("linewidth", 1.0), _COLUMN_STROKE_PX * 72.0 / ax.figure.dpi)
    return ax.plot(te, ye, **style)


def _style(ax, ylabel: str) -> None:
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    sparse_ticks(ax)


#: Fixed margins instead of ``tight_layout``, which lays every text out once more to measure it (about
#: half of a figure's drawing time): wide enough for the y labels of the traces drawn here.
_MARGINS = {"left": 0.1, "right": 0.98}


#: Height of a two-row legend below the x label [in].
_LEGEND_ROWS_IN = 0.35


def _corner_legend(ax, side: str, **style) -> None:
    """The legend of ``ax`` in the bottom ``side`` ("left" or "right") corner of its figure, beside and
    below the x label: outside every axes, it hides no data and needs no search for a free place."""
    fig = ax.figure
    x = _MARGINS[side]
    ax.legend(
        loc=f"lower {side}",
        bbox_to_anchor=(x, 0.0),
        bbox_transform=fig.transFigure,
        frameon=False,
        borderaxespad=0.2,
        **style,
    )


def _top(fig, title_lines: int) -> float:
    """Top of the axes [figure fraction] below a title of ``title_lines`` lines at the default size."""
    return 1.0 - (0.12 + 0.2 * title_lines) / fig.get_figheight()


def _bottom(fig, extra_inches: float = 0.0) -> float:
    """Bottom of the axes [figure fraction] above the x tick labels and the x label (and ``extra_inches``
    for a figure legend below them)."""
    return (0.5 + extra_inches) / fig.get_figheight()


def _state(column: int) -> tuple[str, str]:
    """(name, SI unit) of state ``column`` as the plant declares them (``io.matrices.plant_states``)."""
    variable = plant_states()[column]
    return variable.name, variable.unit


def _desired_figure(ts, intervals, names, number: int, column: int, caption: str):
    state, unit = _state(column)
    unit = unit.replace("^2", "²")
    fig = Figure(figsize=(8, 4), dpi=120)
    ax = fig.subplots()
    # at a fixed height (above the axes: no tick labels on top), not placed by measuring the axes
    ax.set_title(f"Figure {number}: desired EHA {state} trajectory\n{caption}", y=1.0)
    ax.set_xlabel("Time [s]")
    _style(ax, f"Desired {state} [{unit}]")
    _trace(ax, ts.t, ts.xd[:, column], color="black", linewidth=1.2, label="desired $x_d$")
    _shade_faults(ax, intervals, names)
    _corner_legend(ax, "right", fontsize=8)
    fig.subplots_adjust(**_MARGINS, top=_top(fig, 2), bottom=_bottom(fig))
    return fig


def _moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` samples (shorter windows at the ends).

    Sample i averages ``values[i - window + 1 + h : i + h + 1]``, h = (window - 1) // 2, clipped to the
    series (the alignment of ``np.convolve(..., mode="same")``), from a running sum: O(n), not O(n window).
    """
    n = len(values)
    sums = np.concatenate(([0.0], np.cumsum(values, dtype=float)))
    centre = np.arange(n)
    low = np.clip(centre - (window - 1 - (window - 1) // 2), 0, n)
    high = np.clip(centre + (window - 1) // 2 + 1, 0, n)
    return (sums[high] - sums[low]) / (high - low)


def _probability_figure(ts, intervals, names, sample_time: float, caption: str):
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    r = ts.smc_imm_mu.shape[1]
    fig = Figure(figsize=(8, 1.9 * r + 1.4), dpi=120)
    axes = fig.subplots(r, 1, sharex=True, squeeze=False)
    axes = axes[:, 0]
    fig.suptitle(f"Figure 6: true and estimated mode probabilities (IMM)\n{caption}")
    window = max(1, int(round(_SMOOTHING_WINDOW_S / sample_time)))
    average = f"estimated, {1e3 * window * sample_time:g} ms moving average"
    for j, ax in enumerate(axes):
        estimated = ts.smc_imm_mu[:, j]
        for index, start, end in intervals:
            if index == j:
                ax.axvspan(start, end, color="tab:green", alpha=0.18, linewidth=0)
        _band(ax, ts.t, estimated, "tab:blue", 0.15)
        _trace(ax, ts.t, _moving_average(estimated, window), color="tab:blue", linewidth=1.2)
        _trace(ax, ts.t, (ts.mode == j).astype(float), color="black", linewidth=1.0)
        ax.set_ylim(-0.05, 1.1)
        _style(ax, f"μ {names[j]} [-]")
    axes[-1].set_xlabel("Time [s]")
    # Legend proxies at full opacity: the per-step trace is faint on purpose, its entry must not be.
    handles = [
        Patch(color="tab:green", alpha=0.18, label="true mode (shaded)"),
        Patch(color="tab:blue", alpha=0.5, label="estimated, per step"),
        Line2D([], [], color="tab:blue", linewidth=1.2, label=average),
        Line2D([], [], color="black", linewidth=1.0, label="true (0 or 1)"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.subplots_adjust(**_MARGINS, top=_top(fig, 2), bottom=_bottom(fig, 0.3), hspace=0.15)
    return fig


def _error_figure(ts, intervals, names, number: int, column: int, caption: str, sample_time: float):
    state, si_unit = _state(column)
    unit, scale = ERROR_UNITS[si_unit]
    window = max(1, int(round(_SMOOTHING_WINDOW_S / sample_time)))
    fig = Figure(figsize=(8, 5.6 + _LEGEND_ROWS_IN), dpi=120)
    axes = fig.subplots(2, 1, sharex=True, sharey=True)
    fig.suptitle(f"Figure {number}: {state} tracking error, SMC and SMC-IMM\n{caption}")
    for ax, (prefix, label, colour) in zip(axes, _CONTROLLERS):
        error = scale * (ts.xd[:, column] - ts.log(prefix).x[:, column])
        rms = float(np.sqrt(np.mean(error**2)))
        _band(ax, ts.t, error, colour, 0.6, label=f"{label}, per step (RMS {rms:.3g} {unit})")
        _trace(
            ax,
            ts.t,
            _moving_average(error, window),
            color="black",
            linewidth=1.0,
            label=f"{label}, {1e3 * window * sample_time:g} ms moving average",
        )
        ax.axhline(0.0, color="black", linewidth=0.5, linestyle=":")
        _shade_faults(ax, intervals, names, label=ax is axes[0])
        _style(ax, f"{label}: $x_d - x$ [{unit}]")
        _corner_legend(ax, "left" if ax is axes[0] else "right", fontsize=7)
    axes[-1].set_xlabel("Time [s]")
    fig.subplots_adjust(**_MARGINS, top=_top(fig, 2), bottom=_bottom(fig, _LEGEND_ROWS_IN), hspace=0.1)
    return fig


def build_figures(
    timeseries: Timeseries,
    mode_names: Sequence[str],
    sample_time: float,
    scenario: str = "",
    seed: int = 0,
) -> dict:
    """The figures as matplotlib ``Figure`` objects (figure number -> thunk building it).

    Returns
    -------
    dict of int -> callable() -> matplotlib.figure.Figure
        In :data:`FIGURE_FILES` order; each call draws one figure (the caller closes it).
    """
    intervals = mode_intervals(timeseries.t, timeseries.mode, sample_time)
    caption = f"scenario {scenario or '(unnamed)'}, seed {seed}"
    ts, names = timeseries, mode_names
    figures = {
        n: (lambda n=n, c=c: _desired_figure(ts, intervals, names, n, c, caption))
        for n, c in ((3, 0), (4, 1), (5, 2))
    }
    figures[6] = lambda: _probability_figure(ts, intervals, names, sample_time, caption)
    figures.update(
        {
            n: (lambda n=n, c=c: _error_figure(ts, intervals, names, n, c, caption, sample_time))
            for n, c in ((7, 0), (8, 1), (9, 2))
        }
    )
    return figures


def write_figures(
    timeseries: Timeseries,
    mode_names: Sequence[str],
    out_dir: str | Path,
    sample_time: float,
    progress: bool = True,
    scenario: str = "",
    seed: int = 0,
    numbers: Sequence[int] | None = None,
) -> list[Path]:
    """Write Figures 3-9 as PNGs into ``out_dir`` (:data:`FIGURE_FILES`).

    Parameters
    ----------
    timeseries : smcimm.sim.timeseries.Timeseries
        :func:`smcimm.sim.simulate.simulate` output (drawn: t, mode, xd, smc_x, smc_imm_x, smc_imm_mu).
    mode_names : sequence of str
        Names of the r modes (index 0 nominal), for the labels.
    out_dir : str or Path
        Existing directory.
    sample_time : float
        T [s], the length of the last step of a fault interval.
    progress : bool
        Show a progress bar on stderr (drawing 80,000-step traces takes seconds).
    scenario : str
        Scenario name, and ``seed`` the seed of ``timeseries``: named in every title.
    seed : int
    numbers : sequence of int, optional
        Only these figures (keys of :data:`FIGURE_FILES`); default all.

    Returns
    -------
    list of Path
        The written files, in figure order.
    """
    from tqdm import tqdm

    out = Path(out_dir)
    paths = []
    figures = build_figures(timeseries, mode_names, sample_time, scenario, seed)
    if numbers is not None:
        figures = {number: figures[number] for number in numbers}
    with tqdm(figures.items(), desc="figures", unit="fig", file=sys.stderr, disable=not progress) as bar:
        for number, build in bar:
            fig = build()
            paths.append(save_png(fig, out / FIGURE_FILES[number]))
    return paths
