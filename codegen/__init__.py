"""Generator: linearise the EHA per fault mode, derive the SMC bounds, emit JSON, C header and C code.

Entry point: ``python -m codegen`` (see ``--help``). The names below are imported on first use, so
that ``python -m codegen`` can handle Ctrl-C while sympy and CasADi load.
"""

import importlib

_EXPORTS = {
    "banner": "codegen.emit", "check_tree": "codegen.emit", "write_tree": "codegen.emit",
    "build_outputs": "codegen.generate", "source_hash": "codegen.generate",
    "LinearModels": "codegen.linearise", "linearise": "codegen.linearise", "linearise_mode": "codegen.linearise",
    "uncertainty_bounds": "codegen.linearise", "GenerateSettings": "codegen.settings",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'codegen' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
