"""Running the driver bare-metal on QEMU (semihosting) and counting executed instructions from its
execution trace."""

from __future__ import annotations

import os
import re
import subprocess
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np

from smcimm.targets.boards import Board
from smcimm.targets.build import TargetError
from smcimm.targets.timing import Instruction, parse_instruction

__all__ = [
    "COUNTING_METHOD",
    "TRACING_METHOD",
    "run_qemu",
    "parse_driver_output",
    "count_marked_instructions",
    "trace_marked_steps",
    "TracedBlocks",
]

#: What instructions_per_step counts, and what it misses (written into target.json).
COUNTING_METHOD = (
    "QEMU 'qemu-system-arm -singlestep -d exec,nochain' trace: one translation block per instruction, "
    "every executed block logged, counted between the return of drv_mark_begin and the entry of "
    "drv_mark_end around the step's call (includes 7-9 instructions of the driver: argument set-up, the "
    "call, the result's store; instructions_by_function lists them as main). Instructions skipped by an "
    "IT block are counted (QEMU translates and runs them as "
    "no-ops, the cores issue them); no cache, flash wait-state or pipeline effects: instructions, not cycles"
)
#: What the traced steps are (written into target.json).
TRACING_METHOD = (
    "QEMU 'qemu-system-arm -d in_asm,exec,nochain -dfilter RANGES': every translated block's "
    "instructions (with operands) and every executed block logged, only for the step functions' "
    "address ranges (the step entries and every function they call or branch to, and drv_mark_begin / "
    "drv_mark_end), the log read through a pipe as QEMU writes it; a step is the blocks between "
    "drv_mark_begin and drv_mark_end: the controller's instructions from its entry to its return, "
    "instructions skipped by an IT block included (the cores issue them), the driver's call excluded"
)
_TRACE = re.compile(r"^Trace \d+: \S+ \[[0-9a-f]+/([0-9a-f]+)/")
_TIMEOUT_S = 600


def qemu_command(board: Board, elf: Path) -> list[str]:
    """QEMU's command line for ``elf`` on ``board``: no display, no monitor, no serial, semihosting."""
    return [
        "qemu-system-arm",
        "-M",
        board.machine,
        "-nographic",
        "-monitor",
        "none",
        "-serial",
        "none",
        "-semihosting-config",
        "enable=on,target=native",
        "-kernel",
        str(elf),
    ]


def _check_done(board: Board, elf: Path, returncode: int, stdout: str, stderr: str) -> None:
    if returncode != 0 or not stdout.rstrip().endswith("done"):
        tail = (stderr.strip() or stdout.strip()[-200:] or "no output").splitlines()[-1]
        raise TargetError(
            f"{elf.name} on qemu-system-arm -M {board.machine} failed (exit {returncode}): {tail}"
        )


