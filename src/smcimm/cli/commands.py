"""Subcommands ``bench``, ``sweep`` and ``report`` of ``python -m smcimm`` (``reproduce`` is in
:mod:`smcimm.cli.main`)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from smcimm.figures.options import DEFAULT_DPI, DPI_RANGE, FORMATS, FigureOptions
from smcimm.io import resources
from smcimm.io.output_paths import DEFAULT_RESULTS_DIR, CommandLineError, check_output_dir, check_output_file
from smcimm.io.provenance import PRECISION, PRECISIONS
from smcimm.report.readings import DEFAULT_ERROR_GRID
from smcimm.report.reproduction import write_report
from smcimm.sim.memory_estimate import memory_problem, run_bytes
from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, ScenarioError
from smcimm.sim.simulate import available_backends, get_backend
from smcimm.sweep.runner import DEFAULT_GRID_FILE, load_grid, read_results, run_sweep

__all__ = [
    "DEFAULT_RESULTS",
    "DEFAULT_REPORT",
    "add_build_arguments",
    "build",
    "add_no_build_argument",
    "add_precision_argument",
    "add_figure_arguments",
    "figure_options",
    "backend_options",
    "add_bench_arguments",
    "bench",
    "add_sweep_arguments",
    "sweep",
    "add_report_arguments",
    "report",
]

_ROOT = resources.output_dir()
DEFAULT_RESULTS = DEFAULT_RESULTS_DIR / "sweep.csv"
#: The report is a document of the checkout (committed), not a result: it lives at its top.
DEFAULT_REPORT = _ROOT / "REPRODUCTION.md"


def _command(args: argparse.Namespace) -> str:
    """The command line of this run (set by :func:`smcimm.cli.main.main`), for the results' provenance."""
    return getattr(args, "command_line", f"python -m smcimm {args.command}")


def add_scenario_argument(parser: argparse.ArgumentParser) -> None:
    """``--scenario FILE`` (reproduce, gallery)."""
    parser.add_argument(
        "--scenario",
        type=Path,
        default=DEFAULT_SCENARIO_FILE,
        help="scenario TOML file (default: model/eha/scenarios/paper.toml of the checkout)",
    )


def add_backend_argument(parser: argparse.ArgumentParser) -> None:
    """``--backend`` (reproduce, gallery): the registered simulation backends."""
    parser.add_argument(
        "--backend",
        choices=available_backends(),
        default="compiled",
        help="simulation backend: the generated C (compiled on first use) or the numpy "
        "reference (default: compiled)",
    )


def add_no_build_argument(parser: argparse.ArgumentParser) -> None:
    """``--no-build`` (reproduce, bench, sweep): never compile the controller library."""
    parser.add_argument(
        "--no-build",
        action="store_true",
        help="never invoke the C compiler for the controller library: use the library of the "
        "current sources in build/, or exit 2 naming the source hash found and the one "
        "expected (default: off, i.e. build it when missing or stale)",
    )


def add_precision_argument(parser: argparse.ArgumentParser) -> None:
    """``--precision`` (reproduce, bench, sweep): the controller's floating-point type."""
    parser.add_argument(
        "--precision",
        choices=PRECISIONS,
        default=PRECISION,
        help="controller arithmetic: double (the generated C), or single (the float32 embedded "
        "API a Cortex-M4F runs, generated/smcimm_embedded_f32.c, around the double plant; "
        "needs --backend compiled)",
    )


def _dpi(text: str) -> int:
    """``--dpi``: an integer in :data:`smcimm.figures.options.DPI_RANGE`."""

    low, high = DPI_RANGE
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not low <= value <= high:
        raise argparse.ArgumentTypeError(
            f"expected dots per inch, an integer from {low} to {high}, got {text!r}"
        )
    return value


