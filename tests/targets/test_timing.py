"""The cycle model (smcimm.targets.timing) on hand-written instruction sequences whose cycles the
Cortex-M4 TRM (DDI 0439B) and the Cortex-M7 scheduling models (GCC cortex-m7.md, LLVM
ARMScheduleM7.td) give; no toolchain needed."""

from __future__ import annotations

import pytest

from smcimm.targets.qemu import TracedBlocks
from smcimm.targets.timing import CORES, ArtFlash, Instruction, cycles, decode, sequence_of

M4, M7 = CORES["cortex-m4"], CORES["cortex-m7"]
LOW, HIGH = 0, 1


def per_instruction(body: list[str], core, bound: int, n: int = 8) -> float:
    """Cycles each further repetition of ``body`` adds in steady state (start-up and drain cancel)."""
    return (cycles(sequence_of(body * (2 * n)), core, bound) - cycles(sequence_of(body * n), core, bound)) / (
        n * len(body)
    )


@pytest.mark.parametrize(
    ("body", "low", "high"),
    [
        # TRM table 7-1: VDIV 14; its result one cycle later for a dependent instruction
        (["vdiv.f32 s0, s0, s1"], 15, 15),
        ([f"vdiv.f32 s{i}, s20, s21" for i in range(4)], 14, 14),
        # VMLA 3, +1 when the next instruction accumulates into its result
        (["vmla.f32 s0, s1, s2"], 4, 4),
        ([f"vmla.f32 s{i}, s20, s21" for i in range(4)], 3, 3),
        (["vadd.f32 s0, s0, s1"], 2, 2),
        ([f"vadd.f32 s{i}, s20, s21" for i in range(4)], 1, 1),
        (["vsqrt.f32 s0, s0"], 15, 15),
        # 3.3: LDR 2, 1 when pipelined after another load; a pointer chase cannot pipeline
        ([f"ldr r{i}, [r11, #{4 * i}]" for i in range(4)], 1, 2),
        (["ldr r0, [r0]"], 2, 2),
        (["vldr s0, [r1]", "vldr s1, [r1, #4]"], 1, 2),
        (["push {r4, r5, r6, r7, lr}"], 6, 6),
        (["vpush {d8, d9}"], 5, 5),
        (["mla r0, r1, r2, r0"], 2, 2),
        (["mul r0, r1, r2"], 1, 1),
    ],
)
def test_cortex_m4_trm_cycles(body, low, high):
    assert per_instruction(body, M4, LOW) == low
    assert per_instruction(body, M4, HIGH) == high


def test_cortex_m4_branches_cost_one_plus_p():
    taken = sequence_of(["b #0x100"], [True])
    not_taken = sequence_of(["bne #0x100"], [False])
    assert (cycles(taken, M4, LOW), cycles(taken, M4, HIGH)) == (2, 4)  # P = 1..3
    assert (cycles(not_taken, M4, LOW), cycles(not_taken, M4, HIGH)) == (1, 1)
    pop = sequence_of(["pop {r4, r5, pc}"], [True])
    assert (cycles(pop, M4, LOW), cycles(pop, M4, HIGH)) == (5, 7)  # 1 + N + P


def test_cortex_m4_integer_work_overlaps_vdiv_in_the_low_reading():
    body = ["vdiv.f32 s0, s1, s2", *[f"add r{i}, r8, #1" for i in range(6)], "vadd.f32 s3, s0, s0"]
    # low: the adds run under the division, the vadd waits for its result (14 + 1)
    assert cycles(sequence_of(body), M4, LOW) == 15 + 1
    # high: the division holds the pipeline
    assert cycles(sequence_of(body), M4, HIGH) == 14 + 6 + 1


@pytest.mark.parametrize(
    ("body", "low", "high"),
    [
        # FP pipeline latency 3 (both models), one FP instruction per cycle
        (["vadd.f32 s0, s0, s1"], 3, 3),
        ([f"vadd.f32 s{i}, s20, s21" for i in range(4)], 1, 1),
        # chained single-precision MAC: latency 6, the accumulator read 3 cycles late (LLVM)
        (["vmla.f32 s0, s1, s2"], 3, 3),
        # F64: add 3 (GCC) .. 4 (LLVM), multiply 6 .. 7, divide 30 .. 31
        (["vadd.f64 d0, d0, d1"], 3, 4),
        (["vmul.f64 d0, d0, d1"], 6, 7),
        (["vdiv.f64 d0, d0, d1"], 30, 31),
        (["vdiv.f32 s0, s0, s1"], 16, 16),
        # independent F64 multiplies: the FP pipe busy 1 (LLVM) .. 3 (GCC) cycles each
        ([f"vmul.f64 d{i}, d10, d11" for i in range(4)], 1, 3),
        # two ALUs: independent integer instructions dual-issue
        ([f"add r{i}, r8, #1" for i in range(4)], 0.5, 0.5),
        # one load/store unit in GCC's model, two load pipes in LLVM's
        ([f"ldr r{i}, [r11, #{4 * i}]" for i in range(4)], 0.5, 1),
    ],
)
def test_cortex_m7_scheduling_models(body, low, high):
    assert per_instruction(body, M7, LOW) == low
    assert per_instruction(body, M7, HIGH) == high


