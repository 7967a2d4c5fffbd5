"""The ``soak`` subcommand's arguments and entry point (registered in :mod:`smcimm.cli.main`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from smcimm.io.output_paths import DEFAULT_RESULTS_DIR, check_output_dir
from smcimm.targets.boards import BOARDS
from smcimm.targets.build import TargetError
from smcimm.targets.soak import DEFAULT_WATCHDOG_STEPS, MAX_STEPS, MIN_STEPS, run_soak, write_soak_json

__all__ = ["add_soak_arguments", "soak"]

_EXIT_BAD_INPUT = 2
HELP = (
    "soak the firmware step on QEMU: a long closed loop under random sensor faults and state "
    "corruptions, u and the painted stack checked on every step; write soak.json"
)


def _integer_in(low: int, high: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected an integer in [{low}, {high}], got {text!r}")
        return value

    return parse


def add_soak_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``python -m smcimm soak``."""
    parser.add_argument("board", choices=sorted(BOARDS), help="target (QEMU mps2-an386 or mps2-an500)")
    parser.add_argument(
        "--steps",
        type=_integer_in(MIN_STEPS, MAX_STEPS),
        default=1_000_000,
        help=f"closed-loop steps, {MIN_STEPS} to {MAX_STEPS} (one QEMU run, within its 600 s limit)",
    )
    parser.add_argument(
        "--seed",
        type=_integer_in(0, 2**32 - 1),
        default=1,
        help="seed of the driver's generator (faults, corruptions, noise, plant modes): same seed, same run",
    )
    parser.add_argument(
        "--watchdog-steps",
        type=_integer_in(0, MAX_STEPS),
        default=DEFAULT_WATCHDOG_STEPS,
        help="steps of a non-finite IMM estimate after which the driver re-initialises the IMM state, "
        "as an application's watchdog would (0: never)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output directory of soak.json (default: results/soak/BOARD in the checkout's results/)",
    )
    parser.add_argument(
        "--opt", choices=("-O2", "-O3", "-Os"), default="-O2", help="optimisation flag of the builds"
    )
    parser.add_argument(
        "--precision",
        choices=("single", "double"),
        default=None,
        help="embedded API to build (default: single on cortex-m4f when generated/ has it, else double)",
    )


def soak(args: argparse.Namespace) -> int:
    """Run :func:`smcimm.targets.soak.run_soak`, write soak.json and print a summary. Exit 0 when the
    soak passed (u finite, stack within its bound), 1 when it ran and failed, 2 on bad input or a
    missing toolchain."""
    out = check_output_dir(args.out if args.out is not None else DEFAULT_RESULTS_DIR / "soak" / args.board)
    try:
        result = run_soak(
            args.board,
            args.steps,
            args.seed,
            opt=args.opt,
            precision=args.precision,
            watchdog_steps=args.watchdog_steps,
        )
    except TargetError as exc:
        print(f"smcimm soak: error: {str(exc).replace(chr(10), ' ')}", file=sys.stderr)
        return _EXIT_BAD_INPUT
    path = write_soak_json(result, out)
    v, est, st = result["violations"], result["estimate"], result["stack"]
    faults = sum(f["episodes"] for f in result["faults_injected"].values())
    print(
        f"{result['target']} ({result['precision']}): {result['steps']} steps, seed {result['seed']}, "
        f"{faults} sensor faults, {sum(result['corruptions_injected'].values())} corruptions, "
        f"{result['qemu_seconds']:.1f} s on QEMU; non-finite u: SMC-IMM {v['u_imm_nonfinite']}, SMC "
        f"{v['u_smc_nonfinite']}; |u| > u_max: {v['u_imm_over_u_max']}, {v['u_smc_over_u_max']}; "
        f"non-finite estimate {est['bank_nonfinite_steps']} steps "
        f"({100 * est['bank_nonfinite_fraction']:.2f} %, "
        f"{est['episodes']} episodes, {est['episodes_recovered_by_firmware']} recovered by the firmware); "
        f"stack {st['high_water_bytes']['imm_step']} B / {st['bound_bytes']['imm_step']} B (SMC-IMM), "
        f"{st['high_water_bytes']['smc_step']} B / {st['bound_bytes']['smc_step']} B (SMC)"
    )
    for finding in result["findings"]:
        print(f"finding: {finding}")
    print(f"{'PASSED' if result['passed'] else 'FAILED'} ({result['pass_criteria']})")
    print(f"wrote {path}")
    return 0 if result["passed"] else 1
