"""Figures 3-9 of the paper, drawn from one seed's timeseries (matplotlib, Agg or a vector backend).

* Figures 3-5: desired position, velocity, acceleration.
* Figure 6: true and estimated (IMM, (3.7)) probability of every mode, one panel per mode, the
  estimate as its moving average over :data:`SMOOTHING_WINDOW_S` (the per-step estimate jumps between
  0 and 1 from one step to the next; its range per pixel column would paint the panel full); a last
  panel the fraction of steps misclassified (argmax mu not the true mode) over the same window.
* Figures 7-9: position [mm], velocity [mm/s] and acceleration [m/s^2] tracking error e = x_d - x
  (true state), SMC and SMC-IMM overlaid on one axes per reading (:data:`ERROR_PANELS`): the error
  itself where it is smooth (position), its moving average where noise hides its slow part (velocity),
  its RMS over :data:`RMS_WINDOW_S` where noise dominates (velocity, acceleration), and the ratio of
  the controllers' RMS per interval of constant true mode (the paper's "improvement", Sec. 5.2).

Every title is the figure's title in :mod:`smcimm.figures.captions` (where the question the figure
answers and its reading are, for the gallery) and names the scenario and the seed; fault intervals
(true mode other than the nominal first one) are shaded and labelled, in a strip left free above the
data. Traces are decimated to what the figure shows, the min/max envelope per pixel column at the
figure's dpi (spikes stay). Legends sit below the axes and name only artists drawn in them.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure  # no pyplot: figures are only written to files
from tqdm import tqdm

from smcimm.figures.canvas import DEFAULT_DPI, save_figure, sparse_ticks
from smcimm.figures.captions import CAPTIONS
from smcimm.figures.envelope import envelope, figure_columns, moving_average, windowed_rms
from smcimm.io.matrices import plant_states

if TYPE_CHECKING:
    from smcimm.study.timeseries import Timeseries

__all__ = [
    "FIGURE_FILES",
    "ERROR_UNITS",
    "ERROR_PANELS",
    "SMOOTHING_WINDOW_S",
    "RMS_WINDOW_S",
    "mode_intervals",
    "interval_rms_ratios",
    "build_figures",
    "write_figures",
]

#: Figure number of the paper -> file name (PNG; the suffix follows the format written).
FIGURE_FILES = {
    number: f"{caption.stem}.png" for number, caption in CAPTIONS.items() if isinstance(number, int)
}
#: Error figures, by the plant's SI unit of the state: (unit label, scale from SI). Millimetres where the
#: SI values need four decimals.
ERROR_UNITS = {"m": ("mm", 1e3), "m/s": ("mm/s", 1e3), "m/s^2": ("m/s²", 1.0)}
#: Panels of the error figures, by the plant's SI unit of the state, top to bottom: "error" (e per step),
#: "average" (its moving average over SMOOTHING_WINDOW_S), "rms" (its RMS over RMS_WINDOW_S), "ratio" (SMC RMS
#: / SMC-IMM RMS per interval of constant true mode). The position error is smooth: per step it is its own
#: average. The velocity error is a slow part under measurement-driven noise of about the same RMS: both are
#: shown. The acceleration error is that noise, zero-mean: its average is flat, its RMS is the reading.
ERROR_PANELS = {
    "m": ("error", "ratio"),
    "m/s": ("average", "rms", "ratio"),
    "m/s^2": ("rms", "ratio"),
}
SMOOTHING_WINDOW_S = 0.05  # [s] moving average of the per-step traces (Figures 6, 8)
RMS_WINDOW_S = 0.1  # [s] windowed RMS of the errors (Figures 8, 9)
_COLUMN_STROKE_PX = 2.0  # [px] narrowest stroke of a decimated trace
_FAULT_COLOURS = ("tab:orange", "tab:purple", "tab:green", "tab:brown", "tab:pink")
_CONTROLLERS = (("smc", "SMC", "tab:red"), ("smc_imm", "SMC-IMM", "tab:blue"))
#: Fraction of an axes' height left free above the data for the fault labels.
_LABEL_STRIP = 0.14


def mode_intervals(t: np.ndarray, mode: np.ndarray, sample_time: float) -> list[tuple[int, float, float]]:
    """Runs of constant true mode as (mode index, start s, end s); end = last step's t + T."""
    changes = np.flatnonzero(np.diff(mode)) + 1
    starts = np.concatenate(([0], changes))
    ends = np.concatenate((changes, [len(mode)]))
    return [(int(mode[s]), float(t[s]), float(t[e - 1] + sample_time)) for s, e in zip(starts, ends)]


