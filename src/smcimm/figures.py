"""PNG figures matching Figures 3-9 of the paper, drawn from one seed's timeseries (matplotlib, Agg).

* Figures 3-5: desired position, velocity, acceleration.
* Figure 6: true and estimated (IMM, (3.7)) normal-mode probability.
* Figures 7-9: position, velocity, acceleration tracking error e = x_d - x (true state) of SMC and
  SMC-IMM on shared axes.

Fault intervals (true mode other than the nominal first one) are shaded and labelled on every figure.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after selecting the backend)
import numpy as np  # noqa: E402

__all__ = ["FIGURE_FILES", "mode_intervals", "write_figures"]

#: Figure number of the paper -> file name.
FIGURE_FILES = {
    3: "fig3_desired_position.png",
    4: "fig4_desired_velocity.png",
    5: "fig5_desired_acceleration.png",
    6: "fig6_normal_mode_probability.png",
    7: "fig7_position_error.png",
    8: "fig8_velocity_error.png",
    9: "fig9_acceleration_error.png",
}
_STATES = (("position", "m"), ("velocity", "m/s"), ("acceleration", "m/s$^2$"))
_SMOOTHING_WINDOW_S = 0.05  # [s] moving average drawn over the per-step mode probability (Figure 6)
_FAULT_COLOURS = ("tab:orange", "tab:purple", "tab:green", "tab:brown", "tab:pink")


def mode_intervals(t: np.ndarray, mode: np.ndarray, sample_time: float) -> list[tuple[int, float, float]]:
    """Runs of constant true mode as (mode index, start s, end s); end = last step's t + T."""
    changes = np.flatnonzero(np.diff(mode)) + 1
    starts = np.concatenate(([0], changes))
    ends = np.concatenate((changes, [len(mode)]))
    return [(int(mode[s]), float(t[s]), float(t[e - 1] + sample_time)) for s, e in zip(starts, ends)]


def _shade_faults(ax, intervals, mode_names: Sequence[str]) -> None:
    """Shade and label every non-nominal interval (label at the top of the axes)."""
    for index, start, end in intervals:
        if index == 0:
            continue
        colour = _FAULT_COLOURS[(index - 1) % len(_FAULT_COLOURS)]
        ax.axvspan(start, end, color=colour, alpha=0.15, linewidth=0)
        ax.text(0.5 * (start + end), 0.98, f"{mode_names[index]} fault", transform=ax.get_xaxis_transform(),
                ha="center", va="top", fontsize=8, color=colour)


def _new_axes(title: str, ylabel: str):
    fig, ax = plt.subplots(figsize=(8, 4), dpi=120)
    ax.set_title(title)
    ax.set_xlabel("Time [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    return fig, ax


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _desired_figures(ts: Mapping[str, np.ndarray], intervals, names, out: Path) -> list[Path]:
    paths = []
    for number, (column, (state, unit)) in zip((3, 4, 5), enumerate(_STATES)):
        fig, ax = _new_axes(f"Figure {number}: desired EHA {state} trajectory",
                            f"Desired {state} [{unit}]")
        ax.plot(ts["t"], ts["xd"][:, column], color="black", linewidth=1.2)
        _shade_faults(ax, intervals, names)
        paths.append(_save(fig, out / FIGURE_FILES[number]))
    return paths


def _moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` samples (shorter windows at the ends)."""
    kernel = np.ones(window)
    return np.convolve(values, kernel, mode="same") / np.convolve(np.ones_like(values), kernel, mode="same")


def _probability_figure(ts: Mapping[str, np.ndarray], intervals, names, out: Path, sample_time: float) -> Path:
    fig, ax = _new_axes(f"Figure 6: true and estimated {names[0]} mode probability",
                        f"{names[0].capitalize()} mode probability [-]")
    estimated = ts["smc_imm_mu"][:, 0]
    window = max(1, int(round(_SMOOTHING_WINDOW_S / sample_time)))
    ax.plot(ts["t"], estimated, color="0.55", linewidth=0.4, alpha=0.3, label="estimated (IMM), per step")
    ax.plot(ts["t"], _moving_average(estimated, window), color="tab:blue", linewidth=1.2,
            label=f"estimated, {1e3 * window * sample_time:g} ms moving average")
    ax.plot(ts["t"], (ts["mode"] == 0).astype(float), color="black", linewidth=1.5, label="true")
    ax.set_ylim(-0.05, 1.15)
    _shade_faults(ax, intervals, names)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=3, fontsize=8, frameon=False)
    return _save(fig, out / FIGURE_FILES[6])


def _error_figures(ts: Mapping[str, np.ndarray], intervals, names, out: Path) -> list[Path]:
    paths = []
    for number, (column, (state, unit)) in zip((7, 8, 9), enumerate(_STATES)):
        fig, ax = _new_axes(f"Figure {number}: {state} tracking error for SMC and SMC-IMM",
                            f"{state.capitalize()} error $x_d - x$ [{unit}]")
        for prefix, label, colour in (("smc", "SMC", "tab:red"), ("smc_imm", "SMC-IMM", "tab:blue")):
            error = ts["xd"][:, column] - ts[f"{prefix}_x"][:, column]
            ax.plot(ts["t"], error, color=colour, linewidth=0.6, alpha=0.8, label=label)
        _shade_faults(ax, intervals, names)
        ax.legend(loc="lower right")
        paths.append(_save(fig, out / FIGURE_FILES[number]))
    return paths


def write_figures(timeseries: Mapping[str, np.ndarray], mode_names: Sequence[str], out_dir: str | Path,
                  sample_time: float, progress: bool = True) -> list[Path]:
    """Write Figures 3-9 as PNGs into ``out_dir`` (:data:`FIGURE_FILES`).

    Parameters
    ----------
    timeseries : mapping
        :func:`smcimm.simulate.simulate` output (keys t, mode, xd, smc_x, smc_imm_x, smc_imm_mu).
    mode_names : sequence of str
        Names of the r modes (index 0 nominal), for the labels.
    out_dir : str or Path
        Existing directory.
    sample_time : float
        T [s], the length of the last step of a fault interval.
    progress : bool
        Show a progress bar on stderr (drawing 80,000-step traces takes seconds).

    Returns
    -------
    list of Path
        The written files, in figure order.
    """
    from tqdm import tqdm

    out = Path(out_dir)
    intervals = mode_intervals(timeseries["t"], timeseries["mode"], sample_time)
    steps = [lambda: _desired_figures(timeseries, intervals, mode_names, out),
             lambda: [_probability_figure(timeseries, intervals, mode_names, out, sample_time)],
             lambda: _error_figures(timeseries, intervals, mode_names, out)]
    paths = []
    for step in tqdm(steps, desc="figures", unit="group", file=sys.stderr, disable=not progress):
        paths += step()
    return paths
