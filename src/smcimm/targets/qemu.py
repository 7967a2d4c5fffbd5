"""Running the driver bare-metal on QEMU (semihosting) and counting executed instructions from its
execution trace."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np

from smcimm.targets.boards import Board
from smcimm.targets.build import TargetError

__all__ = ["COUNTING_METHOD", "run_qemu", "parse_driver_output", "count_marked_instructions"]

#: What instructions_per_step counts, and what it misses (written into target.json).
COUNTING_METHOD = (
    "QEMU 'qemu-system-arm -singlestep -d exec,nochain' trace: one translation block per instruction, "
    "every executed block logged, counted between the return of drv_mark_begin and the entry of "
    "drv_mark_end around the step's call (includes 7-9 instructions of the driver: argument set-up, the "
    "call, the result's store; instructions_by_function lists them as main). Instructions skipped by an "
    "IT block are counted (QEMU translates and runs them as "
    "no-ops, the cores issue them); no cache, flash wait-state or pipeline effects: instructions, not cycles"
)
_TRACE = re.compile(r"^Trace \d+: \S+ \[[0-9a-f]+/([0-9a-f]+)/")
_TIMEOUT_S = 600


def run_qemu(board: Board, elf: Path, trace_log: Path | None = None) -> str:
    """Run ``elf`` on ``board``'s QEMU machine; its semihosting stdout. With ``trace_log``, one
    instruction per block and every executed block logged to that file."""
    command = [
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
    if trace_log is not None:
        command += ["-singlestep", "-d", "exec,nochain", "-D", str(trace_log)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=_TIMEOUT_S, check=False)
    except subprocess.TimeoutExpired:
        raise TargetError(
            f"qemu-system-arm -M {board.machine} did not finish {elf.name} in {_TIMEOUT_S} s"
        ) from None
    if done.returncode != 0 or not done.stdout.rstrip().endswith("done"):
        tail = (done.stderr.strip() or done.stdout.strip()[-200:] or "no output").splitlines()[-1]
        raise TargetError(
            f"{elf.name} on qemu-system-arm -M {board.machine} failed (exit {done.returncode}): {tail}"
        )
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
