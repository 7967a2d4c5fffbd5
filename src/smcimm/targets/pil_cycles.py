"""Cycles of the PIL run's steps: each distinct executed path of the run timed once by the ``target``
command's in-order model (:mod:`smcimm.targets.timing`), then mapped onto the steps.

The QEMU plugin records, per step call, the index of its executed block sequence and, once per
distinct sequence, the blocks' start addresses and instruction counts. The instructions of a block
are the ones ``arm-none-eabi-objdump -d`` lists from its start address in the ELF that ran, written
in the form the model decodes from QEMU's ``-d in_asm`` (comments and symbol names dropped, lower
case); a block's last instruction counts as a taken branch when the next block does not start right
after it, as in :meth:`smcimm.targets.qemu.TracedBlocks.sequence`, which builds the sequence here.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np

from smcimm.targets import timing
from smcimm.targets.boards import Board
from smcimm.targets.build import TargetError
from smcimm.targets.qemu import TracedBlocks
from smcimm.targets.run import cycle_readings, step_statistics, timing_model

__all__ = ["disassemble", "path_sequences", "time_paths", "cycle_statistics", "pil_cycles", "KINDS"]

#: Kinds of step call timed: the SMC-IMM call's (first step, valid measurement, held) and the SMC's.
KINDS = ("smc_imm_first", "smc_imm_valid", "smc_imm_held", "smc")
#: The plugin's path index of a step with more blocks than it keeps (its ``OVERFLOW``).
_OVERFLOW = 0xFFFFFFFF
# "    31fe:\tf8dd e014 \tldr.w\tlr, [sp, #20]\t@ 0x14": address, halfwords, mnemonic, operands
_OBJDUMP = re.compile(r"^\s*([0-9a-f]+):\t((?:[0-9a-f]{4} ?){1,2})\s*\t(\S+)\s*(.*)$")


def _qemu_form(operands: str) -> str:
    """objdump's operands as the model reads QEMU's: no ``@``/``;`` comment, no ``<symbol+off>``."""
    operands = re.sub(r"\s*[@;].*$", "", operands)
    return re.sub(r"\s*<[^>]*>", "", operands).strip().lower()


def disassemble(objdump: str | Path, elf: Path) -> dict[int, timing.Instruction]:
    """Every instruction of ``elf``'s code by address (data words of literal pools left out)."""
    text = subprocess.run([str(objdump), "-d", str(elf)], capture_output=True, text=True, check=False)
    if text.returncode != 0:
        raise TargetError(f"{elf.name}: arm-none-eabi-objdump -d failed: {text.stderr.strip()[:200]}")
    code = {}
    for line in text.stdout.splitlines():
        match = _OBJDUMP.match(line)
        if match is None or match.group(3).startswith("."):
            continue
        address = int(match.group(1), 16)
        size = 2 * len(match.group(2).split())
        code[address] = timing.Instruction(address, size, match.group(3), _qemu_form(match.group(4)))
    return code


def path_sequences(
    path_blocks: list[np.ndarray], code: dict[int, timing.Instruction]
) -> list[list[tuple[timing.Instruction, bool]]]:
    """Per distinct path, its executed instructions with the taken flags :func:`timing.cycles` reads.

    Parameters
    ----------
    path_blocks : list of ndarray of uint32, shape (blocks, 2)
        Per path, its blocks in order: start address, instructions
        (:func:`smcimm.targets.pil.load_instructions`).
    code : dict
        Address -> instruction (:func:`disassemble`).
    """
    # a start address can head blocks of different lengths (a retranslation): keyed by both
    translated: dict[tuple[int, int], tuple[timing.Instruction, ...]] = {}
    sequences = []
    for path in path_blocks:
        blocks = TracedBlocks()
        for start, count in path.tolist():
            if (start, count) not in translated:
                instructions, address = [], start
                for _ in range(count):
                    if address not in code:
                        raise TargetError(
                            f"a block at {start:#x} ran that the ELF's disassembly does not hold"
                        )
                    instructions.append(code[address])
                    address += code[address].size
                translated[start, count] = tuple(instructions)
            if blocks.blocks.get(start, ("?", translated[start, count]))[1] != translated[start, count]:
                raise TargetError(f"one path runs blocks of two lengths at {start:#x}")
            blocks.blocks[start] = ("?", translated[start, count])
        sequences.append(blocks.sequence(tuple(path[:, 0].tolist())))
    return sequences


