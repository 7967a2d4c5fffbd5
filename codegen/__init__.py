"""Generator: linearise the EHA per fault mode, derive the SMC bounds, emit JSON, C header and C code.

Entry point: ``python -m codegen`` (see ``--help``). Importing the package loads nothing else: the
names below are imported from their modules on first use (sympy and CasADi only then), so that
``python -m codegen`` can also handle Ctrl-C while they load.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "banner",
    "check_tree",
    "write_tree",
    "build_outputs",
    "source_hash",
    "LinearModels",
    "linearise",
    "linearise_mode",
    "uncertainty_bounds",
    "GenerateSettings",
]

_HOME = {
    "banner": "codegen.emit.tree",
    "check_tree": "codegen.emit.tree",
    "write_tree": "codegen.emit.tree",
    "build_outputs": "codegen.generate",
    "source_hash": "codegen.generate",
    "LinearModels": "codegen.design.linearise",
    "linearise": "codegen.design.linearise",
    "linearise_mode": "codegen.design.linearise",
    "uncertainty_bounds": "codegen.design.linearise",
    "GenerateSettings": "codegen.settings",
}


def __getattr__(name: str) -> Any:
    """The public names, imported from their module when first asked for (PEP 562)."""
    if name not in _HOME:
        raise AttributeError(f"module 'codegen' has no attribute {name!r}")
    value = getattr(importlib.import_module(_HOME[name]), name)
    globals()[name] = value
    return value
