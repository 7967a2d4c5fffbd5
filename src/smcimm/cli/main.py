"""Command line: ``python -m smcimm reproduce [--scenario FILE] [--seeds N] [--out DIR] [--backend NAME]
[--no-build] [--format png|pdf|svg] [--dpi N]``.

Subcommands are registered in :data:`SUBCOMMANDS` (name -> (add_arguments, run)); ``bench``, ``sweep``
and ``report`` can be added the same way. Exit status: 0 on success, 2 on bad input (invalid scenario,
parameter or matrices file, unavailable backend), with a one-line message on stderr and nothing
written.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from tqdm import tqdm

from model.errors import ModelInputError
from smcimm.bench.phase_times import PhaseTimes
from smcimm.cli import commands as subcommands
from smcimm.cli import gallery as gallery_cli
from smcimm.cli import pil as pil_cli
from smcimm.cli import soak as soak_cli
from smcimm.cli import target as target_cli
from smcimm.figures.background import BackgroundFigures
from smcimm.interrupt import exit_on_interrupt
from smcimm.io.matrices import MatricesError, plant_states
from smcimm.io.output_paths import DEFAULT_RESULTS_DIR, CommandLineError, check_output_dir, write_outputs
from smcimm.io.provenance import command_line, package_version, provenance
from smcimm.sim.memory_estimate import memory_problem, run_bytes
from smcimm.sim.run_setup import run_setup
from smcimm.sim.scenario import ScenarioError, load_scenario
from smcimm.sim.sensor_faults import fault_free, fault_windows
from smcimm.sim.simulate import (
    BackendUnavailableError,
    controller_setup,
    get_backend,
    simulate,
)
from smcimm.sim.variant_trees import generate_variant, needs_variant
from smcimm.study.metrics import aggregate_metrics, dump_metrics, seed_metrics
from smcimm.study.sliding_audit import format_sliding_summary

if TYPE_CHECKING:
    from smcimm.study.metrics import ImprovementInterval, RunMetrics
    from smcimm.study.timeseries import Timeseries

__all__ = [
    "SUBCOMMANDS",
    "DefaultsHelpFormatter",
    "CommandParser",
    "build_parser",
    "main",
    "format_summary",
    "write_outputs",
    "reproduce",
]

_EXIT_BAD_INPUT = 2


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _add_reproduce_arguments(parser: argparse.ArgumentParser) -> None:
    subcommands.add_scenario_argument(parser)
    parser.add_argument(
        "--seeds",
        type=_positive_int,
        default=20,
        help="number of noise seeds 0..N-1 (default: 20; timeseries.npz and figures are of seed 0)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_RESULTS_DIR,
        metavar="DIR",
        help="output directory (default: %(default)s, the checkout's results/ wherever the "
        "command runs, like bench and sweep)",
    )
    subcommands.add_backend_argument(parser)
    subcommands.add_no_build_argument(parser)
    subcommands.add_precision_argument(parser)
    subcommands.add_figure_arguments(parser)


def _improvement_text(entry: ImprovementInterval) -> str:
    low, high = entry.ci95
    return f"{entry.mean:.3f} [{low:.3f}, {high:.3f}]"


def format_summary(metrics: RunMetrics) -> str:
    """Human-readable table of ``metrics.json``: RMSEs of both controllers, improvement, mode accuracy."""
    smc, smc_imm = metrics.controllers["smc"], metrics.controllers["smc_imm"]
    lines = [
        f"scenario {metrics.scenario}: {metrics.steps} steps, {metrics.seeds} seed(s), "
        f"backend {metrics.backend}",
        f"{'RMSE of e = xd - x':<26}{'SMC':>12}{'SMC-IMM':>12}   improvement SMC/SMC-IMM [95% CI]",
    ]
    for variable in plant_states():
        state = variable.name
        label = f"{state} [{variable.unit}]"
        lines.append(
            f"{label:<26}{smc.rmse[state]:>12.4e}{smc_imm.rmse[state]:>12.4e}   "
            f"{_improvement_text(metrics.improvement[state])}"
        )
    lines.append(f"{'du_rms [rad/s]':<26}{smc.du_rms:>12.4e}{smc_imm.du_rms:>12.4e}")
    lines.append(f"SMC-IMM mode accuracy (argmax mu == true mode): {100 * smc_imm.mode_accuracy:.2f} %")
    first_state = next(iter(metrics.improvement))
    lines.append(f"CI method: {metrics.improvement[first_state].ci_method}")
    lines.extend(_sensor_fault_lines(metrics))
    if metrics.provenance is not None:
        record = metrics.provenance
        lines.append(
            f"model: generated {record['generated_source_hash'][:23]}, parameters "
            f"{record['parameters']['sha256'][:23]}, scenario {record['scenario']['sha256'][:23]}, "
            f"smcimm {record['package_version']}, {record['precision']}"
        )
    return "\n".join(lines)


def _channel_pair(records: tuple, key: str, channel: str) -> str | None:
    """``key``'s value on ``channel`` of each record, "a / b" (None if a record lacks it)."""
    values = [getattr(record, key) if record is not None else None for record in records]
    return None if None in values else " / ".join(f"{value[channel]:.3e}" for value in values)


