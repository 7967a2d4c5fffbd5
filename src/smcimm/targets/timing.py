"""Cycles of an executed Thumb-2 instruction sequence on an in-order Cortex-M4F or Cortex-M7 pipeline.

QEMU executes instructions but does not time them. This module replays the executed sequence (each
instruction with its operands, and whether a branch was taken) through an in-order issue model: per
instruction class the cycles it holds the issue stage, the cycles until its result can be consumed,
the functional units it needs, and for the dual-issue Cortex-M7 which instructions may pair. Each
model is evaluated twice, an optimistic (``low``) and a pessimistic (``high``) reading of its sources,
so that a step's cycles are reported as a range.

Sources (docs/targets.md discusses each number and the limits):

* Cortex-M4: Cortex-M4 Technical Reference Manual (ARM DDI 0439B), section 3.3 "Processor instruction
  timings" and table 7-1 "FPU instruction set": LDR/STR 2 (1 when pipelined after another single
  load or store), LDM/STM/PUSH/POP 1+N, branches 1+P with P = 1..3, MUL 1, MLA 2, SDIV 2..12,
  VADD/VSUB/VMUL 1, VMLA/VFMA 3, VDIV/VSQRT 14, VLDR 2, VPUSH/VPOP/VLDM/VSTM 1+N, and one cycle
  more for a floating-point result consumed by the next instruction.
* Cortex-M7: GCC's pipeline description gcc/config/arm/cortex-m7.md and LLVM's scheduling model
  llvm/lib/Target/ARM/ARMScheduleM7.td (dual issue, two ALUs, one MAC, one FP pipe with two register
  ports, F32 latency 3, F64 add 3-4, mul 6-7, MAC 10-11, VDIV/VSQRT.F32 16, .F64 30-31).

Memory: the Cortex-M4 at 0 wait states (code in zero-wait memory or every fetch an ART hit), and
optionally behind a flash of ``wait_states`` through an STM32F4-class ART accelerator (64 lines of
128 bits, sequential prefetch) modelled by :class:`ArtFlash`; the Cortex-M7 from TCM or a hitting
I-cache and D-cache. Data loads are at 0 wait states on both.
"""

from __future__ import annotations

import functools
import itertools
import math
import re
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

__all__ = [
    "Instruction",
    "Decoded",
    "Timing",
    "Core",
    "ArtFlash",
    "CORES",
    "decode",
    "cycles",
    "parse_instruction",
]

_CONDITIONS = ("eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le")
_ALIASES = {"sb": "r9", "sl": "r10", "fp": "r11", "ip": "r12", "sp": "r13", "lr": "r14", "pc": "r15"}
_REGISTER = re.compile(r"\b(r1[0-5]|r[0-9]|[sd][0-9]{1,2}|sb|sl|fp|ip|sp|lr|pc|apsr_nzcv|fpscr)\b")
_LINE = re.compile(r"^0x([0-9a-f]+):\s+((?:[0-9a-f]{4} )+)\s*(\S+)\s*(.*?)\s*$")

