"""Figure of the sliding audit: s_k with its boundary layer +-psi_k around each fault switch, both controllers."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure  # no pyplot: the figure is only written to a file (Agg canvas)

from smcimm.figures.canvas import save_png, sparse_ticks
from smcimm.study.sliding_audit import run_quantities

if TYPE_CHECKING:
    from smcimm.sim.timeseries import Timeseries

__all__ = ["SLIDING_FIGURE_FILE", "write_sliding_figure"]

SLIDING_FIGURE_FILE = "sliding_layer_at_switches.png"
#: Window drawn around each switch [s]: a little before, most after (the reaching phase).
_WINDOW_S = (-0.002, 0.012)


def write_sliding_figure(
    timeseries: Timeseries,
    mode_names: Sequence[str],
    out_dir: str | Path,
    sample_time: float,
    scenario: str | None = None,
    seed: int | None = None,
) -> Path:
    """Write :data:`SLIDING_FIGURE_FILE`: one column per fault switch, one row per controller.

    Parameters
    ----------
    timeseries : smcimm.sim.timeseries.Timeseries
        :func:`smcimm.sim.simulate.simulate` output.
    mode_names : sequence of str
        Names of the modes, for the titles.
    out_dir : str or Path
        Existing directory.
    sample_time : float
        T [s].
    scenario, seed : optional
        Named in the title.

    Returns
    -------
    Path
    """
    mode = np.asarray(timeseries.mode)
    switches = np.flatnonzero(np.diff(mode)) + 1
    t = np.asarray(timeseries.t)
    rows = [
        (name, label, run_quantities(timeseries, name))
        for name, label in (("smc", "SMC"), ("smc_imm", "SMC-IMM"))
    ]
    columns = max(len(switches), 1)
    fig = Figure(figsize=(3.2 * columns, 5.5), dpi=120)
    # one scale per controller (row), labelled once: the switches compare at a glance, and the inner
    # panels lay out no y tick labels
    axes = fig.subplots(2, columns, squeeze=False, sharex="col", sharey="row")
    before, after = (int(round(w / sample_time)) for w in _WINDOW_S)
    for j, k in enumerate(switches if len(switches) else [0]):
        window = slice(max(k + before, 0), min(k + after, len(t)))
        for i, (_, label, q) in enumerate(rows):
            ax = axes[i][j]
            if q is None:
                ax.text(0.5, 0.5, "law input not recorded", transform=ax.transAxes, ha="center")
                continue
            ax.fill_between(
                t[window],
                -q["psi"][window],
                q["psi"][window],
                color="tab:blue",
                alpha=0.2,
                linewidth=0,
                label="$\\pm\\psi_k$",
            )
            ax.plot(t[window], q["s"][window], color="black", linewidth=0.6, label="$s_k$")
            ax.axvline(t[k], color="tab:red", linewidth=0.8)
            ax.grid(True, alpha=0.3)
            sparse_ticks(ax, bins=(4, 9))  # narrow columns: three time labels
            if j == 0:
                ax.set_ylabel(f"{label}: $s_k$ [m/s²]")
            if i == 0:
                ax.set_title(
                    f"{mode_names[mode[k - 1]]} -> {mode_names[mode[k]]} at {t[k]:g} s"
                    if len(switches)
                    else "no fault switch",
                    fontsize=9,
                    y=1.0,
                )
            if i == 1:
                ax.set_xlabel("Time [s]")
    # in the top left corner of the figure, outside every axes: it hides no data
    axes[0][0].legend(
        fontsize=7, loc="upper left", bbox_to_anchor=(0.0, 1.0), bbox_transform=fig.transFigure, frameon=False
    )
    caption = ", ".join(
        part
        for part in (f"scenario {scenario}" if scenario else "", f"seed {seed}" if seed is not None else "")
        if part
    )
    fig.suptitle(
        "Sliding variable and boundary layer (2.3), (2.10) around the fault switches"
        + (f"\n{caption}" if caption else ""),
        fontsize=10,
    )
    # fixed margins: tight_layout would lay every text out once more to measure it
    fig.subplots_adjust(
        left=0.8 / fig.get_figwidth(),
        right=0.99,
        top=1.0 - 0.75 / fig.get_figheight(),
        bottom=0.5 / fig.get_figheight(),
        wspace=0.3,
        hspace=0.15,
    )
    path = Path(out_dir) / SLIDING_FIGURE_FILE
    return save_png(fig, path)
