"""Figures 3-9 and the sliding figure: each renders with the axes, labels, units, titles and statistics a
reader needs; every legend entry names an artist drawn, and no artist drawn is hidden by the others."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.lines import Line2D

from smcimm.figures.captions import CAPTIONS
from smcimm.figures.envelope import envelope, figure_columns, moving_average, windowed_max, windowed_rms
from smcimm.figures.paper import (
    ERROR_PANELS,
    FIGURE_FILES,
    build_figures,
    interval_rms_ratios,
    mode_intervals,
    write_figures,
)
from smcimm.figures.sliding import sliding_figure
from smcimm.study.timeseries import TIMESERIES_KEYS, Timeseries
from tests.cli.test_cli_main import _write_scenario

T = 1e-4


def _timeseries(n: int = 3000, r: int = 3, seed: int = 1) -> Timeseries:
    """A run with what the figures draw (the other fields empty)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * T
    mode = np.minimum((np.arange(n) * (r + 1)) // n, r - 1)  # modes 0, 1, ..., r-1 in turn (the last twice)
    xd = np.column_stack([0.07 + 0.05 * np.sin(t), 0.05 * np.cos(t), -0.05 * np.sin(t)])
    mu = rng.random((n, r))
    drawn = {
        "t": t,
        "mode": mode,
        "xd": xd,
        "smc_x": xd + 1e-3 * rng.standard_normal((n, 3)),
        "smc_imm_x": xd + 2e-4 * rng.standard_normal((n, 3)),
        "smc_imm_mu": mu / mu.sum(axis=1, keepdims=True),
    }
    return Timeseries(**{key: drawn.get(key, np.empty(0)) for key in TIMESERIES_KEYS})


def _names(r: int) -> tuple[str, ...]:
    return ("normal", "friction", "leakage", "extra1", "extra2")[:r]


def _draw(number: int, ts: dict, r: int = 3):
    fig = build_figures(ts, _names(r), T, scenario="test", seed=4)[number]()
    FigureCanvasAgg(fig).draw()  # renders: a broken artist fails here
    return fig


def _drawn(ax, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """What a trace of ``y`` over ``t`` must hold on ``ax``: its min/max envelope per pixel column."""
    return envelope(t, y, figure_columns(ax.figure))[1]


def _legend_texts(fig) -> list[str]:
    (legend,) = fig.legends  # one legend, below the axes
    return [text.get_text() for text in legend.get_texts()]


def _pixels(fig) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba()).copy()


def _colour(artist) -> tuple:
    """RGB of a line, else of a filled artist's face, else of its edge."""
    if isinstance(artist, Line2D):
        return tuple(np.round(to_rgba(artist.get_color())[:3], 6))
    face = np.atleast_2d(artist.get_facecolor())
    colour = face[0] if face.size and face[0][3] > 0 else np.atleast_2d(artist.get_edgecolor())[0]
    return tuple(np.round(colour[:3], 6))


def _check_legend_and_artists(fig) -> None:
    """Every legend entry (of the figure or an axes) names exactly one visible artist or container of the
    axes, of the swatch's colour; and every data artist of the axes (line, collection, patch, text)
    changes the rendered image: none is hidden by the others."""
    FigureCanvasAgg(fig)
    artists = [
        artist
        for ax in fig.axes
        for artist in (*ax.lines, *ax.collections, *ax.patches, *ax.texts)
        if artist.get_visible()
    ]
    containers = [c for ax in fig.axes for c in ax.containers]
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend() is not None)]
    assert legends
    for legend in legends:
        for text, handle in zip(legend.get_texts(), legend.legend_handles):
            named = [a for a in (*artists, *containers) if a.get_label() == text.get_text()]
            assert len(named) == 1, text.get_text()
            drawn = named[0].lines[0] if named[0] in containers else named[0]
            assert drawn.get_visible() and (drawn.get_alpha() is None or drawn.get_alpha() > 0.1)
            assert _colour(drawn) == _colour(handle), text.get_text()
    everything = _pixels(fig)
    for artist in artists:
        artist.set_visible(False)
        without = _pixels(fig)
        artist.set_visible(True)
        assert not np.array_equal(without, everything), f"hidden: {artist!r} {artist.get_label()!r}"


def test_modelling_error_figure_legend_and_artists():
    from smcimm.figures.readings import scatter_figure
    from smcimm.study.statistics import ErrorReading

    readings = [
        ErrorReading("a", "plant", {"M": 0.8}, "c1"),
        ErrorReading("b", "controller", {"B": 1.2}, "c2"),
        ErrorReading("c", "plant", {"M": 0.8, "B": 1.2}, "c3"),
    ]
    summary = {
        "a": {"improvement_position": (2.0, 1.9, 2.1), "mode_accuracy": (0.5, 0.49, 0.51)},
        "b": {"improvement_position": (4.0, 3.9, 4.1), "mode_accuracy": (0.95, 0.94, 0.96)},
        "c": {"improvement_position": (1.5, 1.4, 1.6), "mode_accuracy": (0.4, 0.39, 0.41)},
    }
    fig = scatter_figure(summary, readings)
    fig.set_dpi(60)
    _check_legend_and_artists(fig)


