"""A permanent-magnet DC servo, the second bundled plant: ``dcservo.toml`` (states, parameters, modes,
measurement, surface poles), ``scenarios/step.toml`` (its experiment) and :mod:`model.dcservo.equations`.

Physics and data only; nothing runs at import. The chain (codegen, the simulation, the firmware) runs
only the EHA today: this folder is not wired into it yet (``docs/dcservo.md``).
"""

from model.dcservo.equations import (
    coulomb_bound,
    coulomb_derivative,
    coulomb_term,
    derivatives,
    smooth_derivatives,
    smooth_step,
    step,
)

__all__ = [
    "smooth_derivatives",
    "coulomb_derivative",
    "derivatives",
    "smooth_step",
    "coulomb_term",
    "step",
    "coulomb_bound",
]