def time_paths(
    path_blocks: list[np.ndarray], code: dict[int, timing.Instruction], board: Board
) -> list[dict[str, int]]:
    """Per distinct path, its cycles in each of the board's readings (``low``, ``high``; with flash
    wait states ``flash_low``, ``flash_high``), each from a cold pipeline and, for flash, a cold ART."""
    core = timing.CORES[board.core]
    return [
        {
            name: timing.cycles(sequence, core, bound, timing.ArtFlash(ws) if ws is not None else None)
            for name, (bound, ws) in cycle_readings(board).items()
        }
        for sequence in path_sequences(path_blocks, code)
    ]


def cycle_statistics(paths: np.ndarray, kinds: np.ndarray, path_cycles: list[dict[str, int]]) -> dict:
    """min, mean, p99 (nearest rank above), max and steps of each kind's cycles per step and reading.

    Parameters
    ----------
    paths : ndarray of uint32, shape (N, 2)
        Path index of each step's SMC-IMM (column 0) and SMC (column 1) call.
    kinds : ndarray of str, shape (N,)
        ``smc_imm_first``, ``smc_imm_valid`` or ``smc_imm_held`` of each step's SMC-IMM call.
    path_cycles : list of dict
        Per path, reading -> cycles (:func:`time_paths`).
    """
    if (paths == _OVERFLOW).any():
        raise TargetError("a step had more blocks than the QEMU plugin keeps; its cycles are unknown")
    readings = list(path_cycles[0]) if path_cycles else []
    table = {name: np.array([c[name] for c in path_cycles], dtype=np.int64) for name in readings}
    groups = {kind: paths[kinds == kind, 0] for kind in KINDS[:3]}
    groups["smc"] = paths[:, 1]
    return {
        kind: {name: step_statistics(table[name][ids].tolist()) for name in readings}
        for kind, ids in groups.items()
        if len(ids)
    }


def pil_cycles(
    board: Board,
    code: dict[int, timing.Instruction],
    paths: np.ndarray,
    path_blocks: list[np.ndarray],
    kinds: np.ndarray,
    sample_time: float,
    precision: str,
) -> dict:
    """The cycle entries of metrics.json's ``pil`` block, shaped like target-BOARD-PRECISION.json's:
    ``code`` is the ELF's (:func:`disassemble`), ``paths``, ``path_blocks`` and ``kinds`` as in
    :func:`cycle_statistics` and :func:`path_sequences`, ``sample_time`` T [s].

    Returns
    -------
    dict
        ``cycles_per_step`` (kind -> reading -> stats), ``us_per_step`` (kind -> reading -> mean, p99,
        max at ``clock_hz``), ``clock_hz``, ``sample_time_s``, ``step_cycles_range`` and
        ``step_us_range`` (the worst valid step's low and high at 0 wait states; None without a valid
        step), ``budget_fraction`` (its high over T), ``limits`` (the board's cycle and budget limits
        on it, at the board's default precision; empty otherwise), ``timing_model``, ``timed_paths``,
        ``cycles_method``.
    """
    path_cycles = time_paths(path_blocks, code, board)
    cycles = cycle_statistics(paths, kinds, path_cycles)
    clock = board.clock_hz
    if "smc_imm_valid" not in cycles:  # a run of the first step alone: no valid step to check
        worst, fraction, values = None, None, {}
    else:
        worst = [cycles["smc_imm_valid"][name]["max"] for name in ("low", "high")]
        fraction = worst[1] / clock / sample_time
        values = {"cycles_smc_imm_valid": worst[1], "budget_fraction": fraction}
    # the board's limits are set for its default precision; stack and text are the target command's
    limits = (
        {
            name: {"limit": limit, "value": values[name], "met": bool(values[name] <= limit)}
            for name, limit in board.limits.items()
            if name in values
        }
        if precision == board.precision
        else {}
    )
    return {
        "cycles_per_step": cycles,
        "us_per_step": {
            kind: {
                name: {stat: s[stat] / clock * 1e6 for stat in ("mean", "p99", "max")}
                for name, s in by_reading.items()
            }
            for kind, by_reading in cycles.items()
        },
        "clock_hz": clock,
        "sample_time_s": sample_time,
        "step_cycles_range": worst,
        "step_us_range": None if worst is None else [value / clock * 1e6 for value in worst],
        "budget_fraction": fraction,
        "limits": limits,
        "timing_model": timing_model(board),
        "timed_paths": len(path_cycles),
        "cycles_method": "each distinct executed path of the run (the plugin's blocks between the "
        "markers, the call's argument set-up and result store included) timed once by the target "
        "command's model from a cold pipeline, its instructions from arm-none-eabi-objdump -d of "
        "pil.elf; every step's cycles are its path's",
    }