def add_figure_arguments(parser: argparse.ArgumentParser) -> None:
    """``--format`` and ``--dpi`` (every command that draws figures: reproduce, report)."""

    parser.add_argument(
        "--format",
        choices=FORMATS,
        default=FORMATS[0],
        dest="figure_format",
        help="file format of the figures: png, or the vector pdf or svg for reports",
    )
    parser.add_argument(
        "--dpi",
        type=_dpi,
        default=DEFAULT_DPI,
        help="resolution of the figures [dots per inch]: a PNG's pixels; in every format the "
        "resolution the long traces are decimated to",
    )


def figure_options(args: argparse.Namespace):
    """The :class:`smcimm.figures.options.FigureOptions` of ``--format`` and ``--dpi``."""

    return FigureOptions(getattr(args, "figure_format", "png"), getattr(args, "dpi", FigureOptions.dpi))


def backend_options(backend: str, args: argparse.Namespace) -> dict:
    """Options of ``smcimm.sim.simulate.get_backend(backend, **options)`` from the command line.

    With ``--scheduler`` (a dask cluster that may span other machines) the library is built portably
    (-O2 without ``smcimm.sim.compiled.toolchain.HOST_FLAGS``): code for this machine's CPU could be illegal
    on a worker's. The numbers are the same either way.
    """
    precision = getattr(args, "precision", "double")
    if backend != "compiled":
        if precision != "double":
            raise CommandLineError(
                f"--precision {precision}: expected --backend compiled (the numpy reference "
                f"is double only), got --backend {backend}"
            )
        return {}
    # CasADi: loaded only by the commands that build or run the compiled backend
    from smcimm.sim.compiled import LibraryPolicy
    from smcimm.sim.compiled.toolchain import CompileSettings

    settings = CompileSettings() if getattr(args, "scheduler", None) else CompileSettings.host()
    options = {"policy": LibraryPolicy(build=not getattr(args, "no_build", False), settings=settings)}
    return options if precision == "double" else {**options, "precision": precision}


def add_build_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``build``."""
    parser.add_argument(
        "--generated",
        type=Path,
        default=None,
        metavar="DIR",
        help="generated tree to compile (default: the installed generated/)",
    )
    parser.add_argument(
        "--portable",
        action="store_true",
        help="-O2 only, without the host-CPU flags (a library for other machines' CPUs)",
    )


def build(args: argparse.Namespace) -> int:
    """Compile the controller library of a current generated tree into the build directory; print its path."""
    # CasADi: loaded only by the commands that build or run the compiled backend
    from smcimm.sim.compiled import CompileError, LibraryError, build_library
    from smcimm.sim.compiled.toolchain import CompileSettings

    settings = CompileSettings() if args.portable else CompileSettings.host()
    try:
        library = build_library(args.generated, settings=settings)
    except (CompileError, LibraryError) as exc:  # no compiler, a failing compile: its message
        print(f"smcimm build: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2
    print(f"built {library}")
    return 0


def add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``bench``."""
    parser.add_argument(
        "--steps",
        type=int,
        default=80_000,
        metavar="N",
        help="closed-loop steps of the compiled and plain-C runs (default: %(default)s)",
    )
    parser.add_argument(
        "--reference-steps",
        type=int,
        default=2_000,
        metavar="N",
        help="steps of the (slow) numpy reference and CasADi VM runs (default: %(default)s)",
    )
    parser.add_argument(
        "--sweep-seeds",
        type=int,
        default=200,
        metavar="N",
        help="seeds of the one-variant sweep timed on 2 workers against its limit "
        "(default: %(default)s; 0 skips it)",
    )
    parser.add_argument(
        "--runs",
        type=int,
        default=1,
        metavar="N",
        help="measure the Monte Carlo rows (one seed, the sweep, the main job) N times and "
        "report their spread (default: %(default)s)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_RESULTS_DIR,
        metavar="DIR",
        help="directory of bench.json (default: %(default)s)",
    )
    add_no_build_argument(parser)
    add_precision_argument(parser)


