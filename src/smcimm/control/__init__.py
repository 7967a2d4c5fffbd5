"""Plain-numpy reference implementation of the SMC (Section 2), IMM (Section 3) and SMC-IMM (Section 4).

Written from the paper, independently of the CasADi/C implementation
(``codegen/``), against which it is compared.
"""

from smcimm.control.imm import IMMConfig, IMMState, imm_combine, imm_cycle, imm_init
from smcimm.control.smc import (
    SMCConfig,
    boundary_layer,
    hold_measurement,
    sliding_surface,
    smc_control,
)
from smcimm.control.smc_imm import mixed_model, smc_imm_control

__all__ = [
    "IMMConfig",
    "IMMState",
    "SMCConfig",
    "boundary_layer",
    "hold_measurement",
    "imm_combine",
    "imm_cycle",
    "imm_init",
    "mixed_model",
    "sliding_surface",
    "smc_control",
    "smc_imm_control",
]
