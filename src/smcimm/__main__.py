"""``python -m smcimm``: see :mod:`smcimm.cli`."""

import sys

from smcimm.interrupt import exit_on_interrupt

__all__ = ["main"]


def main() -> int:
    """The command line, with Ctrl-C during the imports handled like Ctrl-C during a command."""
    def run() -> int:
        from smcimm.cli import main as cli_main

        return cli_main()

    return exit_on_interrupt(run, "smcimm")


if __name__ == "__main__":
    sys.exit(main())
