"""The figure of the section "Where the 20% error sits" (:mod:`smcimm.report.readings`): position
improvement against mode accuracy, one point per modelling-error reading, the paper's claims shaded."""

from __future__ import annotations

import math
from pathlib import Path

from matplotlib.figure import Figure  # no pyplot: the figure is only written to a file
from matplotlib.patches import Rectangle

from smcimm.figures.canvas import save_figure
from smcimm.figures.options import FigureOptions
from smcimm.study.statistics import IMPROVEMENT_BAND, MODE_ACCURACY_MIN, ErrorReading

__all__ = ["scatter_figure", "scatter_plot"]


def _joined_labels(points: list[tuple[float, float, str]]) -> list[tuple[float, float, str]]:
    """One label per group of points that coincide on the plot (within 1% in x, 0.005 in y), so that
    identical readings (such as B0 in the controllers) do not print over each other."""
    groups: list[list] = []
    for x, y, label in points:
        for group in groups:
            if abs(math.log(x / group[0])) < 0.01 and abs(y - group[1]) < 0.005:
                group[2].append(label)
                break
        else:
            groups.append([x, y, [label]])
    return [(x, y, ", ".join(labels)) for x, y, labels in groups]


def scatter_figure(summary: dict, readings: list[ErrorReading]):
    """Position improvement (log axis) against mode accuracy, one point (mean, 95% CI) per reading,
    the paper's claims as a shaded rectangle (a ``matplotlib.figure.Figure``, not managed by pyplot)."""
    fig = Figure(figsize=(9, 6))
    ax = fig.subplots()
    low, high = IMPROVEMENT_BAND
    ax.add_patch(
        Rectangle(
            (low, MODE_ACCURACY_MIN),
            high - low,
            1.02 - MODE_ACCURACY_MIN,
            color="tab:green",
            alpha=0.25,
            label=f"paper: improvement {low:g}-{high:g}, mode accuracy >= {MODE_ACCURACY_MIN:g}",
        )
    )
    # plant labels above right of their point, controller labels below right
    styles = {"plant": ("o", "tab:blue", (4, 3)), "controller": ("s", "tab:orange", (4, -10))}
    for where, (marker, colour, offset) in styles.items():
        points = []
        for i, reading in enumerate(r for r in readings if r.where == where and r.name in summary):
            s = summary[reading.name]
            (x, xlo, xhi), (y, ylo, yhi) = s["improvement_position"], s["mode_accuracy"]
            combined = len(reading.factors) > 1
            ax.errorbar(
                x,
                y,
                xerr=[[x - xlo], [xhi - x]],
                yerr=[[y - ylo], [yhi - y]],
                fmt="*" if combined else marker,
                color=colour,
                markersize=14 if combined else 6,
                capsize=2,
                label=f"error in the {where}" if i == 0 else None,
            )
            points.append((x, y, reading.label))
        for x, y, label in _joined_labels(points):
            ax.annotate(label, (x, y), textcoords="offset points", xytext=offset, fontsize=7, color=colour)
    ax.axvline(1.0, color="black", linewidth=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("position improvement SMC RMSE / SMC-IMM RMSE (mean, 95% CI) [-]")
    ax.set_ylabel("SMC-IMM mode accuracy (mean, 95% CI) [-]")
    ax.set_ylim(top=1.02)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("Where the 20% modelling error sits (stars: all parameters at once)")
    fig.tight_layout()
    return fig


def scatter_plot(
    summary: dict, readings: list[ErrorReading], path: Path, options: FigureOptions = FigureOptions()
) -> Path:
    """:func:`scatter_figure` saved at ``path`` (its suffix replaced by ``options.fmt``) at ``options.dpi``;
    the path written."""

    fig = scatter_figure(summary, readings)
    fig.set_dpi(options.dpi)
    return save_figure(fig, path, options.fmt)
