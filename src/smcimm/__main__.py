"""``python -m smcimm``: see :mod:`smcimm.cli`."""

import sys

from smcimm.cli import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