def _sensor_fault_lines(metrics: RunMetrics) -> list[str]:
    """Per sensor fault (means over seeds): held steps; the faulty channel's RMSE of SMC / SMC-IMM during
    and after it; how often the IMM took it for a plant fault; each against the fault-free run."""
    lines = []
    for fault in metrics.sensor_faults or ():
        channel, smc, imm = fault.channel, fault.smc, fault.smc_imm
        errors = []
        for key in ("rmse_during", "rmse_after"):
            text = _channel_pair((smc, imm), key, channel) or "-"
            clean = _channel_pair((smc.fault_free, imm.fault_free), key, channel)
            errors.append(text + (f" (fault-free {clean})" if clean else ""))
        taken = imm.plant_fault_taken_during
        taken_text = "-" if taken is None else f"{100 * taken:.1f} %"
        if taken is not None and imm.fault_free is not None:
            taken_text += f" (fault-free {100 * imm.fault_free.plant_fault_taken_during:.1f} %)"
        lines.append(
            f"sensor fault {fault.fault} ({fault.steps} steps): held {smc.held_steps:.0f} / "
            f"{imm.held_steps:.0f}; {channel} RMSE SMC / SMC-IMM during {errors[0]}, after {errors[1]}; "
            f"SMC-IMM took it for a plant fault {taken_text}"
        )
    return lines


def _run_seeds(
    scenario, seeds: int, backend, on_first: Callable | None = None
) -> tuple[list[dict], Timeseries]:
    # A controller-side modelling error needs the controller generated for it: an explicit step.
    setup = controller_setup(scenario, generate_variant(scenario) if needs_variant(scenario) else None)
    run = run_setup(scenario, setup)
    per_seed, first, windows = [], None, fault_windows(scenario)
    # with sensor faults, each seed also runs without them: the reference of the faults' metrics
    reference = fault_free(scenario) if windows else None
    with tqdm(range(seeds), desc="seeds", unit="seed", file=sys.stderr) as bar:  # closed before any message
        for seed in bar:
            timeseries = simulate(scenario, seed, backend=backend, setup=setup, run=run)
            clean = simulate(reference, seed, backend=backend, setup=setup, run=run) if reference else None
            names = scenario.matrices.mode_names
            per_seed.append(
                seed_metrics(timeseries, seed, mode_names=names, sensor_faults=windows, fault_free=clean)
            )
            if first is None:
                first = timeseries
                if on_first is not None:
                    on_first(first)
    return per_seed, first