# Base mnemonics by class; the decoder strips a flag-setting "s", a condition and the ".w"/".f32" part.
_KINDS = {
    "alu": (
        "add adc sub sbc rsb and orr orn eor bic mov mvn lsl lsr asr ror rrx neg adr movw movt ubfx sbfx "
        "bfi bfc uxtb uxth sxtb sxth clz rev rbit nop cmp cmn tst teq usat ssat uxtab uxtah sxtab sxtah"
    ),
    "mul": "mul",
    "mla": "mla mls",
    "mull": "umull smull umlal smlal",
    "div": "sdiv udiv",
    "load": "ldr ldrb ldrh ldrsb ldrsh ldrex",
    "store": "str strb strh strex",
    "load2": "ldrd",
    "store2": "strd",
    "ldm": "ldm ldmia ldmdb ldmfd pop",
    "stm": "stm stmia stmdb stmfd push",
    "branch": "b bl blx bx cbz cbnz tbb tbh",
    "vload": "vldr",
    "vstore": "vstr",
    "vldm": "vldm vldmia vldmdb vpop",
    "vstm": "vstm vstmia vstmdb vpush",
    "vmov": "vmov",
    "vmrs": "vmrs vmsr",
    "fadd": "vadd vsub vabs vneg vcvt vcvtr vcmp vcmpe vmaxnm vminnm vsel vrintz vrintr vrintm vrintp",
    "fmul": "vmul vnmul",
    "fmac": "vmla vmls vnmla vnmls",
    "ffma": "vfma vfms vfnma vfnms",
    "fdiv": "vdiv",
    "fsqrt": "vsqrt",
}
_BASE_KIND = {base: kind for kind, bases in _KINDS.items() for base in bases.split()}
_BASE_KIND.update({"it" + "".join(m): "it" for n in range(4) for m in itertools.product("te", repeat=n)})
_ACCUMULATING = {"mla", "mls", "umlal", "smlal", "movt", "bfi", "bfc"} | set(
    (_KINDS["fmac"] + " " + _KINDS["ffma"]).split()
)
# Two-operand forms of these (``adds r1, #1``, ``add ip, r5``) read their destination.
_READS_DEST_IF_TWO = set("add adc sub sbc rsb and orr orn eor bic lsl lsr asr ror mul".split())
_NO_DEST = {"cmp", "cmn", "tst", "teq", "vcmp", "vcmpe", "nop"}


@dataclass(frozen=True)
class Instruction:
    """One instruction as QEMU's ``-d in_asm`` prints it.

    Attributes
    ----------
    address : int
        Its address (bytes).
    size : int
        Its encoding's size, 2 or 4 bytes.
    mnemonic : str
        For example ``vmul.f32``, ``ldr.w``, ``vmoveq.f32``.
    operands : str
        For example ``s3, s1, s2``.
    """

    address: int
    size: int
    mnemonic: str
    operands: str


@dataclass(frozen=True)
class Decoded:
    """What the timing model needs of an instruction.

    Attributes
    ----------
    kind : str
        Class of the timing tables (a key of :attr:`Core.table`), ``64`` appended for double-precision
        floating-point data processing and transfers.
    dests, sources : tuple of str
        Registers written and read (``r0``..``r15``, ``s0``..``s31`` with ``dN`` as two of them,
        ``cpsr`` for the flags, ``fpscr``).
    address : tuple of str
        Sources that form a load or store address (needed a stage earlier on the Cortex-M7).
    accumulator : tuple of str
        Sources that are also destinations of a multiply-accumulate (read late on the Cortex-M7).
    words : int
        32-bit words moved by a multiple load or store (0 otherwise).
    branch : bool
        The instruction can change the pc (a branch, a pop or load of pc).
    """

    kind: str
    dests: tuple[str, ...]
    sources: tuple[str, ...]
    address: tuple[str, ...] = ()
    accumulator: tuple[str, ...] = ()
    words: int = 0
    branch: bool = False


@dataclass(frozen=True)
class Timing:
    """Timing of one instruction class; every pair is (low, high).

    Attributes
    ----------
    issue : (int, int)
        Cycles the instruction holds the issue stage (M4 TRM's cycle count; 1 on the M7 for most).
    latency : (int, int)
        Cycles from its issue until a dependent instruction may issue.
    per_word : float
        Extra issue cycles per 32-bit word moved (1 for the M4's 1+N, 0.5 on the M7's 64-bit bus).
    units : tuple of str
        Functional units used in the issue cycle (capacities in :attr:`Core.units`).
    busy : (int, int)
        Cycles the first unit stays busy (an iterative divider; 1: pipelined).
    single : bool
        Issues alone (no dual issue).
    slot0 : bool
        Must be the first instruction of its issue pair.
    """

    issue: tuple[int, int] = (1, 1)
    latency: tuple[int, int] = (1, 1)
    per_word: float = 0.0
    units: tuple[str, ...] = ()
    busy: tuple[int, int] = (1, 1)
    single: bool = False
    slot0: bool = False