@pytest.mark.parametrize("number", sorted(FIGURE_FILES))
def test_every_title_is_the_caption_and_names_the_scenario_and_seed(number):
    fig = _draw(number, _timeseries())
    titles = [ax.get_title() for ax in fig.axes] + ([fig._suptitle.get_text()] if fig._suptitle else [])
    assert f"{CAPTIONS[number].title}\nscenario test, seed 4" in titles, titles
    assert FIGURE_FILES[number] == f"{CAPTIONS[number].stem}.png"
    plt.close(fig)


@pytest.mark.parametrize("number", sorted(FIGURE_FILES))
def test_legend_entries_are_artists_drawn_and_no_artist_is_hidden(number):
    fig = _draw(number, _timeseries())
    _check_legend_and_artists(fig)


def test_a_legend_swatch_of_a_hidden_artist_fails_the_check():
    """The check catches the defect it is for: a red trace drawn under a black one, both in the legend."""
    from matplotlib.figure import Figure

    fig = Figure()
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], color="tab:red", linewidth=1.0, label="per step")
    ax.plot([0, 1], [0, 1], color="black", linewidth=3.0, label="average")
    fig.legend()
    with pytest.raises(AssertionError, match="hidden"):
        _check_legend_and_artists(fig)


@pytest.mark.parametrize(
    "number,label",
    [(3, "Desired position [m]"), (4, "Desired velocity [m/s]"), (5, "Desired acceleration [m/s²]")],
)
def test_desired_trajectory_figures_leave_a_strip_for_the_fault_labels(number, label):
    ts = _timeseries()
    fig = _draw(number, ts)
    (ax,) = fig.axes
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("Time [s]", label)
    assert _legend_texts(fig) == ["desired $x_d$"]
    low, high = ax.get_ylim()
    top_of_data = ts["xd"][:, number - 3].max()
    renderer = fig.canvas.get_renderer()
    for text in ax.texts:  # the fault labels: above every sample of the trace
        box = text.get_window_extent(renderer).transformed(ax.transData.inverted())
        assert box.y0 > top_of_data, text.get_text()
    plt.close(fig)


@pytest.mark.parametrize("r", [3, 5])
def test_mode_probabilities_are_the_windowed_mean_with_no_per_step_band(r):
    ts = _timeseries(r=r)
    fig = _draw(6, ts, r)
    assert len(fig.axes) == r + 1  # a panel per mode, and the misclassified fraction
    intervals = mode_intervals(ts["t"], ts["mode"], T)
    window = int(round(0.05 / T))
    for j, ax in enumerate(fig.axes[:r]):
        assert _names(r)[j] in ax.get_ylabel()
        assert len(ax.patches) == sum(1 for index, _, _ in intervals if index == j)  # shaded where true
        assert not ax.collections  # no band from 0 to 1 of the per-step estimate
        true, estimated = ax.get_lines()
        assert np.array_equal(true.get_ydata(), _drawn(ax, ts["t"], (ts["mode"] == j).astype(float)))
        expected = moving_average(ts["smc_imm_mu"][:, j], window)
        assert np.array_equal(estimated.get_ydata(), _drawn(ax, ts["t"], expected))
    wrong = (ts["smc_imm_mu"].argmax(axis=1) != ts["mode"]).astype(float)
    (line,) = fig.axes[-1].get_lines()
    assert np.array_equal(line.get_ydata(), _drawn(fig.axes[-1], ts["t"], moving_average(wrong, window)))
    assert fig.axes[-1].get_xlabel() == "Time [s]"
    texts = _legend_texts(fig)
    assert texts[:3] == ["true mode (shaded)", "true μ (0 or 1)", "estimated μ (3.7), mean over 50 ms"]
    assert texts[3].startswith("misclassified") and f"{100 * wrong.mean():.1f} %" in texts[3]
    plt.close(fig)


