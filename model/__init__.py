"""Physics of the electrohydrostatic actuator (EHA): parameters as data, equations as pure functions.

Nothing here runs at import. The equations in :mod:`model.eha.equations` are generic over the symbolic
backend: pass ``sympy``, ``casadi`` or ``numpy`` as ``backend``.
"""

from model.eha.equations import (
    COEFFICIENT_NAMES,
    FLOAT,
    coefficient_step,
    coulomb_bound,
    coulomb_term,
    eha_step,
    smooth_step,
    step_coefficients,
)
from model.errors import ModelInputError, ParameterError
from model.parameters import DEFAULT_PARAMETER_FILE, ParameterSet, Variable, load_parameters

__all__ = [
    "FLOAT",
    "COEFFICIENT_NAMES",
    "eha_step",
    "coulomb_term",
    "smooth_step",
    "coulomb_bound",
    "step_coefficients",
    "coefficient_step",
    "Variable",
    "ModelInputError",
    "ParameterError",
    "DEFAULT_PARAMETER_FILE",
    "ParameterSet",
    "load_parameters",
]