def interval_rms_ratios(errors_smc: np.ndarray, errors_imm: np.ndarray, mode: np.ndarray) -> np.ndarray:
    """SMC RMS / SMC-IMM RMS of the error over each run of constant true mode (:func:`mode_intervals`
    order); shape (runs,). NaN where the SMC-IMM's RMS is zero."""
    changes = np.flatnonzero(np.diff(mode)) + 1
    bounds = np.concatenate(([0], changes, [len(mode)]))
    ratios = []
    for start, end in zip(bounds[:-1], bounds[1:]):
        smc = np.sqrt(np.mean(np.square(errors_smc[start:end])))
        imm = np.sqrt(np.mean(np.square(errors_imm[start:end])))
        ratios.append(smc / imm if imm > 0 else np.nan)
    return np.array(ratios)


def _shade_faults(ax, intervals, mode_names: Sequence[str], label: bool = True) -> None:
    """Shade every non-nominal interval; label it (``label``) in the strip above the data
    (:func:`_label_strip`)."""
    for index, start, end in intervals:
        if index == 0:
            continue
        colour = _FAULT_COLOURS[(index - 1) % len(_FAULT_COLOURS)]
        ax.axvspan(start, end, color=colour, alpha=0.15, linewidth=0)
        if label:
            ax.text(
                0.5 * (start + end),
                1.0 - 0.2 * _LABEL_STRIP,
                f"{mode_names[index]} fault",
                transform=ax.get_xaxis_transform(),
                ha="center",
                va="top",
                fontsize=8,
                color=colour,
            )


def _label_strip(ax) -> None:
    """Raise the top of the y limits so that the data fill the axes below a strip of :data:`_LABEL_STRIP`
    of its height: the fault labels in it touch no trace."""
    low, high = ax.get_ylim()
    ax.set_ylim(low, low + (high - low) / (1.0 - _LABEL_STRIP))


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
_MARGINS = {"left": 0.11, "right": 0.98}
#: Height of one legend row below the x label [in].
_LEGEND_ROW_IN = 0.2


