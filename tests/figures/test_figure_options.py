"""``--format png|pdf|svg`` and ``--dpi`` of every command that draws: the parser's checks, the files'
suffixes and headers, and the figures of reproduce and report in each format."""

from __future__ import annotations

import pytest
from matplotlib.figure import Figure

from smcimm.cli.main import build_parser, main
from smcimm.figures.canvas import save_figure
from smcimm.figures.options import DEFAULT_DPI, DPI_RANGE, FORMATS, FigureOptions
from smcimm.figures.paper import FIGURE_FILES, write_figures
from tests.figures.test_paper_figures import T, _names, _timeseries

#: The first bytes of a file of each format (an SVG from matplotlib starts with its XML declaration).
HEADERS = {"png": b"\x89PNG\r\n\x1a\n", "pdf": b"%PDF-", "svg": b"<?xml"}
#: The commands that draw figures.
DRAWING = ("reproduce", "report", "gallery")


def _check_file(path, fmt: str) -> None:
    assert path.suffix == f".{fmt}"
    data = path.read_bytes()
    assert data.startswith(HEADERS[fmt]), data[:20]
    if fmt == "svg":
        assert b"<svg" in data[:2000] and data.rstrip().endswith(b"</svg>")
    if fmt == "pdf":
        assert data.rstrip().endswith(b"%%EOF")


def test_every_command_that_draws_has_format_and_dpi():
    parser = build_parser()
    for command in DRAWING:
        args = parser.parse_args([command, "--format", "svg", "--dpi", "72"])
        assert (args.figure_format, args.dpi) == ("svg", 72)
        defaults = parser.parse_args([command])
        assert (defaults.figure_format, defaults.dpi) == ("png", DEFAULT_DPI)


@pytest.mark.parametrize(
    "option,value,needle",
    [
        ("--format", "jpg", "invalid choice: 'jpg' (choose from 'png', 'pdf', 'svg')"),
        ("--dpi", "0", f"expected dots per inch, an integer from {DPI_RANGE[0]} to {DPI_RANGE[1]}, got '0'"),
        ("--dpi", "ninety", "got 'ninety'"),
    ],
)
@pytest.mark.parametrize("command", DRAWING)
def test_bad_format_or_dpi_is_a_one_line_error_exit_2(command, option, value, needle, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([command, option, value])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"smcimm {command}: error: argument {option}")
    assert needle in err


def test_figure_options_check_their_values():
    assert FigureOptions() == FigureOptions("png", DEFAULT_DPI)
    with pytest.raises(ValueError, match="expected one of png, pdf, svg, got 'eps'"):
        FigureOptions("eps")
    with pytest.raises(ValueError, match="dpi"):
        FigureOptions("png", DPI_RANGE[1] + 1)


@pytest.mark.parametrize("fmt", FORMATS)
def test_save_figure_writes_the_format_under_its_suffix_and_the_same_bytes_twice(tmp_path, fmt):
    def draw():
        fig = Figure(figsize=(3, 2), dpi=50)
        fig.subplots().plot([0, 1], [1, 0], label="a line")
        return fig

    first = save_figure(draw(), tmp_path / "one.png", fmt)
    second = save_figure(draw(), tmp_path / "two.png", fmt)
    assert (first.name, second.name) == (f"one.{fmt}", f"two.{fmt}")
    _check_file(first, fmt)
    assert first.read_bytes() == second.read_bytes()  # no creation date: the same figure, the same file