@dataclass(frozen=True)
class Core:
    """An in-order issue model.

    Attributes
    ----------
    name : str
        ``cortex-m4`` or ``cortex-m7``.
    width : int
        Instructions issued per cycle at most.
    table : dict
        Instruction class (:attr:`Decoded.kind`) -> :class:`Timing`.
    units : dict
        Unit -> (low, high) capacity per cycle.
    taken_penalty : (int, int)
        Extra cycles after a taken branch (the M4's P; the M7's mispredict cost, 0 when predicted).
    pipelined_loads : (bool, bool)
        Whether a single load or store after another one takes one cycle (M4 TRM).
    address_early : int
        Cycles earlier a load or store needs its address registers (M7: at EX1).
    accumulator_late : dict
        Class -> cycles later a multiply-accumulate reads its accumulator (M7).
    sources : tuple of str
        Documents the numbers come from.
    """

    name: str
    width: int
    table: dict[str, Timing]
    units: dict[str, tuple[int, int]] = field(default_factory=dict)
    taken_penalty: tuple[int, int] = (1, 3)
    pipelined_loads: tuple[bool, bool] = (False, False)
    address_early: int = 0
    accumulator_late: dict[str, int] = field(default_factory=dict)
    sources: tuple[str, ...] = ()


def _fp(issue: tuple[int, int], busy: tuple[int, int] | None = None) -> Timing:
    """An M4 FPU data-processing class: its result one cycle later for the next instruction."""
    return Timing(issue, (issue[0] + 1, issue[1] + 1), units=("fpu",), busy=busy or issue)


_M4 = Core(
    "cortex-m4",
    1,
    {
        "alu": Timing(),
        "mul": Timing(),
        "mla": Timing((2, 2), (2, 2)),
        "mull": Timing(),
        "div": Timing((2, 12), (2, 12)),
        "load": Timing((2, 2), (2, 2)),
        "store": Timing((2, 2), (2, 2)),
        "load2": Timing((3, 3), (3, 3)),
        "store2": Timing((3, 3), (3, 3)),
        "ldm": Timing((1, 1), (2, 2), per_word=1),
        "stm": Timing((1, 1), (1, 1), per_word=1),
        "branch": Timing(),
        "it": Timing((0, 1), (0, 1)),
        "vload": Timing((2, 2), (2, 2)),
        "vstore": Timing((2, 2), (2, 2)),
        "vload64": Timing((3, 3), (3, 3)),
        "vstore64": Timing((3, 3), (3, 3)),
        "vldm": Timing((1, 1), (2, 2), per_word=1),
        "vstm": Timing((1, 1), (1, 1), per_word=1),
        "vmov": Timing((1, 1), (1, 2), units=("fpu",)),
        "vmov_pair": Timing((2, 2), (2, 2), units=("fpu",)),
        "vmrs": Timing(units=("fpu",)),
        "fadd": _fp((1, 1)),
        "fcmp": Timing(units=("fpu",)),
        "fmul": _fp((1, 1)),
        "fmac": _fp((3, 3)),
        "ffma": _fp((3, 3)),
        # VDIV/VSQRT: the TRM lets integer-only instructions after them complete while they run (low);
        # the high reading holds the pipeline for all 14 cycles.
        "fdiv": Timing((1, 14), (15, 15), units=("fpu",), busy=(14, 14)),
        "fsqrt": Timing((1, 14), (15, 15), units=("fpu",), busy=(14, 14)),
    },
    units={"fpu": (1, 1)},
    taken_penalty=(1, 3),
    pipelined_loads=(True, False),
    sources=(
        "Cortex-M4 Technical Reference Manual, ARM DDI 0439B: 3.3 Processor instruction timings",
        "Cortex-M4 Technical Reference Manual, ARM DDI 0439B: table 7-1 FPU instruction set",
    ),
)

