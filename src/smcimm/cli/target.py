"""The ``target`` subcommand's arguments and entry point (registered in :mod:`smcimm.cli.main`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from smcimm.io.output_paths import DEFAULT_RESULTS_DIR, check_output_dir
from smcimm.targets.boards import BOARDS
from smcimm.targets.build import TargetError
from smcimm.targets.run import MIN_ACCURACY_STEPS, measure_target, write_target_json

__all__ = ["add_target_arguments", "target"]

_EXIT_BAD_INPUT = 2
HELP = (
    "cross-compile the embedded API and a closed-loop driver, run it on QEMU (Cortex-M4F or -M7), "
    "trace every step, write instructions and cycles (mean, p99, max), sizes, stack and accuracy to "
    "target-BOARD-PRECISION.json"
)


def _step_count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected an integer >= {MIN_ACCURACY_STEPS}, got {text!r}"
        ) from None
    if value < MIN_ACCURACY_STEPS:
        raise argparse.ArgumentTypeError(f"expected an integer >= {MIN_ACCURACY_STEPS}, got {text!r}")
    return value


def add_target_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``python -m smcimm target``."""
    parser.add_argument("board", choices=sorted(BOARDS), help="target (QEMU mps2-an386 or mps2-an500)")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output directory of target-BOARD-PRECISION.json, PRECISION the API built: every board's "
        "and precision's file sits side by side, a run replaces only its own (default: "
        "results/target/BOARD in the checkout's results/ wherever the command runs, like reproduce, "
        "bench and sweep)",
    )
    parser.add_argument(
        "--opt",
        choices=("-O2", "-O3", "-Os"),
        default="-O2",
        help="optimisation flag of the builds (default: -O2)",
    )
    parser.add_argument(
        "--precision",
        choices=("single", "double"),
        default=None,
        help="embedded API to build (default: single on cortex-m4f when generated/ has it, else double)",
    )
    parser.add_argument(
        "--steps",
        type=_step_count,
        default=2400,
        help="closed-loop steps of the accuracy run, every one of them traced for instructions and "
        "cycles (>= 2000)",
    )


def target(args: argparse.Namespace) -> int:
    """Run :func:`smcimm.targets.run.measure_target`, write target-BOARD-PRECISION.json, print a summary."""
    out = check_output_dir(args.out if args.out is not None else DEFAULT_RESULTS_DIR / "target" / args.board)
    try:
        result = measure_target(args.board, opt=args.opt, steps=args.steps, precision=args.precision)
    except TargetError as exc:
        print(f"smcimm target: error: {str(exc).replace(chr(10), ' ')}", file=sys.stderr)
        return _EXIT_BAD_INPUT
    path = write_target_json(result, out)
    counts, err = result["instructions_per_step"], result["max_abs_error_vs_host"]
    cycles = result["cycles_per_step"]
    low, high = result["step_cycles_range"]
    print(
        f"{result['target']} ({result['precision']}, {' '.join(result['compiler_flags'])}), "
        f"{result['traced_steps']} steps traced, worst of each:"
    )
    for kind, label in (("smc_imm_valid", "SMC-IMM valid"), ("smc_imm_held", "SMC-IMM held"), ("smc", "SMC")):
        c = cycles[kind]
        flash = f", flash {c['flash_low']['max']}-{c['flash_high']['max']}" if "flash_low" in c else ""
        print(
            f"  {label}: {counts[kind]} instructions, {c['low']['max']}-{c['high']['max']} cycles "
            f"(mean {c['low']['mean']:.0f}-{c['high']['mean']:.0f}){flash}"
        )
    unmet = [name for name, check in result.get("limits", {}).items() if not check["met"]]
    print(
        f"  valid step {low}-{high} cycles = {result['step_us_range'][0]:.2f}-"
        f"{result['step_us_range'][1]:.2f} us at {result['clock_hz'] / 1e6:g} MHz = "
        f"{result['budget_fraction']:.3f} of T; text {result['text_bytes']} B, stack "
        f"{result['stack_bytes']} B (painted {max(result['stack_bytes_painted'].values())} B); "
        f"vs host: u {err['u']:.3g}, mu {err['mu']:.3g}; limits "
        + (f"exceeded: {', '.join(unmet)}" if unmet else "met")
    )
    print(f"wrote {path}")
    return 0