def _figure_legend(fig, axes, ncol: int) -> int:
    """One legend below every axes of ``fig``, of the labelled artists of ``axes`` in drawing order (each
    entry is an artist drawn); the number of its rows."""
    handles = [
        artist
        for ax in axes
        for artist in (*ax.collections, *ax.patches, *ax.lines)
        if not (artist.get_label() or "_").startswith("_")
    ]
    fig.legend(handles=handles, loc="lower center", ncol=ncol, fontsize=8, frameon=False, borderaxespad=0.3)
    return -(-len(handles) // ncol)


def _top(fig, title_lines: int) -> float:
    """Top of the axes [figure fraction] below a title of ``title_lines`` lines at the default size."""
    return 1.0 - (0.12 + 0.2 * title_lines) / fig.get_figheight()


def _suptitle(fig, text: str) -> None:
    """The title of a figure of several axes, its top 0.05 in below the figure's (:func:`_top` leaves
    room for it at any figure height)."""
    fig.suptitle(text, y=1.0 - 0.05 / fig.get_figheight(), va="top")


def _bottom(fig, legend_rows: int = 0) -> float:
    """Bottom of the axes [figure fraction] above the x tick labels and the x label (and a figure legend
    of ``legend_rows`` rows below them)."""
    return (0.5 + 0.1 * bool(legend_rows) + _LEGEND_ROW_IN * legend_rows) / fig.get_figheight()


def _window(seconds: float, sample_time: float) -> tuple[int, str]:
    """Samples of a window of ``seconds`` (at least one) and its length as text ("50 ms")."""
    samples = max(1, int(round(seconds / sample_time)))
    return samples, f"{1e3 * samples * sample_time:g} ms"


def _state(column: int) -> tuple[str, str]:
    """(name, SI unit) of state ``column`` as the plant declares them (``io.matrices.plant_states``)."""
    variable = plant_states()[column]
    return variable.name, variable.unit


def _desired_figure(ts, intervals, names, number: int, column: int, caption: str, dpi: float):
    state, unit = _state(column)
    unit = unit.replace("^2", "²")
    fig = Figure(figsize=(8, 4), dpi=dpi)
    ax = fig.subplots()
    # at a fixed height (above the axes: no tick labels on top), not placed by measuring the axes
    ax.set_title(f"{CAPTIONS[number].title}\n{caption}", y=1.0)
    ax.set_xlabel("Time [s]")
    _style(ax, f"Desired {state} [{unit}]")
    _trace(ax, ts.t, ts.xd[:, column], color="black", linewidth=1.2, label="desired $x_d$")
    _label_strip(ax)
    _shade_faults(ax, intervals, names)
    rows = _figure_legend(fig, [ax], ncol=1)
    fig.subplots_adjust(**_MARGINS, top=_top(fig, 2), bottom=_bottom(fig, rows))
    return fig


def _probability_figure(ts, intervals, names, sample_time: float, caption: str, dpi: float):
    mu, mode, t = ts.smc_imm_mu, np.asarray(ts.mode), ts.t
    r = mu.shape[1]
    window, length = _window(SMOOTHING_WINDOW_S, sample_time)
    fig = Figure(figsize=(8, 1.5 * r + 1.1 + 2.0), dpi=dpi)
    axes = fig.subplots(r + 1, 1, sharex=True, squeeze=False, gridspec_kw={"height_ratios": [1] * r + [0.8]})
    axes = axes[:, 0]
    _suptitle(fig, f"{CAPTIONS[6].title}\n{caption}")
    for j, ax in enumerate(axes[:r]):
        first = j == 0
        shaded = [(start, end) for index, start, end in intervals if index == j]
        for i, (start, end) in enumerate(shaded):
            label = "true mode (shaded)" if first and i == 0 else None
            ax.axvspan(start, end, color="tab:green", alpha=0.18, linewidth=0, label=label)
        _trace(
            ax,
            t,
            (mode == j).astype(float),
            color="black",
            linewidth=1.0,
            label="true μ (0 or 1)" if first else None,
        )
        _trace(
            ax,
            t,
            moving_average(mu[:, j], window),
            color="tab:blue",
            linewidth=1.4,
            label=f"estimated μ (3.7), mean over {length}" if first else None,
        )
        ax.set_ylim(-0.05, 1.1)
        _style(ax, f"μ {names[j]} [-]")
    ax = axes[-1]
    wrong = (mu.argmax(axis=1) != mode).astype(float)
    _trace(
        ax,
        t,
        moving_average(wrong, window),
        color="tab:red",
        linewidth=1.2,
        label=f"misclassified (argmax μ ≠ true mode), fraction over {length}; "
        f"whole run {100 * wrong.mean():.1f} %",
    )
    ax.set_ylim(-0.05, 1.05)
    ax.set_yticks([0.0, 0.5, 1.0])
    _label_strip(ax)
    _shade_faults(ax, intervals, names)
    ax.set_ylabel("misclassified [-]")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("Time [s]")
    rows = _figure_legend(fig, axes, ncol=2)
    fig.subplots_adjust(**_MARGINS, top=_top(fig, 2), bottom=_bottom(fig, rows), hspace=0.15)
    return fig


def _ratio_panel(ax, errors: dict, mode: np.ndarray, intervals) -> None:
    """SMC RMS / SMC-IMM RMS per interval of constant true mode (a step each, its value written on it)
    and over the whole run (dashed)."""
    ratios = interval_rms_ratios(errors["smc"], errors["smc_imm"], mode)
    edges = [intervals[0][1], *(end for _, _, end in intervals)]
    whole = float(np.sqrt(np.mean(errors["smc"] ** 2)) / np.sqrt(np.mean(errors["smc_imm"] ** 2)))
    ax.stairs(
        ratios,
        edges,
        baseline=None,
        color="black",
        linewidth=1.4,
        label="RMS ratio SMC / SMC-IMM per interval",
    )
    ax.axhline(
        whole, color="tab:gray", linewidth=1.0, linestyle="--", label=f"RMS ratio, whole run: {whole:.3g}"
    )
    ax.axhline(1.0, color="black", linewidth=0.5, linestyle=":")
    for ratio, (_, start, end) in zip(ratios, intervals):
        if np.isfinite(ratio):
            ax.annotate(
                f"{ratio:.3g}",
                (0.5 * (start + end), ratio),
                xytext=(0, 3),
                textcoords="offset points",
                ha="center",
                va="bottom",
                fontsize=8,
            )
    finite = ratios[np.isfinite(ratios)]
    low, high = min([1.0, whole, *finite]), max([1.0, whole, *finite])
    pad = 0.3 * max(high - low, 0.1)  # room for the values written on the steps
    ax.set_ylim(low - pad, high + pad)


def _error_figure(
    ts, intervals, names, number: int, column: int, caption: str, sample_time: float, dpi: float
):
    state, si_unit = _state(column)
    unit, scale = ERROR_UNITS[si_unit]
    panels = ERROR_PANELS[si_unit]
    t, mode = ts.t, np.asarray(ts.mode)
    average, average_length = _window(SMOOTHING_WINDOW_S, sample_time)
    rms_window, rms_length = _window(RMS_WINDOW_S, sample_time)
    errors = {
        prefix: scale * (ts.xd[:, column] - ts.log(prefix).x[:, column]) for prefix, _, _ in _CONTROLLERS
    }
    heights = [0.7 if panel == "ratio" else 1.0 for panel in panels]
    fig = Figure(figsize=(8, 2.0 * sum(heights) + 1.9), dpi=dpi)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False, gridspec_kw={"height_ratios": heights})
    axes = axes[:, 0]
    _suptitle(fig, f"{CAPTIONS[number].title}\n{caption}")
    statistics = {
        "error": (lambda e: e, f"$e$ [{unit}]"),
        "average": (lambda e: moving_average(e, average), f"$e$, mean over\n{average_length} [{unit}]"),
        "rms": (lambda e: windowed_rms(e, rms_window), f"$e$, RMS over\n{rms_length} [{unit}]"),
    }
    labelled = False
    for ax, panel in zip(axes, panels):
        if panel == "ratio":
            _ratio_panel(ax, errors, mode, intervals)
            _style(ax, "RMS ratio\nSMC / SMC-IMM [-]")
        else:
            statistic, ylabel = statistics[panel]
            for prefix, label, colour in _CONTROLLERS:
                rms = float(np.sqrt(np.mean(errors[prefix] ** 2)))
                legend = f"{label} (RMS of $e$ over the run {rms:.3g} {unit})" if not labelled else None
                _trace(ax, t, statistic(errors[prefix]), color=colour, linewidth=1.0, label=legend)
            labelled = True
            if panel != "rms":
                ax.axhline(0.0, color="black", linewidth=0.5, linestyle=":")
            _style(ax, ylabel)
        if ax is axes[0]:
            _label_strip(ax)
        _shade_faults(ax, intervals, names, label=ax is axes[0])
    axes[-1].set_xlabel("Time [s]")
    rows = _figure_legend(fig, axes, ncol=2)
    fig.subplots_adjust(**_MARGINS, top=_top(fig, 2), bottom=_bottom(fig, rows), hspace=0.12)
    return fig


