"""Generator: linearise the EHA per fault mode, derive the SMC bounds, emit JSON, C header and C code.

Entry point: ``python -m codegen`` (see ``--help``).
"""

from codegen.emit import banner, check_tree, write_tree
from codegen.generate import build_outputs, source_hash
from codegen.linearise import LinearModels, linearise, linearise_mode, uncertainty_bounds
from codegen.settings import GenerateSettings

__all__ = [
    "banner", "check_tree", "write_tree", "build_outputs", "source_hash",
    "LinearModels", "linearise", "linearise_mode", "uncertainty_bounds", "GenerateSettings",
]
