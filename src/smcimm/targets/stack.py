"""Worst-case stack of a controller step: the compiler's frame sizes (``-fstack-usage``) for the
controller's functions, the prologues' pushes and ``sub sp`` for the library functions it calls
(newlib's libm and libgcc are not compiled with -fstack-usage), along the call graph read from the
linked executable's disassembly."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

__all__ = ["read_stack_usage", "disassembly_call_graph", "worst_stack_path"]

_FUNCTION = re.compile(r"^([0-9a-f]+) <([^>]+)>:$")
_INSN = re.compile(r"^\s*([0-9a-f]+):\s+(\S+)\s*(.*)$")
_TARGET = re.compile(r"<([^>+]+)>")
_REGS = re.compile(r"\{([^}]*)\}")
_SUB_SP = re.compile(r"^sp,\s*(?:sp,\s*)?#(\d+)")
_PRE_INDEXED_SP = re.compile(r"\[sp, #-(\d+)\]!")


def read_stack_usage(su_file: Path) -> dict[str, tuple[int, str]]:
    """``-fstack-usage`` output: function name -> (bytes, qualifier: static, dynamic or bounded)."""
    usage = {}
    for line in Path(su_file).read_text().splitlines():
        location, size, qualifier = line.rsplit("\t", 2)
        usage[location.rsplit(":", 1)[-1]] = (int(size), qualifier.strip())
    return usage


def _register_bytes(operands: str) -> int:
    match = _REGS.search(operands)
    if not match:
        return 0
    total = 0
    for item in (s.strip() for s in match.group(1).split(",")):
        first, _, last = item.partition("-")
        count = int(last[1:]) - int(first[1:]) + 1 if last else 1
        total += count * (8 if first.startswith("d") else 4)
    return total


def _frame_bytes(mnemonic: str, operands: str) -> int:
    base = mnemonic.split(".")[0]
    if base in ("push", "vpush") or (base in ("stmdb", "vstmdb") and operands.startswith("sp!")):
        return _register_bytes(operands)
    if base in ("sub", "subw") and operands.startswith("sp,"):
        match = _SUB_SP.match(operands)
        return int(match.group(1)) if match else 0
    pre_indexed = _PRE_INDEXED_SP.search(operands)  # str/strd Rt, [sp, #-N]!
    return int(pre_indexed.group(1)) if base.startswith("str") and pre_indexed else 0


def _ends_flow(mnemonic: str, operands: str) -> bool:
    """True for an unconditional return or branch, or a call as the last instruction (a call of a
    function that does not return): no fall-through into the next symbol."""
    base = mnemonic.split(".")[0]
    return (
        base in ("b", "bx", "bl", "blx", "udf", "bkpt")
        or (base in ("pop", "ldmia", "ldm") and "pc" in operands)
        or (base in ("ldr", "mov") and operands.startswith("pc"))
    )


def disassembly_call_graph(objdump: str, elf: Path) -> tuple[dict[str, int], dict[str, set[str]], set[str]]:
    """Frame bytes and callees of every function of ``elf``.

    Returns
    -------
    frames : dict
        Function -> bytes pushed or reserved by its instructions (all of them: a conservative bound when
        a function saves registers on more than one path).
    callees : dict
        Function -> functions it calls (``bl``), tail-calls (``b`` to a function's start) or falls
        through into (no return or branch as its last instruction).
    indirect : set
        Functions with an indirect call (``blx rN``), whose callees are unknown.
    """
    text = subprocess.run(
        [objdump, "-d", "--no-show-raw-insn", str(elf)], capture_output=True, text=True, check=True
    ).stdout
    frames: dict[str, int] = {}
    callees: dict[str, set[str]] = {}
    indirect: set[str] = set()
    current, last = None, ("b", "")
    for line in text.splitlines():
        head = _FUNCTION.match(line)
        if head:
            if current is not None and not _ends_flow(*last):
                callees[current].add(head.group(2))  # falls through (e.g. __aeabi_dsub into __adddf3)
            current = head.group(2)
            frames.setdefault(current, 0)
            callees.setdefault(current, set())
            continue
        insn = _INSN.match(line)
        if current is None or not insn:
            continue
        mnemonic, operands = insn.group(2), insn.group(3)
        if not mnemonic.startswith(".") and mnemonic.split(".")[0] != "nop":  # literal pools, padding
            last = (mnemonic, operands)
        frames[current] += _frame_bytes(mnemonic, operands)
        base = mnemonic.split(".")[0]
        target = _TARGET.search(operands)
        if base in ("bl", "blx") and target:
            callees[current].add(target.group(1))
        elif base == "blx":
            indirect.add(current)
        elif base == "b" and target and "+" not in operands.split("<", 1)[1]:
            callees[current].add(target.group(1))
    for name in callees:
        callees[name] = {c for c in callees[name] if c in frames and c != name}
    return frames, callees, indirect


def worst_stack_path(
    root: str,
    frames: dict[str, int],
    callees: dict[str, set[str]],
    compiler_frames: dict[str, tuple[int, str]],
) -> tuple[int, list[str]]:
    """Largest sum of frames over the call paths from ``root``; a function's frame is the compiler's
    (``-fstack-usage``) when it has one, else its disassembly's. Returns (bytes, path)."""
    memo: dict[str, tuple[int, list[str]]] = {}

    def frame(name: str) -> int:
        return compiler_frames[name][0] if name in compiler_frames else frames.get(name, 0)

    def walk(name: str, active: frozenset) -> tuple[int, list[str]]:
        if name in memo:
            return memo[name]
        best = (0, [])
        for callee in sorted(callees.get(name, ())):
            if callee in active:
                continue
            depth, path = walk(callee, active | {callee})
            if depth > best[0]:
                best = (depth, path)
        memo[name] = (frame(name) + best[0], [name, *best[1]])
        return memo[name]

    return walk(root, frozenset({root}))