_FP32 = ("fpu", "vport")
_FP64 = ("fpu", "vport", "vport")
_M7 = Core(
    "cortex-m7",
    2,
    {
        "alu": Timing((1, 1), (1, 2), units=("alu",)),
        "mul": Timing((1, 1), (2, 2), units=("mac",)),
        "mla": Timing((1, 1), (2, 2), units=("mac",)),
        "mull": Timing((1, 1), (2, 2), units=("mac",)),
        "div": Timing((4, 12), (4, 12), units=("alu",), single=True),
        "load": Timing((1, 1), (1, 2), units=("load",)),
        "store": Timing((1, 1), (1, 1), units=("store",)),
        "load2": Timing((1, 1), (2, 2), units=("load",), single=True),
        "store2": Timing((1, 1), (1, 1), units=("store",), single=True),
        "ldm": Timing((0, 0), (2, 2), per_word=0.5, units=("load",), single=True),
        "stm": Timing((0, 0), (1, 1), per_word=0.5, units=("store",), single=True),
        "branch": Timing((1, 1), (1, 1), units=("branch",)),
        "it": Timing((1, 1), (0, 0), units=("alu",)),
        "vload": Timing((1, 1), (1, 2), units=("load", "vport")),
        "vstore": Timing((1, 1), (1, 1), units=("store", "vport")),
        "vload64": Timing((1, 1), (2, 3), units=("load", "vport", "vport"), single=True),
        "vstore64": Timing((1, 1), (1, 1), units=("store", "vport", "vport"), single=True),
        "vldm": Timing((0, 0), (2, 3), per_word=0.5, units=("load",), single=True),
        "vstm": Timing((0, 0), (1, 1), per_word=0.5, units=("store",), single=True),
        "vmov": Timing((1, 1), (3, 3), units=("vport",)),
        "vmov64": Timing((1, 1), (3, 3), units=("vport", "vport"), slot0=True),
        "vmov_pair": Timing((1, 1), (1, 3), units=("vport", "vport"), single=True),
        "vmrs": Timing((1, 1), (1, 1), units=_FP32, single=True),
        "fadd": Timing((1, 1), (3, 3), units=_FP32),
        "fcmp": Timing((1, 1), (1, 3), units=_FP32),
        "fcmp64": Timing((1, 1), (1, 3), units=_FP64, slot0=True),
        "fmul": Timing((1, 1), (3, 3), units=_FP32),
        "fmac": Timing((1, 1), (6, 6), units=_FP32),
        "ffma": Timing((1, 1), (5, 6), units=_FP32),
        "fdiv": Timing((1, 1), (16, 16), units=_FP32, busy=(5, 16)),
        "fsqrt": Timing((1, 1), (16, 16), units=_FP32, busy=(5, 16)),
        "fadd64": Timing((1, 1), (3, 4), units=_FP64, slot0=True),
        "fmul64": Timing((1, 1), (6, 7), units=_FP64, busy=(1, 3), slot0=True),
        "fmac64": Timing((1, 1), (10, 11), units=_FP64, busy=(1, 4), slot0=True),
        "ffma64": Timing((1, 1), (10, 11), units=_FP64, busy=(1, 4), slot0=True),
        "fdiv64": Timing((1, 1), (30, 31), units=_FP64, busy=(4, 31), slot0=True),
        "fsqrt64": Timing((1, 1), (30, 31), units=_FP64, busy=(4, 31), slot0=True),
    },
    units={
        "alu": (2, 2),
        "mac": (1, 1),
        "load": (2, 1),
        "store": (1, 1),
        "branch": (1, 1),
        "fpu": (1, 1),
        "vport": (2, 2),
    },
    taken_penalty=(0, 6),
    address_early=1,
    accumulator_late={"fmac": 3, "ffma": 2, "fmac64": 3, "ffma64": 3, "mla": 1},
    sources=(
        "GCC gcc/config/arm/cortex-m7.md (pipeline description, -mtune=cortex-m7)",
        "LLVM llvm/lib/Target/ARM/ARMScheduleM7.td (CortexM7Model)",
    ),
)
# The M4's vmov of a d register (two words) and of two core registers take 2 cycles (TRM table 7-1).
_M4.table["vmov64"] = _M4.table["vmov_pair"]
for _kind in ("fadd", "fcmp", "fmul", "fmac", "ffma", "fdiv", "fsqrt"):
    # The FPv4-SP has no double-precision data processing; an F64 class never occurs in an M4F build.
    _M4.table[_kind + "64"] = _M4.table[_kind]

CORES: dict[str, Core] = {"cortex-m4": _M4, "cortex-m7": _M7}


