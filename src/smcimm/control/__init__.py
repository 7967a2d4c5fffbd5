"""Plain-numpy reference implementation of the SMC (Section 2), IMM (Section 3) and SMC-IMM (Section 4).

Written from the paper, independently of the CasADi/C implementation
(``codegen/``), against which it is compared. Sized from the plant: n states, m measurements
through an m x n matrix H, r modes, one input; with partial measurement the standard SMC acts on
the nominal mode's Kalman filter (:mod:`smcimm.control.kalman`).
"""

from smcimm.control.imm import MAX_MODES, IMMConfig, IMMState, imm_combine, imm_cycle, imm_init
from smcimm.control.kalman import KalmanConfig, KalmanState, kalman_init, kalman_step
from smcimm.control.smc import (
    MAX_STATES,
    SMCConfig,
    boundary_layer,
    hold_measurement,
    sliding_surface,
    smc_control,
)
from smcimm.control.smc_imm import mixed_model, smc_imm_control

__all__ = [
    "MAX_MODES",
    "MAX_STATES",
    "IMMConfig",
    "IMMState",
    "KalmanConfig",
    "KalmanState",
    "SMCConfig",
    "boundary_layer",
    "hold_measurement",
    "imm_combine",
    "imm_cycle",
    "imm_init",
    "kalman_init",
    "kalman_step",
    "mixed_model",
    "sliding_surface",
    "smc_control",
    "smc_imm_control",
]