def _check_memory(scenario, seeds: int, backend: str) -> None:
    """One run at a time (two with sensor faults: the seed's fault-free run beside it), and seed 0's
    timeseries kept for the figures while the others run."""
    steps, kept, runs = scenario.time.steps, int(seeds > 1), 1 + bool(scenario.sensor_faults)
    needed = run_bytes(steps, scenario.matrices.n_modes, backend, runs=runs, kept=kept)
    what = f"one {backend} run" if runs == 1 else f"a {backend} run and its fault-free one"
    problem = memory_problem(steps, needed, what + (" and seed 0's timeseries" if kept else ""))
    if problem:
        raise ScenarioError(scenario.path, "time.steps", problem, steps)


#: The figures of ``reproduce`` in two shares, one per drawing process: (figure numbers, sliding figure),
#: of about equal drawing time (the sliding figure, eight panels, costs about three paper figures).
_FIGURE_SHARES = (((4, 5, 6, 7, 9), False), ((3, 8), True))


def _prepare_figures() -> None:
    """The figure process's one-time work before seed 0 is done: matplotlib (never imported by the main
    process) and the first text and PNG."""
    # matplotlib: imported by the figure processes only, never by the main process
    from smcimm.figures import sliding as sliding_figure  # noqa: F401 - imported once, inherited by the shares
    from smcimm.figures.canvas import warm_up

    warm_up()


def _draw_figure_share(directory: Path, share: int, data: tuple) -> None:
    """Share ``share`` of :data:`_FIGURE_SHARES` of ``data`` = (timeseries, mode names, T, scenario name,
    :class:`~smcimm.figures.options.FigureOptions`)."""
    # matplotlib: imported by the figure processes only, never by the main process
    from smcimm.figures.paper import write_figures
    from smcimm.figures.sliding import write_sliding_figure

    timeseries, names, sample_time, scenario, options = data
    numbers, sliding = _FIGURE_SHARES[share]
    style = {"scenario": scenario, "seed": 0, "fmt": options.fmt, "dpi": options.dpi}
    write_figures(timeseries, names, directory, sample_time, progress=False, numbers=numbers, **style)
    if sliding:
        write_sliding_figure(timeseries, names, directory, sample_time, **style)


def reproduce(args: argparse.Namespace) -> int:
    """``reproduce``: run the seeds, print the summary, write metrics.json, timeseries.npz, figures."""
    times = PhaseTimes()
    # seed 0's figures: their process prepares (imports matplotlib) on the second core while this one
    # checks the input, sets up and runs seed 0; it and a second one it forks then draw about equal
    # shares while the other seeds run
    figures = BackgroundFigures(_draw_figure_share, shares=len(_FIGURE_SHARES), prepare=_prepare_figures)
    try:
        # bad input (output path, scenario, horizon), then an unavailable backend (or --no-build and no
        # library of the current sources): each fails before any work, the cheap checks first
        check_output_dir(args.out)
        scenario = load_scenario(args.scenario)
        _check_memory(scenario, args.seeds, args.backend)
        backend = get_backend(args.backend, **subcommands.backend_options(args.backend, args))
        names, sample_time = scenario.matrices.mode_names, scenario.time.sample_time
        options = subcommands.figure_options(args)
        with times.phase("simulation"):
            per_seed, first = _run_seeds(
                scenario,
                args.seeds,
                backend,
                on_first=lambda ts: figures.start((ts, names, sample_time, scenario.name, options)),
            )
        metrics = dataclasses.replace(
            aggregate_metrics(per_seed, scenario.name, scenario.time.steps, args.backend),
            provenance=provenance(
                scenario,
                args.backend,
                getattr(args, "command_line", "python -m smcimm"),
                precision=getattr(args, "precision", "double"),
            ),
        )

        def collect_figures(d):
            with times.phase("figures"):  # the part not hidden behind the other seeds
                figures.collect(d)

        written = write_outputs(
            args.out,
            {
                "metrics.json": lambda d: dump_metrics(metrics, d / "metrics.json"),
                "timeseries.npz": lambda d: first.save(d / "timeseries.npz"),
                "figures": collect_figures,
            },
        )
    finally:
        figures.close()
    print(format_summary(metrics))
    print(format_sliding_summary(metrics.sliding))
    print(f"wrote {len(written)} files to {args.out}")
    times.report()
    return 0


