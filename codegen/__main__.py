"""``python -m codegen``: regenerate generated/ from model/ and the parameter file."""

import signal
import sys

try:
    from codegen.cli import main
except KeyboardInterrupt:  # Ctrl-C while importing sympy and CasADi: nothing was written yet
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    print("codegen: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
