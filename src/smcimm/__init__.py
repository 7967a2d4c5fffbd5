"""smcimm: SMC-IMM controller for the electrohydrostatic actuator, numpy reference and compiled C.

The names below are imported on first use, so that ``python -m smcimm`` can handle Ctrl-C while
numpy and CasADi load.
"""

import importlib

_EXPORTS = {
    "EHAMatrices": "smcimm.io.matrices",
    "MatricesError": "smcimm.io.matrices",
    "load_matrices": "smcimm.io.matrices",
    "state_space": "smcimm.io.matrices",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'smcimm' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
