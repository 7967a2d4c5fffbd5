"""Figure of the sliding audit: s_k against its boundary layer +-psi_k around each fault switch, both
controllers.

Inside the layer the law (2.10) nearly cancels s_k every step (s_{k+1} ~ -C w_k, docs/stability.md): per
step s_k is the measurement-driven part of the lumped uncertainty, white noise filling most of the layer,
and drawn per step it shows nothing else. The figure therefore draws, per switch (one column each) and
on the layer's scale (s_k / psi_k, the edges at +-1), two statistics of the per-step trace that a fault
moves: the largest |s_k| / psi_k over :data:`MAX_WINDOW_S` (does s_k leave the layer, and when?), and
the mean of s_k / psi_k over :data:`MEAN_WINDOW_S` (the part of the uncertainty the law's model does
not hold, which the fault shifts and the mode estimate removes). Both controllers share each axes.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure  # no pyplot: the figure is only written to a file

from smcimm.figures.canvas import DEFAULT_DPI, save_figure, sparse_ticks
from smcimm.figures.captions import CAPTIONS
from smcimm.figures.envelope import moving_average, windowed_max
from smcimm.study.sliding_audit import run_quantities

if TYPE_CHECKING:
    from smcimm.study.timeseries import Timeseries

__all__ = [
    "SLIDING_FIGURE_FILE",
    "WINDOW_S",
    "MAX_WINDOW_S",
    "MEAN_WINDOW_S",
    "sliding_figure",
    "write_sliding_figure",
]

SLIDING_FIGURE_FILE = f"{CAPTIONS['sliding'].stem}.png"
#: Window drawn around each switch [s]: a little before, most after (the mean settles in about 0.2 s).
WINDOW_S = (-0.05, 0.25)
#: Running maximum of |s_k| / psi_k [s]: a few pixel columns of a panel, so single excursions show.
MAX_WINDOW_S = 0.005
#: Moving average of s_k / psi_k [s]: long against the per-step noise, short against the settling.
MEAN_WINDOW_S = 0.02
_CONTROLLERS = (("smc", "SMC", "tab:red"), ("smc_imm", "SMC-IMM", "tab:blue"))


def write_sliding_figure(
    timeseries: Timeseries,
    mode_names: Sequence[str],
    out_dir: str | Path,
    sample_time: float,
    scenario: str | None = None,
    seed: int | None = None,
    fmt: str = "png",
    dpi: float = DEFAULT_DPI,
) -> Path:
    """Write :func:`sliding_figure` to :data:`SLIDING_FIGURE_FILE` in ``out_dir`` (suffix ``fmt``, one of
    :data:`smcimm.figures.canvas.FORMATS`); the path written."""
    fig = sliding_figure(timeseries, mode_names, sample_time, scenario, seed, dpi)
    return save_figure(fig, Path(out_dir) / SLIDING_FIGURE_FILE, fmt)


def sliding_figure(
    timeseries: Timeseries,
    mode_names: Sequence[str],
    sample_time: float,
    scenario: str | None = None,
    seed: int | None = None,
    dpi: float = DEFAULT_DPI,
) -> Figure:
    """The figure of the sliding audit: one column per fault switch, two rows on the layer's scale
    (s_k / psi_k): the running maximum of |s_k| / psi_k against the layer's edge 1 (with the fraction
    of steps outside after the switch and over the run), and the moving average of s_k / psi_k; both
    controllers in each.

    Parameters
    ----------
    timeseries : smcimm.study.timeseries.Timeseries
        :func:`smcimm.sim.simulate.simulate` output.
    mode_names : sequence of str
        Names of the modes, for the titles.
    sample_time : float
        T [s].
    scenario, seed : optional
        Named in the title.
    dpi : float
        Resolution [dots per inch] of a PNG.

    Returns
    -------
    matplotlib.figure.Figure
    """
    mode = np.asarray(timeseries.mode)
    switches = np.flatnonzero(np.diff(mode)) + 1
    t = np.asarray(timeseries.t)
    max_window = max(1, int(round(MAX_WINDOW_S / sample_time)))
    mean_window = max(1, int(round(MEAN_WINDOW_S / sample_time)))
    max_length = f"{1e3 * max_window * sample_time:g} ms"
    mean_length = f"{1e3 * mean_window * sample_time:g} ms"
    drawn, missing = [], []  # (label, colour, s_k / psi_k) of the controllers whose law input is recorded
    for name, label, colour in _CONTROLLERS:
        q = run_quantities(timeseries, name)
        if q is None:
            missing.append(label)
        else:
            drawn.append((label, colour, q["s"] / q["psi"]))
    columns = max(len(switches), 1)
    fig = Figure(figsize=(3.2 * columns + 0.5, 5.6), dpi=dpi)
    # one scale per row, labelled once: the switches compare at a glance
    axes = fig.subplots(2, columns, squeeze=False, sharex="col", sharey="row")
    before, after = (int(round(w / sample_time)) for w in WINDOW_S)
    peak, shift = 1.0, 0.1  # the rows' scales: at least the layer's edge, and a tenth of the layer
    for j, k in enumerate(switches if len(switches) else [0]):
        window = slice(max(k + before, 0), min(k + after, len(t)))
        tw = t[window]
        top, bottom = axes[0][j], axes[1][j]
        outside = []
        for label, colour, ratio in drawn:
            # the mean of the whole run cut to the window (no shorter averages at the window's ends); the
            # running maximum of the window alone (it costs samples x window)
            largest = windowed_max(np.abs(ratio[window]), max_window)
            mean = moving_average(ratio, mean_window)[window]
            top.plot(tw, largest, color=colour, linewidth=1.0, label=label if j == 0 else None)
            bottom.plot(tw, mean, color=colour, linewidth=1.4)
            peak, shift = max(peak, float(largest.max())), max(shift, float(np.abs(mean).max()))
            after_switch = ratio[window][tw >= t[k]]
            share = 100.0 * float(np.mean(np.abs(after_switch) > 1.0)) if after_switch.size else 0.0
            whole = 100.0 * float(np.mean(np.abs(ratio) > 1.0))
            outside.append(f"{label} {share:.1f} % ({whole:.1f} %)")
        top.axhline(
            1.0,
            color="tab:green",
            linewidth=1.4,
            label="layer edge $|s_k| = \\psi_k$ (2.10)" if j == 0 else None,
        )
        bottom.axhline(0.0, color="black", linewidth=0.5, linestyle=":")
        top.text(
            0.02,
            0.97,
            "steps outside after the switch (whole run):\n"
            + ", ".join(outside + [f"{m} not recorded" for m in missing]),
            transform=top.transAxes,
            ha="left",
            va="top",
            fontsize=8,
            bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.5},
        )
        for ax in (top, bottom):
            if len(switches):
                ax.axvline(
                    t[k],
                    color="black",
                    linewidth=0.8,
                    linestyle="--",
                    label="fault switch" if j == 0 and ax is top else None,
                )
            ax.grid(True, alpha=0.3)
            sparse_ticks(ax, bins=(3, 6))  # narrow columns: a few time labels
        bottom.set_xlabel("Time [s]")
        top.set_title(
            f"{mode_names[mode[k - 1]]} → {mode_names[mode[k]]} at {t[k]:g} s"
            if len(switches)
            else "no fault switch",
            fontsize=10,
            y=1.0,
        )
    axes[0][0].set_ylim(0.0, 1.35 * peak)  # a strip above the data for the text
    axes[1][0].set_ylim(-1.15 * shift, 1.15 * shift)
    axes[0][0].set_ylabel(f"largest $|s_k| / \\psi_k$\nover {max_length} [-]")
    axes[1][0].set_ylabel(f"mean of $s_k / \\psi_k$\nover {mean_length} [-]")
    handles = [
        artist for ax in axes[0] for artist in ax.lines if not (artist.get_label() or "_").startswith("_")
    ]
    fig.legend(
        handles=handles, loc="lower center", ncol=len(handles), fontsize=9, frameon=False, borderaxespad=0.3
    )
    caption = ", ".join(
        part
        for part in (f"scenario {scenario}" if scenario else "", f"seed {seed}" if seed is not None else "")
        if part
    )
    height = fig.get_figheight()
    fig.suptitle(
        CAPTIONS["sliding"].title + (f"\n{caption}" if caption else ""),
        fontsize=11,
        y=1.0 - 0.05 / height,
        va="top",
    )
    # fixed margins: tight_layout would lay every text out once more to measure it
    fig.subplots_adjust(
        left=0.95 / fig.get_figwidth(),
        right=1.0 - 0.15 / fig.get_figwidth(),
        top=1.0 - 0.85 / height,
        bottom=0.9 / height,
        wspace=0.12,
        hspace=0.12,
    )
    return fig
