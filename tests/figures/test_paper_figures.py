"""Figures 3-9: each renders, with the axes, labels, units, titles and legend entries a reader needs."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest

from smcimm.figures.envelope import envelope, figure_columns
from smcimm.figures.paper import FIGURE_FILES, build_figures, mode_intervals, write_figures

T = 1e-4


def _timeseries(n: int = 3000, r: int = 3, seed: int = 1) -> dict:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * T
    mode = np.minimum((np.arange(n) * (r + 1)) // n, r - 1)  # modes 0, 1, ..., r-1 in turn (0 twice)
    xd = np.column_stack([0.07 + 0.05 * np.sin(t), 0.05 * np.cos(t), -0.05 * np.sin(t)])
    mu = rng.random((n, r))
    return {
        "t": t,
        "mode": mode,
        "xd": xd,
        "smc_x": xd + 1e-3 * rng.standard_normal((n, 3)),
        "smc_imm_x": xd + 2e-4 * rng.standard_normal((n, 3)),
        "smc_imm_mu": mu / mu.sum(axis=1, keepdims=True),
    }


def _names(r: int) -> tuple[str, ...]:
    return ("normal", "friction", "leakage", "extra1", "extra2")[:r]


def _draw(number: int, ts: dict, r: int = 3):
    fig = build_figures(ts, _names(r), T, scenario="test", seed=4)[number]()
    fig.canvas.draw()  # renders: a broken artist fails here
    return fig


def _drawn(ax, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """What a trace of ``y`` over ``t`` must hold on ``ax``: its min/max envelope per pixel column."""
    return envelope(t, y, figure_columns(ax.figure))[1]


def _band_values(ax, t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(drawn, expected): the y values of the per-step band on ``ax`` (its first filled polygon), and
    the per-column minima and maxima of ``y`` it must be made of."""
    drawn = ax.collections[0].get_paths()[0].vertices[:, 1]
    return np.unique(drawn), np.unique(_drawn(ax, t, y))


def _legend_texts(legend) -> list[str]:
    return [text.get_text() for text in legend.get_texts()]


@pytest.mark.parametrize("number", sorted(FIGURE_FILES))
def test_every_title_names_the_scenario_and_seed(number):
    fig = _draw(number, _timeseries())
    titles = [ax.get_title() for ax in fig.axes] + ([fig._suptitle.get_text()] if fig._suptitle else [])
    assert any(f"Figure {number}" in t and "scenario test, seed 4" in t for t in titles), titles
    plt.close(fig)


@pytest.mark.parametrize(
    "number,label",
    [(3, "Desired position [m]"), (4, "Desired velocity [m/s]"), (5, "Desired acceleration [m/s²]")],
)
def test_desired_trajectory_figures(number, label):
    fig = _draw(number, _timeseries())
    (ax,) = fig.axes
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("Time [s]", label)
    assert _legend_texts(ax.get_legend()) == ["desired $x_d$"]
    plt.close(fig)


@pytest.mark.parametrize("r", [3, 5])
def test_mode_probabilities_one_panel_per_mode_with_the_true_mode_shaded(r):
    ts = _timeseries(r=r)
    fig = _draw(6, ts, r)
    assert len(fig.axes) == r
    intervals = mode_intervals(ts["t"], ts["mode"], T)
    for j, ax in enumerate(fig.axes):
        assert _names(r)[j] in ax.get_ylabel()
        assert len(ax.patches) == sum(1 for index, _, _ in intervals if index == j)  # shaded where true
        assert np.array_equal(*_band_values(ax, ts["t"], ts["smc_imm_mu"][:, j]))  # per step: the band
        assert np.array_equal(
            ax.get_lines()[1].get_ydata(), _drawn(ax, ts["t"], (ts["mode"] == j).astype(float))
        )
    assert fig.axes[-1].get_xlabel() == "Time [s]"
    (legend,) = fig.legends
    assert _legend_texts(legend) == [
        "true mode (shaded)",
        "estimated, per step",
        "estimated, 50 ms moving average",
        "true (0 or 1)",
    ]
    assert all((h.get_alpha() or 1.0) >= 0.18 for h in legend.legend_handles)
    assert legend.legend_handles[1].get_alpha() >= 0.5  # the faint per-step trace's entry is legible
    plt.close(fig)


@pytest.mark.parametrize(
    "number,column,unit,scale", [(7, 0, "mm", 1e3), (8, 1, "mm/s", 1e3), (9, 2, "m/s²", 1.0)]
)
def test_error_figures_have_a_panel_per_controller_in_readable_units(number, column, unit, scale):
    ts = _timeseries()
    fig = _draw(number, ts)
    assert len(fig.axes) == 2
    smc, imm = fig.axes
    assert smc.get_shared_y_axes().joined(smc, imm)  # same scale: comparable at a glance
    for ax, prefix, label in ((smc, "smc", "SMC"), (imm, "smc_imm", "SMC-IMM")):
        assert ax.get_ylabel() == f"{label}: $x_d - x$ [{unit}]"  # the panel names its controller
        texts = _legend_texts(ax.get_legend())
        assert texts[0].startswith(f"{label}, per step (RMS ") and texts[0].endswith(f" {unit})")
        assert texts[1] == f"{label}, 50 ms moving average"
        expected = scale * (ts["xd"][:, column] - ts[f"{prefix}_x"][:, column])
        assert np.array_equal(*_band_values(ax, ts["t"], expected))
    assert imm.get_xlabel() == "Time [s]"
    plt.close(fig)


def test_long_traces_are_drawn_decimated_with_their_extremes():
    ts = _timeseries(n=40_000)
    fig = _draw(7, ts)
    band = fig.axes[0].collections[0].get_paths()[0].vertices[:, 1]
    expected = 1e3 * (ts["xd"][:, 0] - ts["smc_x"][:, 0])
    assert len(band) <= 2 * figure_columns(fig) + 3 < len(expected)  # a polygon: both edges, closed
    assert band.max() == expected.max() and band.min() == expected.min()
    plt.close(fig)


def test_write_figures_writes_every_png(tmp_path):
    paths = write_figures(_timeseries(n=500), _names(3), tmp_path, T, progress=False, scenario="test", seed=0)
    assert [p.name for p in paths] == list(FIGURE_FILES.values())
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
    assert not plt.get_fignums()  # every figure closed