class ArtFlash:
    """Instruction fetch from flash with ``wait_states`` through an ART-style accelerator.

    A 64-line cache of 16-byte lines (least recently used out) and a sequential prefetch: after a
    line arrives the next one is read, so that straight-line code streams at one line per
    ``wait_states + 1`` cycles; a fetch that neither hits nor finds its line prefetched (a taken
    branch to an uncached line) waits ``wait_states + 1`` cycles from its request.

    Parameters
    ----------
    wait_states : int
        Flash wait states (5 on an STM32F4 at 168 MHz and 2.7-3.6 V).
    lines, line_bytes : int
        Cache lines and their size (the STM32F4's ART: 64 x 128 bits).
    """

    def __init__(self, wait_states: int, lines: int = 64, line_bytes: int = 16):
        self.read = wait_states + 1
        self.lines, self.line_bytes = lines, line_bytes
        self.cache: OrderedDict[int, None] = OrderedDict()
        self.stream_line, self.stream_ready = -1, 0

    def ready(self, address: int, size: int, now: int) -> int:
        """Cycle at which the instruction at ``address`` is fetched, its fetch requested at ``now``."""
        available = 0
        for line in range(address // self.line_bytes, (address + size - 1) // self.line_bytes + 1):
            if line in self.cache:
                self.cache.move_to_end(line)
                arrived = 0
                if self.stream_line != line + 1 and line + 1 not in self.cache:
                    self.stream_line, self.stream_ready = line + 1, now + self.read
            else:
                arrived = self.stream_ready if line == self.stream_line else now + self.read
                self.cache[line] = None
                if len(self.cache) > self.lines:
                    self.cache.popitem(last=False)
                self.stream_line, self.stream_ready = line + 1, max(arrived, now) + self.read
            available = max(available, arrived)
        return available


def parse_instruction(line: str) -> Instruction | None:
    """An instruction line of QEMU's ``-d in_asm`` output (``0x000031b4:  f8df c088  ldr.w  ip, [pc,
    #0x88]``), or None for any other line."""
    match = _LINE.match(line)
    if match is None:
        return None
    size = 2 * len(match.group(2).split())
    return Instruction(int(match.group(1), 16), size, match.group(3), match.group(4))


def _registers(text: str) -> list[str]:
    """Registers named in ``text`` in order, a range ``s16-s19`` expanded, ``dN`` as ``s2N, s2N+1``."""
    names: list[str] = []
    text = re.sub(
        r"\b([rsd])(\d+)-[rsd]?(\d+)\b",
        lambda m: ", ".join(f"{m.group(1)}{i}" for i in range(int(m.group(2)), int(m.group(3)) + 1)),
        text,
    )
    for token in _REGISTER.findall(text):
        token = _ALIASES.get(token, token)
        if token == "apsr_nzcv":
            names.append("cpsr")
        elif token[0] == "d":
            n = int(token[1:])
            names += [f"s{2 * n}", f"s{2 * n + 1}"] if n < 16 else [token]
        else:
            names.append(token)
    return names


def _split_mnemonic(mnemonic: str) -> tuple[str, bool, bool, str]:
    """(base, sets flags, conditional, data type) of a mnemonic such as ``addseq``, ``vmoveq.f32``."""
    core, _, dtype = mnemonic.partition(".")
    if core in _BASE_KIND:
        return core, False, False, dtype
    if core.endswith("s") and _BASE_KIND.get(core[:-1], "branch") != "branch":
        return core[:-1], True, False, dtype
    conditional = core[-2:] in _CONDITIONS and core[:-2] != ""
    stem = core[:-2] if conditional else core
    if stem in _BASE_KIND:
        return stem, False, conditional, dtype
    if stem.endswith("s") and _BASE_KIND.get(stem[:-1], "branch") != "branch":
        return stem[:-1], True, conditional, dtype
    return core, False, False, dtype


@functools.cache
def decode(mnemonic: str, operands: str) -> Decoded:
    """Class and register operands of one instruction (see :class:`Decoded`); unknown mnemonics are
    timed as one-cycle ALU instructions reading and writing their registers."""
    base, sets_flags, conditional, dtype = _split_mnemonic(mnemonic)
    kind = _BASE_KIND.get(base, "alu")
    outside, _, rest = operands.partition("[")
    inside, _, after = rest.partition("]")
    regs = _registers(operands)
    double = "f64" in dtype or re.search(r"\bd\d", operands) is not None
    dests: list[str] = []
    sources: list[str] = []
    address: list[str] = []
    words = 0
    branch = False
    writeback = "!" in operands or (after.strip().startswith(",") and rest != "")
    if kind in ("load", "load2", "vload"):
        dests = _registers(outside)
        address = _registers(inside)
        sources = list(address)
        if writeback:
            dests += address[:1]
        branch = "r15" in dests
        if kind == "vload" and len(dests) == 2:
            kind = "vload64"
    elif kind in ("store", "store2", "vstore"):
        address = _registers(inside)
        sources = _registers(outside) + address
        if writeback:
            dests = address[:1]
        if kind == "vstore" and len(_registers(outside)) == 2:
            kind = "vstore64"
    elif kind in ("ldm", "stm", "vldm", "vstm"):
        listed = _registers(operands[operands.find("{") :]) if "{" in operands else []
        base_regs = [] if base in ("pop", "push", "vpop", "vpush") else _registers(operands.split("{")[0])
        base_reg = base_regs[:1] or ["r13"]
        words = len(listed)
        address = base_reg
        if kind in ("ldm", "vldm"):
            dests = listed + (base_reg if writeback or base in ("pop", "vpop") else [])
            sources = base_reg
            branch = "r15" in listed
        else:
            sources = listed + base_reg
            dests = base_reg if writeback or base in ("push", "vpush") else []
    elif kind == "branch":
        branch = True
        sources = regs
        if base in ("bl", "blx"):
            dests = ["r14"]
    elif kind == "it":
        sources = ["cpsr"]
    elif kind == "vmrs":
        if base == "vmrs":
            dests, sources = regs[:1], ["fpscr"]
        else:
            dests, sources = ["fpscr"], regs[1:]
    elif kind == "vmov":
        cores = [r for r in regs if r.startswith("r")]
        if len(cores) >= 2:
            kind = "vmov_pair"
            dests = regs[:2] if regs[0].startswith("r") else [r for r in regs if r.startswith("s")]
            sources = [r for r in regs if r not in dests]
        else:
            dests, sources = regs[:1], regs[1:]
            if re.search(r"\bd\d", operands) or "f64" in dtype:
                kind = "vmov64"
                dests = [r for r in regs[:2] if r.startswith("s")] if regs[:1] else []
                sources = [r for r in regs if r not in dests]
    elif kind == "mull":
        dests, sources = regs[:2], regs[2:] + (regs[:2] if base in ("umlal", "smlal") else [])
    elif base in _NO_DEST:
        sources = regs
        dests = ["fpscr"] if base.startswith("v") else ["cpsr"]
        if base.startswith("v"):
            kind = "fcmp64" if double else "fcmp"
    else:
        width = 2 if (re.match(r"\s*d\d", operands) and kind[0] == "f") else 1
        dests, sources = regs[:width], regs[width:]
        if base in _READS_DEST_IF_TWO and operands.count(",") == 1:
            sources = regs
        if kind in ("fadd", "fmul", "fmac", "ffma", "fdiv", "fsqrt") and double:
            kind += "64"
    accumulator: list[str] = []
    if base in _ACCUMULATING:
        accumulator = list(dests)
        sources = sources + [r for r in dests if r not in sources]
    if sets_flags and base not in _NO_DEST:
        dests = [*dests, "cpsr"]
    if conditional:
        sources = [*sources, "cpsr"]
    if "r15" in dests and kind not in ("ldm", "load"):
        branch = True
    dests = [r for r in dests if r != "r15"]
    return Decoded(
        kind,
        tuple(dict.fromkeys(dests)),
        tuple(dict.fromkeys(sources)),
        tuple(address),
        tuple(accumulator),
        words,
        branch,
    )


def cycles(
    sequence: Iterable[tuple[Instruction, bool]],
    core: Core,
    bound: int,
    fetch: ArtFlash | None = None,
) -> int:
    """Cycles from the issue of the first instruction of ``sequence`` to the issue stage's release
    after the last, the pipeline empty at the start.

    Parameters
    ----------
    sequence : iterable of (Instruction, bool)
        The executed instructions in order, each with whether it changed the flow (a taken branch).
    core : Core
        Timing model (:data:`CORES`).
    bound : {0, 1}
        0: the optimistic (low) reading of every (low, high) pair, 1: the pessimistic one.
    fetch : ArtFlash or None
        Instruction fetch from flash (a fresh object per sequence); None: zero-wait fetch.

    Returns
    -------
    int
        Cycles.
    """
    ready: dict[str, int] = {}
    unit_free: dict[str, int] = {}
    capacity = {unit: pair[bound] for unit, pair in core.units.items()}
    group_cycle, group_count, group_units, group_open = 0, 0, {}, False
    next_issue = 0
    previous_single_memory, previous_dests = False, ()
    redirect = None  # cycle a taken branch requests its target's fetch
    for instruction, taken in sequence:
        d = decode(instruction.mnemonic, instruction.operands)
        timing = core.table[d.kind]
        issue = timing.issue[bound] + math.ceil(timing.per_word * d.words)
        single_memory = d.kind in ("load", "store", "vload", "vstore")
        if (
            core.pipelined_loads[bound]
            and single_memory
            and previous_single_memory
            and not set(d.address) & set(previous_dests)
        ):
            issue = max(1, issue - 1)
        earliest = 0
        late = core.accumulator_late.get(d.kind, 0)
        for reg in d.sources:
            need = ready.get(reg, 0)
            if reg in d.address:
                need += core.address_early
            elif reg in d.accumulator:
                need -= late
            earliest = max(earliest, need)
        if timing.units:
            earliest = max(earliest, unit_free.get(timing.units[0], 0))
        if fetch is not None:
            request = redirect if redirect is not None else next_issue
            earliest = max(earliest, fetch.ready(instruction.address, instruction.size, request))
            redirect = None
        uses: dict[str, int] = {}
        for unit in timing.units:
            uses[unit] = uses.get(unit, 0) + 1
        pairs = (
            group_open
            and group_count < core.width
            and earliest <= group_cycle
            and not timing.single
            and not timing.slot0
            and all(group_units.get(u, 0) + n <= capacity[u] for u, n in uses.items())
        )
        if pairs:
            start = group_cycle
            group_count += 1
            for unit, n in uses.items():
                group_units[unit] = group_units.get(unit, 0) + n
        else:
            start = max(earliest, next_issue)
            group_cycle, group_count, group_units = start, 1, uses
        group_open = core.width > 1 and issue <= 1 and not timing.single
        # the next group starts after this instruction's issue cycles (a folded IT on the M4: none)
        next_issue = max(next_issue, start + max(issue, 1 if core.width > 1 or issue else 0))
        if timing.units and timing.busy[bound] > 1:
            unit_free[timing.units[0]] = start + timing.busy[bound]
        # a multiple load's last register arrives when its issue ends
        latency = max(timing.latency[bound], issue) if d.kind in ("ldm", "vldm") else timing.latency[bound]
        for reg in d.dests:
            ready[reg] = start + latency
        if d.branch and taken:
            next_issue = max(next_issue, start + max(issue, 1) + core.taken_penalty[bound])
            group_open = False
            redirect = start + max(issue, 1)
        previous_single_memory, previous_dests = single_memory, d.dests
    return next_issue


def sequence_of(lines: Sequence[str], taken: Sequence[bool] | None = None) -> list[tuple[Instruction, bool]]:
    """Hand-written assembly as a sequence for :func:`cycles`: lines ``mnemonic operands``, laid out
    4 bytes apart from address 0; ``taken`` marks taken branches (default: none)."""
    out = []
    for i, text in enumerate(lines):
        mnemonic, _, operands = text.strip().partition(" ")
        out.append((Instruction(4 * i, 4, mnemonic, operands.strip()), bool(taken and taken[i])))
    return out