#: name -> (add_arguments(parser), run(args) -> exit status, help).
SUBCOMMANDS: dict[str, tuple[Callable, Callable, str]] = {
    "reproduce": (
        _add_reproduce_arguments,
        reproduce,
        "simulate SMC and SMC-IMM on the paper's scenario; write metrics, timeseries, figures",
    ),
    "build": (
        subcommands.add_build_arguments,
        subcommands.build,
        "compile the controller library of generated/ (checked current) into the build directory",
    ),
    "bench": (
        subcommands.add_bench_arguments,
        subcommands.bench,
        "benchmark: numpy reference, CasADi VM, compiled rollout and plain C, side by side (ratios)",
    ),
    "sweep": (
        subcommands.add_sweep_arguments,
        subcommands.sweep,
        "Monte Carlo sweep of scenario variants on dask (resumable results table)",
    ),
    "report": (
        subcommands.add_report_arguments,
        subcommands.report,
        "write REPRODUCTION.md (claims of the paper vs measurements) from the sweep's results",
    ),
    # bare-metal targets (Cortex-M4F, Cortex-M7 on QEMU): implemented in smcimm.targets
    "target": (target_cli.add_target_arguments, target_cli.target, target_cli.HELP),
    # the firmware soak on QEMU (faults and state corruptions): implemented in smcimm.targets.soak
    "soak": (soak_cli.add_soak_arguments, soak_cli.soak, soak_cli.HELP),
    # processor in the loop (the scenario's run with the firmware step on QEMU): smcimm.targets.pil
    "pil": (pil_cli.add_pil_arguments, pil_cli.pil, pil_cli.HELP),
    # the figure gallery (docs/gallery.md): implemented in smcimm.cli.gallery
    "gallery": (gallery_cli.add_gallery_arguments, gallery_cli.gallery, gallery_cli.HELP),
}


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default: ``(default: X)``, or ``(default: off)`` for a flag,
    unless the help already says what the default is."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "(default" in text or action.default is argparse.SUPPRESS or not action.option_strings:
            return text
        if action.nargs == 0 and isinstance(action.const, bool):  # store_true / store_false
            return f"{text} (default: off)"
        return f"{text} (default: %(default)s)"


class CommandParser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line, ``<prog>: error: <message>``, exit 2."""

    def error(self, message: str):
        self.exit(_EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``smcimm`` argument parser with one sub-parser per :data:`SUBCOMMANDS` entry.

    Every error of every command is one line, ``smcimm <command>: error: <message>`` (``smcimm: error:``
    before a command is known), as ``codegen: error: <message>`` for ``python -m codegen``.
    """
    parser = CommandParser(
        prog="smcimm",
        description="SMC-IMM controller for an EHA (Gadsden et al. reproduction)",
        formatter_class=DefaultsHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"smcimm {package_version()}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (add_arguments, run, help_text) in SUBCOMMANDS.items():
        sub = subparsers.add_parser(
            name, help=help_text, description=help_text, formatter_class=DefaultsHelpFormatter
        )
        add_arguments(sub)
        sub.set_defaults(run=run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m smcimm`` and the ``smcimm`` script.

    Returns
    -------
    int
        Exit status: 0 success, 2 bad input, 130 interrupted (Ctrl-C); one line on stderr.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.command_line = command_line("python -m smcimm", argv)
    return exit_on_interrupt(lambda: _run(args), "smcimm")


def _run(args: argparse.Namespace) -> int:
    try:
        return args.run(args)
    except (ModelInputError, MatricesError, BackendUnavailableError, CommandLineError) as exc:
        message = str(exc).replace("\n", " ")
        print(f"smcimm {args.command}: error: {message}", file=sys.stderr)
        return _EXIT_BAD_INPUT
