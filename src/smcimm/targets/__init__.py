"""Bare-metal targets: the embedded API and a closed-loop driver cross-compiled with arm-none-eabi-gcc
and newlib, run on QEMU's MPS2 boards (Cortex-M4F, Cortex-M7) with semihosting, and measured:
executed instructions and cycles per step (every step of the run traced, the cycles from the cores'
timing model in :mod:`smcimm.targets.timing`), object sizes, stack, accuracy against the host.

The C start-up, linker scripts, driver and stack-painting helper are package data beside this file.
"""

from smcimm.targets.boards import BOARDS, Board
from smcimm.targets.build import INSTALL_HINT, TargetError, ToolchainMissingError

__all__ = ["BOARDS", "Board", "INSTALL_HINT", "TargetError", "ToolchainMissingError"]