def bench(args: argparse.Namespace) -> int:
    """Measure reference, CasADi VM, compiled rollout and plain C side by side; print the table."""
    # CasADi: loaded only by the command that runs the benchmark
    from smcimm.bench.runner import run_bench

    if args.steps < 1 or args.reference_steps < 1 or args.runs < 1:
        print(
            "smcimm bench: error: --steps, --reference-steps, --runs: expected positive integers",
            file=sys.stderr,
        )
        return 2
    if args.sweep_seeds < 0:
        print(
            f"smcimm bench: error: --sweep-seeds: expected 0 or a positive integer, got {args.sweep_seeds}",
            file=sys.stderr,
        )
        return 2
    check_output_dir(args.out)
    needed = run_bytes(args.steps) + run_bytes(min(args.steps, args.reference_steps), backend="reference")
    problem = memory_problem(args.steps, needed, "one compiled and one reference run")
    if problem:
        raise CommandLineError(f"--steps {args.steps}: expected {problem}")
    get_backend("compiled", **backend_options("compiled", args))  # library of the current sources, or exit 2
    if args.precision == "single":  # the double library too: the single row is compared with it
        get_backend(
            "compiled",
            **backend_options("compiled", argparse.Namespace(**{**vars(args), "precision": "double"})),
        )
    result = run_bench(
        args.steps,
        args.out,
        reference_steps=args.reference_steps,
        vm_steps=args.reference_steps,
        command=_command(args),
        precision=args.precision,
        sweep_seeds=args.sweep_seeds,
        runs=args.runs,
    )
    print(result["table"])
    print(
        f"max |u| difference: compiled rollout vs plain C {result['check']:.3g}, host vs portable flags "
        f"{result['check_portable']:.3g}"
    )
    print(f"wrote {args.out / 'bench.json'}")
    return 0


def add_sweep_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``sweep``."""
    parser.add_argument(
        "--grid",
        type=Path,
        default=DEFAULT_GRID_FILE,
        metavar="FILE",
        help="grid of scenario variants (default: %(default)s)",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        default=None,
        metavar="N",
        help="Monte Carlo seeds 0..N-1 per variant (default: the grid's `seeds`)",
    )
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="address of an existing dask scheduler (default: a LocalCluster on this machine)",
    )
    parser.add_argument("--workers", type=int, default=2, metavar="N", help="LocalCluster worker processes")
    parser.add_argument(
        "--chunk",
        type=int,
        default=None,
        metavar="N",
        help="seeds per dask task (default: about 1 s of work per task, >= 2 tasks per worker)",
    )
    parser.add_argument(
        "--results",
        type=Path,
        default=DEFAULT_RESULTS,
        metavar="FILE",
        help="CSV results table, appended to and resumed from (default: %(default)s)",
    )
    parser.add_argument(
        "--backend",
        default="compiled",
        choices=("compiled", "reference"),
        help="simulation backend (default: %(default)s)",
    )
    parser.add_argument(
        "--variants",
        default=None,
        metavar="NAMES",
        help="comma-separated subset of the grid's variant names (default: every variant)",
    )
    add_no_build_argument(parser)
    add_precision_argument(parser)


def sweep(args: argparse.Namespace) -> int:
    """Run the grid's missing cells, append them to the results table, print the wall time."""
    if args.seeds is not None and args.seeds < 1:
        print(f"smcimm sweep: error: --seeds: expected a positive integer, got {args.seeds}", file=sys.stderr)
        return 2
    if args.chunk is not None and args.chunk < 1:
        print(f"smcimm sweep: error: --chunk: expected a positive integer, got {args.chunk}", file=sys.stderr)
        return 2
    check_output_file(args.results, "--results")
    _check_results_precision(args.results, args.precision)
    grid = load_grid(args.grid)
    if args.variants:
        wanted = args.variants.split(",")
        unknown = sorted(set(wanted) - {v.name for v in grid.variants})
        if unknown:
            print(
                f"smcimm sweep: error: {args.grid}: key 'variant.name': expected one of the grid's "
                f"variants, got {unknown}",
                file=sys.stderr,
            )
            return 2
        grid = type(grid)(
            **{**grid.__dict__, "variants": tuple(v for v in grid.variants if v.name in wanted)}
        )
    _check_sweep_memory(grid, args.workers if args.scheduler is None else 1, args.backend)
    start = time.perf_counter()
    appended = run_sweep(
        grid,
        args.results,
        seeds=args.seeds,
        scheduler=args.scheduler,
        workers=args.workers,
        chunk=args.chunk,
        backend=args.backend,
        backend_options=backend_options(args.backend, args),
        command=_command(args),
    )
    elapsed = time.perf_counter() - start
    print(
        f"sweep {grid.name}: {appended} runs appended to {args.results} in {elapsed:.1f} s wall "
        f"({len(grid.variants)} variants x {args.seeds or grid.seeds} seeds, backend {args.backend}, "
        f"precision {args.precision})"
    )
    return 0