def test_cortex_m7_f64_does_not_pair_with_another_fp_register_transfer():
    # an F64 operation takes both FP register ports: an F32 vldr cannot issue beside it, an add can
    with_fp = ["vadd.f64 d0, d1, d2", "vldr s8, [r0]"]
    with_int = ["vadd.f64 d0, d1, d2", "add r1, r2, #1"]
    assert per_instruction(with_fp, M7, LOW) == 1
    assert per_instruction(with_int, M7, LOW) == 0.5


def test_art_flash_streams_one_line_per_wait_states_plus_one():
    # straight-line 32-bit instructions: 4 per 16-byte line, a line every 6 cycles at 5 wait states
    body = [Instruction(4 * i, 4, "add", f"r{i % 8}, r9, #1") for i in range(64)]
    sequence = [(instruction, False) for instruction in body]
    assert cycles(sequence, M4, LOW, ArtFlash(5)) == pytest.approx(6 * 16, abs=6)
    # the same code again: every line in the 64-line cache, 1 cycle per instruction
    flash = ArtFlash(5)
    first = cycles(sequence, M4, LOW, flash)
    assert cycles(sequence * 2, M4, LOW, ArtFlash(5)) - first == 64
    assert cycles(sequence, M4, LOW) == 64  # 0 wait states


@pytest.mark.parametrize(
    ("mnemonic", "operands", "kind", "dests", "sources"),
    [
        ("adds", "r1, #1", "alu", ("r1", "cpsr"), ("r1",)),
        ("bls", "#0x37a0", "branch", (), ("cpsr",)),
        ("vmoveq.f32", "s2, s8", "vmov", ("s2",), ("s8", "cpsr")),
        ("vmrs", "apsr_nzcv, fpscr", "vmrs", ("cpsr",), ("fpscr",)),
        ("ldr", "r4, [sp], #4", "load", ("r4", "r13"), ("r13",)),
        ("vldr", "d8, [r0, #8]", "vload64", ("s16", "s17"), ("r0",)),
        ("vmov", "r0, r1, d0", "vmov_pair", ("r0", "r1"), ("s0", "s1")),
        ("vfma.f32", "s15, s0, s14", "ffma", ("s15",), ("s0", "s14", "s15")),
        ("vmul.f64", "d0, d1, d2", "fmul64", ("s0", "s1"), ("s2", "s3", "s4", "s5")),
        ("vcmpe.f32", "s11, #0", "fcmp", ("fpscr",), ("s11",)),
        ("teq", "r0, r1", "alu", ("cpsr",), ("r0", "r1")),
    ],
)
def test_decode(mnemonic, operands, kind, dests, sources):
    decoded = decode(mnemonic, operands)
    assert (decoded.kind, decoded.dests, decoded.sources) == (kind, dests, sources)


def test_pop_of_pc_is_a_branch_with_its_words():
    decoded = decode("pop", "{r3, r4, r5, pc}")
    assert decoded.branch and decoded.words == 4 and "r13" in decoded.dests


LOG = """----------------
IN: drv_mark_begin
0x00000100:  4770       bx       lr

Trace 0: 0x7f00 [00800408/00000100/00000010/ff000200] drv_mark_begin
----------------
IN: step
0x00000200:  2800       cmp      r0, #0
0x00000202:  d001       beq      #0x208

Trace 0: 0x7f01 [00800408/00000200/00000010/ff000200] step
----------------
IN: step
0x00000208:  ee20 0a01  vmul.f32 s0, s0, s2
0x0000020c:  4770       bx       lr

Trace 0: 0x7f02 [00800408/00000208/00000010/ff000200] step
----------------
IN: drv_mark_end
0x00000300:  4770       bx       lr

Trace 0: 0x7f03 [00800408/00000300/00000010/ff000200] drv_mark_end
Trace 0: 0x7f00 [00800408/00000100/00000010/ff000200] drv_mark_begin
Trace 0: 0x7f01 [00800408/00000200/00000010/ff000200] step
Trace 0: 0x7f03 [00800408/00000300/00000010/ff000200] drv_mark_end
"""


def test_trace_log_gives_each_steps_blocks_and_taken_branches():
    blocks, paths = TracedBlocks(), []
    blocks.read(LOG.splitlines(keepends=True), 0x100, 0x300, paths.append)
    assert paths == [(0x200, 0x208), (0x200,)]
    first = blocks.sequence(paths[0])
    assert [i.mnemonic for i, _ in first] == ["cmp", "beq", "vmul.f32", "bx"]
    assert [taken for _, taken in first] == [False, True, False, True]  # beq went to 0x208
    assert blocks.blocks[0x208][0] == "step"