def test_dpi_sets_a_pngs_pixels(tmp_path):
    sizes = {}  # from the IHDR chunk, which is not compressed: width and height are bytes 16-24
    for dpi in (50, 100):
        fig = Figure(figsize=(3, 2), dpi=dpi)
        fig.subplots()
        data = save_figure(fig, tmp_path / f"d{dpi}.png", "png").read_bytes()
        sizes[dpi] = (int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big"))
    assert sizes == {50: (150, 100), 100: (300, 200)}


@pytest.mark.parametrize("fmt", ["pdf", "svg"])
def test_paper_figures_in_vector_formats(tmp_path, fmt):
    paths = write_figures(
        _timeseries(n=500), _names(3), tmp_path, T, progress=False, scenario="test", fmt=fmt, dpi=60
    )
    assert [p.name for p in paths] == [name.replace(".png", f".{fmt}") for name in FIGURE_FILES.values()]
    for path in paths:
        _check_file(path, fmt)


def test_the_dpi_decimates_the_traces_in_vector_formats_too():
    from smcimm.figures.paper import build_figures

    ts = _timeseries(n=40_000)
    points = {
        dpi: len(build_figures(ts, _names(3), T, "test", dpi=dpi)[7]().axes[0].get_lines()[0].get_xdata())
        for dpi in (60, 120)
    }
    assert points[60] < points[120] < len(ts["t"])


@pytest.mark.parametrize("fmt", FORMATS)
def test_reports_modelling_error_figure_in_every_format(tmp_path, fmt):
    from smcimm.figures.readings import scatter_plot
    from smcimm.study.statistics import ErrorReading

    readings = [
        ErrorReading("L 1.2", "plant", {"L": 1.2}, "c1"),
        ErrorReading("B 0.8", "plant", {"B": 0.8}, "c2"),
    ]
    summary = {
        "L 1.2": {"improvement_position": (3.9, 3.8, 4.0), "mode_accuracy": (0.95, 0.94, 0.96)},
        "B 0.8": {"improvement_position": (2.7, 2.6, 2.8), "mode_accuracy": (0.77, 0.76, 0.78)},
    }
    path = scatter_plot(summary, readings, tmp_path / "modelling_error.png", FigureOptions(fmt, 50))
    _check_file(path, fmt)


@pytest.mark.slow  # a sweep and a report; the formats stay in the quick run through the paper figures
def test_report_writes_its_figure_in_the_format_and_links_it(tmp_path):
    fmt = "svg"  # a vector format the markdown renders
    from smcimm.report.reproduction import write_report
    from smcimm.sweep.runner import load_grid, run_sweep
    from tests.sweep.test_sweep_runner import VARIANTS, _grid

    grid = load_grid(_grid(tmp_path, VARIANTS))
    results = tmp_path / "results.csv"
    run_sweep(grid, results, chunk=4, backend="reference", progress=False)
    out = tmp_path / "REPRODUCTION.md"
    write_report(results, out, cells={v.cell for v in grid.variants}, figures=FigureOptions(fmt, 60))
    figure = tmp_path / "reproduction" / f"sensitivity.{fmt}"
    _check_file(figure, fmt)
    first = figure.read_bytes()
    write_report(results, out, cells={v.cell for v in grid.variants}, figures=FigureOptions(fmt, 60))
    assert figure.read_bytes() == first  # the same report, the same figure file
    assert f"(reproduction/sensitivity.{fmt})" in out.read_text()
    assert not (tmp_path / "reproduction" / "sensitivity.png").exists()


def test_reproduce_writes_every_figure_in_the_format(tmp_path):
    """Through the figure processes of reproduce: every figure under the format's suffix, no PNG."""
    from smcimm.figures.sliding import SLIDING_FIGURE_FILE
    from tests.cli.test_cli_main import _write_scenario

    scenario = _write_scenario(tmp_path / "short.toml")
    out = tmp_path / "results"
    args = ["reproduce", "--scenario", scenario, "--seeds", "1", "--out", str(out), "--backend", "reference"]
    assert main([*args, "--format", "svg", "--dpi", "40"]) == 0
    names = [*FIGURE_FILES.values(), SLIDING_FIGURE_FILE]
    for name in names:
        _check_file(out / name.replace(".png", ".svg"), "svg")
    assert not list(out.glob("*.png"))