@pytest.mark.parametrize(
    "number,column,unit,scale", [(7, 0, "mm", 1e3), (8, 1, "mm/s", 1e3), (9, 2, "m/s²", 1.0)]
)
def test_error_figures_overlay_the_controllers_with_the_statistic_that_shows_the_difference(
    number, column, unit, scale
):
    ts = _timeseries()
    fig = _draw(number, ts)
    panels = ERROR_PANELS[("m", "m/s", "m/s^2")[column]]  # keyed by the plant's SI unit of the state
    assert len(fig.axes) == len(panels)
    errors = {p: scale * (ts["xd"][:, column] - ts[f"{p}_x"][:, column]) for p in ("smc", "smc_imm")}
    statistics = {
        "error": lambda e: e,
        "average": lambda e: moving_average(e, int(round(0.05 / T))),
        "rms": lambda e: windowed_rms(e, int(round(0.1 / T))),
    }
    for ax, panel in zip(fig.axes, panels):
        assert f"[{unit}]" in ax.get_ylabel() or panel == "ratio"
        if panel == "ratio":
            ratios = interval_rms_ratios(errors["smc"], errors["smc_imm"], ts["mode"])
            (stairs,) = [c for c in ax.patches if c.get_label().startswith("RMS ratio SMC")]
            assert np.allclose(stairs.get_data().values, ratios)
            assert sorted(float(t.get_text()) for t in ax.texts) == sorted(float(f"{x:.3g}") for x in ratios)
            continue
        smc, imm = ax.get_lines()[:2]  # both controllers on one axes, one scale
        for line, prefix in ((smc, "smc"), (imm, "smc_imm")):
            assert np.array_equal(line.get_ydata(), _drawn(ax, ts["t"], statistics[panel](errors[prefix])))
    texts = _legend_texts(fig)
    assert texts[0].startswith("SMC (RMS of $e$ over the run ") and texts[0].endswith(f" {unit})")
    assert texts[1].startswith("SMC-IMM (RMS of $e$ over the run ")
    assert fig.axes[-1].get_xlabel() == "Time [s]"
    plt.close(fig)


def test_acceleration_error_is_drawn_as_its_windowed_rms_not_the_noise_band():
    """The acceleration error is zero-mean noise: its mean says nothing, its RMS is the reading."""
    assert ERROR_PANELS["m/s^2"] == ("rms", "ratio")


def test_long_traces_are_drawn_decimated_with_their_extremes():
    ts = _timeseries(n=40_000)
    fig = _draw(7, ts)
    line = fig.axes[0].get_lines()[0]
    expected = 1e3 * (ts["xd"][:, 0] - ts["smc_x"][:, 0])
    assert len(line.get_ydata()) <= 2 * figure_columns(fig) < len(expected)
    assert line.get_ydata().max() == expected.max() and line.get_ydata().min() == expected.min()
    plt.close(fig)


@pytest.mark.parametrize("window", [1, 2, 5, 50])
def test_windowed_statistics_are_the_centred_window_of_numpy(window):
    values = np.random.default_rng(3).standard_normal(200)
    half = (window - 1) // 2
    low = [max(i - (window - 1 - half), 0) for i in range(200)]
    high = [min(i + half + 1, 200) for i in range(200)]
    assert np.allclose(moving_average(values, window), [values[a:b].mean() for a, b in zip(low, high)])
    rms = [np.sqrt(np.mean(values[a:b] ** 2)) for a, b in zip(low, high)]
    assert np.allclose(windowed_rms(values, window), rms)
    assert np.array_equal(windowed_max(values, window), [values[a:b].max() for a, b in zip(low, high)])


def test_write_figures_writes_every_file(tmp_path):
    paths = write_figures(_timeseries(n=500), _names(3), tmp_path, T, progress=False, scenario="test", seed=0)
    assert [p.name for p in paths] == list(FIGURE_FILES.values())
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
    assert not plt.get_fignums()  # every figure closed


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """The timeseries of a short run of the paper scenario (every mode in turn), with the law's inputs."""
    from smcimm.sim.scenario import load_scenario
    from smcimm.sim.simulate import simulate

    scenario = load_scenario(_write_scenario(tmp_path_factory.mktemp("figures") / "short.toml"))
    return scenario, simulate(scenario, 0, backend="reference")


def test_sliding_figure_zooms_on_every_switch_on_the_layers_scale(short_run):
    scenario, ts = short_run
    names, T_s = scenario.matrices.mode_names, scenario.time.sample_time
    fig = sliding_figure(ts, names, T_s, scenario="short", seed=0)
    FigureCanvasAgg(fig).draw()
    switches = np.flatnonzero(np.diff(ts["mode"])) + 1
    assert len(fig.axes) == 2 * len(switches)
    assert fig._suptitle.get_text().startswith(CAPTIONS["sliding"].title)
    top = fig.axes[: len(switches)]
    for ax, k in zip(top, switches):
        assert ax.get_title().endswith(f"at {ts['t'][k]:g} s")
        low, high = ax.get_xlim()
        assert low < ts["t"][k] < high and high - low < 0.5  # zoomed on the switch
        assert any(np.allclose(line.get_ydata(), 1.0) for line in ax.get_lines())  # the layer's edge
    assert _legend_texts(fig) == ["SMC", "SMC-IMM", "layer edge $|s_k| = \\psi_k$ (2.10)", "fault switch"]
    _check_legend_and_artists(fig)
