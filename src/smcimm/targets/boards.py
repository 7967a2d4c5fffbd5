"""The emulated boards: QEMU machine, compiler flags, clock and the precision each target prefers."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Board", "BOARDS"]


@dataclass(frozen=True)
class Board:
    """One bare-metal target.

    Attributes
    ----------
    name : str
        Name on the command line (``cortex-m4f``, ``cortex-m7``).
    machine : str
        QEMU machine (``qemu-system-arm -M``).
    cpu_flags : tuple of str
        arm-none-eabi-gcc flags selecting the core, the instruction set and the FPU (hard-float ABI).
    linker_script : str
        File name of the board's linker script (package data).
    clock_hz : int
        Core clock of the class of MCU the target stands for; the step time assumes one instruction
        per cycle.
    precision : str
        ``"single"`` or ``"double"``: the embedded API's precision this target is built with when the
        generated tree has it (the M4F's FPU is single-precision only).
    """

    name: str
    machine: str
    cpu_flags: tuple[str, ...]
    linker_script: str
    clock_hz: int
    precision: str


BOARDS: dict[str, Board] = {
    "cortex-m4f": Board(
        "cortex-m4f",
        "mps2-an386",
        ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"),
        "mps2_an386.ld",
        168_000_000,
        "single",
    ),
    "cortex-m7": Board(
        "cortex-m7",
        "mps2-an500",
        ("-mcpu=cortex-m7", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv5-d16"),
        "mps2_an500.ld",
        480_000_000,
        "double",
    ),
}
