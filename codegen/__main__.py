"""``python -m codegen``: regenerate generated/ from model/ and the parameter file."""

import os
import signal
import sys

from codegen.dependencies import ERROR_PREFIX, missing_dependency


def _interrupted() -> None:
    """Ctrl-C: one line, exit 130, straight out (a Ctrl-C inside an extension's own Python calls,
    e.g. while CasADi loads, would make the interpreter re-kill itself with SIGINT at exit)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print("codegen: interrupted", file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(130)


try:
    from codegen.cli import main

    status = main()
except KeyboardInterrupt:  # while importing sympy and CasADi: nothing was written yet
    _interrupted()
except ModuleNotFoundError as exc:  # numpy missing: codegen.cli imports it
    if (message := missing_dependency(exc)) is None:
        raise
    print(f"{ERROR_PREFIX} {message}", file=sys.stderr)
    status = 2
if status == 130:
    sys.stdout.flush()
    os._exit(130)
sys.exit(status)
