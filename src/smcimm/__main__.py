"""``python -m smcimm``: see :mod:`smcimm.cli.main`."""

import os
import sys

from smcimm.interrupt import EXIT_INTERRUPTED, exit_on_interrupt

__all__ = ["main"]


def main() -> int:
    """The command line, with Ctrl-C during the imports handled like Ctrl-C during a command."""

    def run() -> int:
        # after the Ctrl-C handler is in place: numpy and CasADi load under it
        from smcimm.cli.main import main as cli_main

        return cli_main()

    try:
        status = exit_on_interrupt(run, "smcimm")
        sys.stdout.flush()
    except BrokenPipeError:
        # stdout closed by its reader (``| head``): what the command wrote to files stands; the rest
        # of its output goes nowhere, without a traceback (Python's documented idiom)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    if status == EXIT_INTERRUPTED:
        # Straight out: a Ctrl-C that landed inside an extension's own Python calls (CasADi's import)
        # makes the interpreter re-kill itself with SIGINT at exit, whatever the handler did.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(EXIT_INTERRUPTED)
    return status


if __name__ == "__main__":
    sys.exit(main())
