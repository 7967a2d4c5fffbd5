"""Physics of the electrohydrostatic actuator (EHA): parameters as data, equations as pure functions.

Nothing here runs at import. The equations in :mod:`model.eha.equations` are generic over the symbolic
backend: pass ``sympy``, ``casadi`` or ``numpy`` as ``backend``.
"""

from model.eha.equations import INPUT, STATE, coulomb_term, eha_step, smooth_step
from model.errors import ModelInputError, ParameterError
from model.parameters import DEFAULT_PARAMETER_FILE, ParameterSet, load_parameters

__all__ = [
    "INPUT",
    "STATE",
    "eha_step",
    "coulomb_term",
    "smooth_step",
    "ModelInputError",
    "ParameterError",
    "DEFAULT_PARAMETER_FILE",
    "ParameterSet",
    "load_parameters",
]
