"""``python -m codegen``: regenerate generated/ from model/ and the parameter file."""

import sys

from codegen.cli import main

sys.exit(main())
