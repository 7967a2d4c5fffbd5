"""smcimm: SMC-IMM controller for the electrohydrostatic actuator, numpy reference and compiled C."""

from smcimm.matrices import EHAMatrices, MatricesError, load_matrices, state_space

__all__ = ["EHAMatrices", "MatricesError", "load_matrices", "state_space"]