def _check_results_precision(results: Path, precision: str) -> None:
    """A results table holds one precision: resuming one precision's table with the other would take the
    other's rows as done (rows written before the column existed are double)."""
    found = sorted({row.get("precision") or "double" for row in read_results(results)} - {precision})
    if found:
        raise CommandLineError(
            f"{results}: column 'precision': expected {precision} rows only (--precision "
            f"{precision}), the table holds {', '.join(found)} rows; pass another --results"
        )


def _check_sweep_memory(grid, workers: int, backend: str) -> None:
    """``workers`` runs at once on this machine, of the grid's longest horizon."""
    base = grid.base_data.get("time", {}).get("steps", 0)
    steps = max([base, *(v.overrides.get("time.steps", base) for v in grid.variants)])
    problem = memory_problem(
        steps, run_bytes(steps, backend=backend, runs=workers), f"{workers} worker(s) x one {backend} run"
    )
    if problem:
        raise ScenarioError(grid.base_path, "time.steps", problem, steps)


def add_report_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``report``."""
    parser.add_argument(
        "--results",
        type=Path,
        default=DEFAULT_RESULTS,
        metavar="FILE",
        help="CSV results table written by `sweep` (default: %(default)s)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_REPORT,
        metavar="FILE",
        help="report to write (default: %(default)s); its figure goes to reproduction/ beside it",
    )
    parser.add_argument(
        "--grid",
        type=Path,
        default=DEFAULT_GRID_FILE,
        metavar="FILE",
        help="grid whose missing cells are run first (default: %(default)s)",
    )
    parser.add_argument(
        "--seeds",
        type=int,
        default=None,
        metavar="N",
        help="seeds per variant for those runs (default: the grid's `seeds`, 100)",
    )
    parser.add_argument(
        "--error-grid",
        type=Path,
        default=DEFAULT_ERROR_GRID,
        metavar="FILE",
        help="grid of the modelling-error placements, its section 'Where the "
        "20%% error sits'; its missing cells are run too (default: %(default)s)",
    )
    parser.add_argument(
        "--no-sweep",
        action="store_true",
        help="do not run missing cells; report only what the results table holds",
    )
    add_figure_arguments(parser)


def report(args: argparse.Namespace) -> int:
    """Run the missing cells of the grid and of the modelling-error grid (resumable, so a complete table
    costs nothing), then write REPRODUCTION.md from the results table."""
    check_output_file(args.out, "--out")
    if not args.no_sweep:
        check_output_file(args.results, "--results")
    grid, error_grid = load_grid(args.grid), load_grid(args.error_grid)
    if not args.no_sweep:
        appended = sum(
            run_sweep(g, args.results, seeds=args.seeds, command=_command(args)) for g in (grid, error_grid)
        )
        print(f"sweep: {appended} missing runs appended to {args.results}")
    if not args.results.exists():
        print(
            f"smcimm report: error: {args.results}: expected a results table; run `python -m smcimm sweep`",
            file=sys.stderr,
        )
        return 2
    written = write_report(
        args.results,
        args.out,
        cells={v.cell for v in grid.variants},
        command=_command(args),
        error_grid=error_grid,
        figures=figure_options(args),
    )
    print(f"wrote {written}")
    return 0