def build_figures(
    timeseries: Timeseries,
    mode_names: Sequence[str],
    sample_time: float,
    scenario: str = "",
    seed: int = 0,
    dpi: float = DEFAULT_DPI,
) -> dict:
    """The figures as matplotlib ``Figure`` objects (figure number -> thunk building it).

    Parameters
    ----------
    dpi : float
        Resolution of the figures [dots per inch]: of a PNG, and of the decimation of long traces.

    Returns
    -------
    dict of int -> callable() -> matplotlib.figure.Figure
        In :data:`FIGURE_FILES` order; each call draws one figure (the caller closes it).
    """
    intervals = mode_intervals(timeseries.t, timeseries.mode, sample_time)
    caption = f"scenario {scenario or '(unnamed)'}, seed {seed}"
    ts, names = timeseries, mode_names
    figures = {
        n: (lambda n=n, c=c: _desired_figure(ts, intervals, names, n, c, caption, dpi))
        for n, c in ((3, 0), (4, 1), (5, 2))
    }
    figures[6] = lambda: _probability_figure(ts, intervals, names, sample_time, caption, dpi)
    figures.update(
        {
            n: (lambda n=n, c=c: _error_figure(ts, intervals, names, n, c, caption, sample_time, dpi))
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
    fmt: str = "png",
    dpi: float = DEFAULT_DPI,
) -> list[Path]:
    """Write Figures 3-9 into ``out_dir`` (:data:`FIGURE_FILES`, suffix ``fmt``).

    Parameters
    ----------
    timeseries : smcimm.study.timeseries.Timeseries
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
    fmt : str
        File format, one of :data:`smcimm.figures.canvas.FORMATS`.
    dpi : float
        Resolution [dots per inch] (:func:`build_figures`).

    Returns
    -------
    list of Path
        The written files, in figure order.
    """
    out = Path(out_dir)
    paths = []
    figures = build_figures(timeseries, mode_names, sample_time, scenario, seed, dpi=dpi)
    if numbers is not None:
        figures = {number: figures[number] for number in numbers}
    with tqdm(figures.items(), desc="figures", unit="fig", file=sys.stderr, disable=not progress) as bar:
        for number, build in bar:
            fig = build()
            paths.append(save_figure(fig, out / FIGURE_FILES[number], fmt))
    return paths
