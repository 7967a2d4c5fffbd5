"""The ``pil`` subcommand's arguments and entry point (registered in :mod:`smcimm.cli.main`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from smcimm.cli import commands as subcommands
from smcimm.io.output_paths import DEFAULT_RESULTS_DIR, check_output_dir
from smcimm.sim.scenario import load_scenario
from smcimm.targets.boards import BOARDS
from smcimm.targets.build import TargetError
from smcimm.targets.pil import DEFAULT_BLOCK, HOST_EXP, run_pil, write_pil_outputs

__all__ = ["add_pil_arguments", "pil", "HELP"]

_EXIT_BAD_INPUT = 2
HELP = (
    "processor in the loop: the scenario's run with the firmware step on QEMU (Cortex-M4F or -M7), "
    "compared bit for bit with the host backend; metrics.json with a pil block, per-step instructions"
)


def _counted(low: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}")
        return value

    return parse


def add_pil_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``python -m smcimm pil``."""
    parser.add_argument("board", choices=sorted(BOARDS), help="target (QEMU mps2-an386 or mps2-an500)")
    subcommands.add_scenario_argument(parser)
    parser.add_argument(
        "--steps",
        type=_counted(1),
        default=None,
        help="run the first N steps of the scenario (default: its whole horizon, 80,000 for the paper's)",
    )
    parser.add_argument("--seed", type=_counted(0), default=0, help="noise seed of the run")
    parser.add_argument(
        "--precision",
        choices=("single", "double"),
        default=None,
        help="embedded API to build (default: the board's: single on cortex-m4f, double on cortex-m7)",
    )
    parser.add_argument(
        "--exp",
        choices=("own", "libm"),
        default=None,
        help="the firmware's exp: the file's own (smcimm_exp) or the C library's (-DSMCIMM_LIBM_EXP) "
        f"(default: the host backend's: {', '.join(f'{k} {v}' for k, v in HOST_EXP.items())})",
    )
    parser.add_argument(
        "--opt", choices=("-O2", "-O3", "-Os"), default="-O2", help="optimisation flag of the target build"
    )
    parser.add_argument(
        "--block",
        type=_counted(1),
        default=DEFAULT_BLOCK,
        help="steps per semihosting exchange (1: every step reads its inputs and writes its outputs)",
    )
    parser.add_argument("--no-count", action="store_true", help="do not count instructions (no QEMU plugin)")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output directory of metrics.json, instructions.npz and pil.elf (default: "
        "results/pil/BOARD-PRECISION "
        "in the checkout's results/ wherever the command runs)",
    )


def pil(args: argparse.Namespace) -> int:
    """Run :func:`smcimm.targets.pil.run_pil`, write metrics.json and instructions.npz, print a summary."""
    board = BOARDS[args.board]
    precision = args.precision or board.precision
    out = check_output_dir(
        args.out if args.out is not None else DEFAULT_RESULTS_DIR / "pil" / f"{args.board}-{precision}"
    )
    scenario = load_scenario(args.scenario)
    if args.steps is not None and args.steps > scenario.time.steps:
        print(
            f"smcimm pil: error: --steps {args.steps}: expected at most the scenario's "
            f"{scenario.time.steps} (time.steps of {args.scenario})",
            file=sys.stderr,
        )
        return _EXIT_BAD_INPUT
    try:
        result = run_pil(
            args.board,
            scenario,
            steps=args.steps,
            seed=args.seed,
            precision=precision,
            opt=args.opt,
            block=args.block,
            count=not args.no_count,
            exp=args.exp,
            command=getattr(args, "command_line", "python -m smcimm pil"),
        )
    except TargetError as exc:
        print(f"smcimm pil: error: {str(exc).replace(chr(10), ' ')}", file=sys.stderr)
        return _EXIT_BAD_INPUT
    written = write_pil_outputs(result, out)
    p = result.metrics["pil"]
    differing = ", ".join(f"{key} {value:.3g}" for key, value in p["max_abs_difference"].items() if value)
    verdict = (
        "bit-identical to the host backend"
        if p["bit_identical"]
        else f"differs from the host backend from step {p['first_differing_step']} (max |difference|: "
        f"{differing or 'only in the sign of a zero'})"
    )
    print(
        f"{p['board']} ({p['precision']}, exp {'libm' if 'LIBM' in p['exp'] else 'own'}): {p['steps']} steps "
        f"on {p['qemu_version']}, {verdict}; same C on the host: "
        f"{'bit-identical' if p['host_build_bit_identical'] else 'differs'}"
    )
    counts = p["instructions_per_step"]
    if counts is not None:
        valid = counts.get("smc_imm_valid")
        if valid is not None:
            print(
                f"SMC-IMM valid step: mean {valid['mean']:.1f}, p99 {valid['p99']:.0f}, max {valid['max']} "
                f"instructions over {valid['steps']} steps; SMC max {counts['smc']['max']}; "
                f"{p['distinct_paths']} distinct paths"
            )
        cycles = (p.get("cycles_per_step") or {}).get("smc_imm_valid")
        if cycles is not None:
            low, high = p["step_cycles_range"]
            limits = "; ".join(
                f"{name} <= {limit['limit']:g}: {'met' if limit['met'] else 'NOT met'}"
                for name, limit in p["limits"].items()
            )
            print(
                f"SMC-IMM valid step cycles: mean {cycles['low']['mean']:.0f}-{cycles['high']['mean']:.0f}, "
                f"p99 {cycles['low']['p99']:.0f}-{cycles['high']['p99']:.0f}, max {low}-{high} "
                f"({p['step_us_range'][0]:.2f}-{p['step_us_range'][1]:.2f} us at "
                f"{p['clock_hz'] / 1e6:g} MHz, {p['budget_fraction']:.3f} T)"
                + (f"; {limits}" if limits else "")
            )
    else:
        print(f"instructions not counted: {p['instruction_counting']}")
    print(f"wall time {p['wall_time_s']['total']:.1f} s (QEMU {p['wall_time_s']['qemu']:.1f} s)")
    print(f"wrote {', '.join(str(path) for path in written)}")
    return 0
