"""The emulated boards: QEMU machine, compiler flags, clock, timing model and memory assumptions, the
precision each target prefers and the limits its default build is checked against."""

from __future__ import annotations

from dataclasses import dataclass, field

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
        Core clock of the class of MCU the target stands for (microseconds and the fraction of T are
        the step's cycles at this clock).
    precision : str
        ``"single"`` or ``"double"``: the embedded API's precision this target is built with when the
        generated tree has it (the M4F's FPU is single-precision only).
    core : str
        Timing model of :data:`smcimm.targets.timing.CORES`.
    memory : str
        The memory assumption of the cycle counts at 0 wait states.
    flash_wait_states : int or None
        Flash wait states of the second reading (fetch through the ART accelerator,
        :class:`smcimm.targets.timing.ArtFlash`); None: none reported.
    fpu_double : bool
        The FPU has double-precision arithmetic (else the double API runs it in software).
    limits : dict
        Limits of the default build on the worst step of the run: ``cycles_smc_imm_valid`` (the high
        reading at 0 wait states), ``budget_fraction`` (that step's time over T), ``stack_bytes``,
        ``text_bytes``; checked in target.json and by the tests.
    """

    name: str
    machine: str
    cpu_flags: tuple[str, ...]
    linker_script: str
    clock_hz: int
    precision: str
    core: str = "cortex-m4"
    memory: str = ""
    flash_wait_states: int | None = None
    fpu_double: bool = False
    limits: dict[str, float] = field(default_factory=dict)


BOARDS: dict[str, Board] = {
    "cortex-m4f": Board(
        "cortex-m4f",
        "mps2-an386",
        ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"),
        "mps2_an386.ld",
        168_000_000,
        "single",
        core="cortex-m4",
        memory="code and data at 0 wait states (SRAM, or every flash fetch an ART cache hit)",
        flash_wait_states=5,
        limits={
            "cycles_smc_imm_valid": 2800,
            "budget_fraction": 0.17,
            "stack_bytes": 768,
            "text_bytes": 16384,
        },
    ),
    "cortex-m7": Board(
        "cortex-m7",
        "mps2-an500",
        ("-mcpu=cortex-m7", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv5-d16"),
        "mps2_an500.ld",
        480_000_000,
        "double",
        core="cortex-m7",
        memory="code in ITCM or hitting the I-cache, data in DTCM or hitting the D-cache (0 wait states)",
        fpu_double=True,
        limits={"cycles_smc_imm_valid": 4700, "budget_fraction": 0.10, "stack_bytes": 1024},
    ),
}