def run_qemu(board: Board, elf: Path, trace_log: Path | None = None) -> str:
    """Run ``elf`` on ``board``'s QEMU machine; its semihosting stdout. With ``trace_log``, one
    instruction per block and every executed block logged to that file."""
    command = qemu_command(board, elf)
    if trace_log is not None:
        command += ["-singlestep", "-d", "exec,nochain", "-D", str(trace_log)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        raise TargetError(
            f"qemu-system-arm -M {board.machine} did not finish {elf.name} in {_TIMEOUT_S} s"
        ) from None
    _check_done(board, elf, done.returncode, done.stdout, done.stderr)
    return done.stdout


def _bits_to_values(words: list[str], real: str) -> np.ndarray:
    dtype = (np.uint64, np.float64) if real == "double" else (np.uint32, np.float32)
    return np.array([int(w, 16) for w in words], dtype=dtype[0]).view(dtype[1]).astype(np.float64)


def parse_driver_output(stdout: str, real: str, n_modes: int) -> dict:
    """The driver's lines as arrays: ``u``, ``mu`` (steps x modes), ``u_smc``, ``mode``, ``skipped``;
    ``marks`` (kind of each marked step, in order), ``stack`` (kind -> painted bytes)."""
    rows, marks, stack = [], [], {}
    for line in stdout.splitlines():
        fields = line.split()
        if fields[:1] == ["step"]:
            rows.append(fields[1:])
        elif fields[:1] == ["mark"]:
            marks.append(fields[2])
        elif fields[:1] == ["stack"]:
            stack[fields[1]] = int(fields[2])
    if not rows:
        raise TargetError("the driver printed no step")
    values = _bits_to_values([w for r in rows for w in r[3:]], real).reshape(len(rows), n_modes + 2)
    return {
        "k": np.array([int(r[0]) for r in rows]),
        "mode": np.array([int(r[1]) for r in rows]),
        "skipped": np.array([int(r[2]) for r in rows]),
        "u": values[:, 0],
        "mu": values[:, 1:-1],
        "u_smc": values[:, -1],
        "marks": marks,
        "stack": stack,
    }


def count_marked_instructions(trace_log: Path, symbols: dict[str, tuple[int, int]]) -> list[tuple[int, dict]]:
    """Executed instructions between each return of ``drv_mark_begin`` and the next entry of
    ``drv_mark_end``, with the count per function (QEMU's symbol of each pc). ``symbols``: name ->
    (address, size) from ``nm -S`` (Thumb bit cleared)."""
    begin_lo, begin_size = symbols["drv_mark_begin"]
    end_pc = symbols["drv_mark_end"][0]
    counts, by_function = [], None
    with open(trace_log, encoding="utf-8", errors="replace") as log:
        for line in log:
            match = _TRACE.match(line)
            if not match:
                continue
            pc = int(match.group(1), 16)
            if begin_lo <= pc < begin_lo + begin_size:
                by_function = {}
            elif pc == end_pc and by_function is not None:
                counts.append((sum(by_function.values()), by_function))
                by_function = None
            elif by_function is not None:
                name = line.rsplit("] ", 1)[-1].strip() or "?"
                by_function[name] = by_function.get(name, 0) + 1
    return counts


_BLOCK_HEAD = re.compile(r"^IN: ?(.*)$")
_EXEC = re.compile(r"^Trace \d+: \S+ \[[0-9a-f]+/([0-9a-f]+)/")


class TracedBlocks:
    """The translated blocks of a traced run: block address -> (function, instructions)."""

    def __init__(self) -> None:
        self.blocks: dict[int, tuple[str, tuple[Instruction, ...]]] = {}

    def read(self, lines, begin_pc: int, end_pc: int, on_step: Callable[[tuple[int, ...]], None]) -> None:
        """Parse QEMU's ``in_asm,exec`` log from the iterable ``lines``, calling ``on_step`` with the
        addresses of the blocks executed between each entry of ``begin_pc`` and ``end_pc``."""
        name, current, path = "?", None, None
        for line in lines:
            if line.startswith("Trace "):
                match = _EXEC.match(line)
                if match is None:
                    continue
                pc = int(match.group(1), 16)
                if pc == begin_pc:
                    path = []
                elif pc == end_pc:
                    if path is not None:
                        on_step(tuple(path))
                    path = None
                elif path is not None:
                    path.append(pc)
                continue
            head = _BLOCK_HEAD.match(line)
            if head is not None:
                name, current = head.group(1).strip() or "?", []
                continue
            instruction = parse_instruction(line) if current is not None else None
            if instruction is not None:
                current.append(instruction)
                if len(current) == 1:
                    self.blocks[instruction.address] = (name, ())
                first = current[0].address
                self.blocks[first] = (name, tuple(current))
            elif current is not None and not line.strip():
                current = None

    def sequence(self, path: tuple[int, ...]) -> list[tuple[Instruction, bool]]:
        """The instructions of the blocks ``path`` in order, each with whether it left its block other
        than by falling through (the last block's last: the step's return)."""
        out: list[tuple[Instruction, bool]] = []
        for i, pc in enumerate(path):
            instructions = self.blocks[pc][1]
            if not instructions:
                raise TargetError(f"trace: block at {pc:#x} executed but never translated in the log")
            for instruction in instructions[:-1]:
                out.append((instruction, False))
            last = instructions[-1]
            following = path[i + 1] if i + 1 < len(path) else None
            out.append((last, following != last.address + last.size))
        return out


def trace_marked_steps(
    board: Board,
    elf: Path,
    ranges: list[tuple[int, int]],
    begin_pc: int,
    end_pc: int,
    on_step: Callable[[tuple[int, ...]], None],
    work: Path,
) -> tuple[str, TracedBlocks]:
    """Run ``elf`` on QEMU with its blocks in ``ranges`` ((address, size) pairs) traced, streaming the
    log through a named pipe in ``work``; ``on_step`` gets each marked step's block addresses.

    Returns
    -------
    (str, TracedBlocks)
        The run's stdout and the translated blocks (for :meth:`TracedBlocks.sequence`).
    """
    fifo = work / "trace.fifo"
    os.mkfifo(fifo)
    blocks = TracedBlocks()
    failure: list[BaseException] = []

    def reader() -> None:
        try:
            with open(fifo, encoding="utf-8", errors="replace") as log:
                blocks.read(log, begin_pc, end_pc, on_step)
        except BaseException as exc:  # reported by the caller after QEMU ends
            failure.append(exc)

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    dfilter = ",".join(f"{address:#x}+{size:#x}" for address, size in ranges)
    command = [*qemu_command(board, elf), "-d", "in_asm,exec,nochain", "-dfilter", dfilter, "-D", str(fifo)]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = process.communicate(timeout=_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        process.kill()
        process.communicate()
        raise TargetError(
            f"qemu-system-arm -M {board.machine} did not finish {elf.name} in {_TIMEOUT_S} s"
        ) from None
    finally:
        if thread.is_alive():
            # QEMU may have ended without opening the pipe: open it for writing so the reader returns
            try:
                os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
            except OSError:  # no reader waiting: it has already finished
                pass
        thread.join()
        fifo.unlink()
    if failure:
        raise TargetError(f"trace of {elf.name}: {failure[0]}")
    _check_done(board, elf, process.returncode, stdout, stderr)
    return stdout, blocks
