"""Command line of ``python -m codegen``."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import traceback
from pathlib import Path

import numpy as np

from codegen.dependencies import ERROR_PREFIX, WARNING_PREFIX, missing_dependency
from codegen.emit.tree import OutputDirError, check_out_dir, check_tree, write_tree
from codegen.settings import DEFAULT_OUT_DIR, GenerateSettings
from model.errors import ModelInputError
from model.parameters import DEFAULT_PARAMETER_FILE, load_parameters

__all__ = ["ERROR_PREFIX", "WARNING_PREFIX", "parse_args", "range_warnings", "main"]


class _DefaultsFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default (``(default: off)`` for a flag)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "(default" in text or action.default is argparse.SUPPRESS or not action.option_strings:
            return text
        if action.nargs == 0 and isinstance(action.const, bool):  # store_true / store_false
            return f"{text} (default: off)"
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line ``codegen: error: <message>``, exit 2."""

    def error(self, message: str):
        self.exit(2, f"{ERROR_PREFIX} {message} (see python -m codegen --help)\n")


def parse_args(argv: list[str] | None = None) -> GenerateSettings:
    """Parse the command line into :class:`GenerateSettings`."""
    parser = _Parser(
        prog="python -m codegen",
        formatter_class=_DefaultsFormatter,
        description="Linearise the EHA model per fault mode, derive the SMC bounds and write generated/ "
        "(model matrices as JSON and C99 header, and the controller's C code).",
    )
    parser.add_argument(
        "--params",
        type=Path,
        default=DEFAULT_PARAMETER_FILE,
        metavar="FILE",
        help="parameter file in the format of model/eha/eha.toml (default: %(default)s)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT_DIR,
        metavar="DIR",
        help="output directory, replaced as a whole and atomically (default: %(default)s)",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="write nothing; exit 1 with a diff summary if DIR is not what the current "
        "sources produce, 0 if it is",
    )
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="do not print the matrices, nor the warning about modes the bounds do not cover (the "
        "warnings about parameters outside their plausible ranges are printed)",
    )
    parser.add_argument(
        "--debug",
        action="store_true",
        help="on an error of the generator, print its traceback, not only its summary",
    )
    args = parser.parse_args(argv)
    return GenerateSettings(args.params, args.out, args.check, args.quiet, args.debug)


def _print_models(models, document: dict) -> None:
    with np.printoptions(precision=6, suppress=True, linewidth=100):
        for i, name in enumerate(models.mode_names):
            print(f"mode {name}: F =\n{models.F[i]}\n  G = {models.G[i]}")
        print(f"F_tilde_max =\n{models.F_tilde_max}\nG_tilde_max = {models.G_tilde_max}")
    print(f"coulomb_bound = {document['coulomb_bound']:.6g} m/s^2   source {document['source_hash']}")


def range_warnings(parameters) -> list[str]:
    """One ``codegen: warning:`` line per physical parameter outside its plausible range (its
    ``plausible`` in the parameter file): file, parameter, value, unit and range."""
    return [
        f"{WARNING_PREFIX} {parameters.path}: parameters.{r.name} = {r.value:g} {r.unit} is outside its "
        f"plausible range [{r.low:g}, {r.high:g}] {r.unit} (parameters.{r.name}.plausible); is the value "
        f"in {r.unit}?"
        for r in parameters.out_of_range()
    ]


def run(settings: GenerateSettings) -> int:
    """Generate or check according to ``settings``; returns the exit status."""
    # here, so that a failing import is reported by main()
    from codegen.design.certificate import format_coverage_warning
    from codegen.generate import build_outputs

    if not settings.check:
        check_out_dir(settings.out_dir)
    parameters = load_parameters(settings.params)
    for line in range_warnings(parameters):  # about the input: printed even with --quiet and --check
        print(line, file=sys.stderr)
    files, models, document = build_outputs(parameters)
    if settings.check:
        problems = check_tree(files, settings.out_dir)
        if problems:
            files_changed = sum(not line.startswith(" ") for line in problems)
            print(
                f"{settings.out_dir}: out of date ({files_changed} file(s)); run `python -m codegen`",
                file=sys.stderr,
            )
            print("\n".join(problems), file=sys.stderr)
            return 1
        print(f"{settings.out_dir}: up to date ({len(files)} files, {document['source_hash']})")
        return 0
    write_tree(files, settings.out_dir)
    if not settings.quiet:
        _print_models(models, document)
        print(f"wrote {len(files)} files to {settings.out_dir}")
        warning = format_coverage_warning(document["bound_coverage"])
        if warning:  # a design-time finding, not an error: exit status 0
            print(f"{WARNING_PREFIX} {warning}", file=sys.stderr)
    return 0


def _summary(exc: BaseException) -> str:
    """One line naming the exception: its type and the first line of its message."""
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    """Entry point. Bad input, and a Python without the generator's packages, print one line to stderr
    and return 2; any other exception is a broken generator: one line (the traceback with ``--debug``)
    and status 1; a stdout closed by its reader is status 1 without a message. Files are built in memory and
    written only when all are built, so neither leaves the output directory changed."""
    settings = parse_args(argv)
    try:
        status = run(settings)
        sys.stdout.flush()
        return status
    except BrokenPipeError:
        # stdout closed by its reader (``| head``): the tree is written before anything is printed;
        # the rest of the output goes nowhere, without a message (Python's documented idiom)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except KeyboardInterrupt:  # the output tree is swapped in whole or not at all (codegen.emit.tree)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("codegen: interrupted", file=sys.stderr, flush=True)
        return 130
    except (ModelInputError, OutputDirError) as exc:
        print(f"{ERROR_PREFIX} {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - every failure of the generator is reported, none hidden
        if (message := missing_dependency(exc)) is not None:
            print(f"{ERROR_PREFIX} {message}", file=sys.stderr)
            return 2
        if settings.debug:
            traceback.print_exc()
        print(
            f"{ERROR_PREFIX} the generator failed: {_summary(exc)}"
            + ("" if settings.debug else " (--debug prints the traceback)"),
            file=sys.stderr,
        )
        return 1
