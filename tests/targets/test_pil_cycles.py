"""Cycles of the PIL run (smcimm.targets.pil_cycles): the distinct paths' timings mapped onto the steps,
and the objdump form of a path timed exactly as the ``target`` command times QEMU's trace of it.

The mapping and the disassembly's form are quick; the comparison with the trace needs arm-none-eabi-gcc,
newlib and qemu-system-arm (skipped without them outside CI, failing in CI) and is slow."""

from __future__ import annotations

import dataclasses
import os
import subprocess

import numpy as np
import pytest

from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, load_scenario
from smcimm.targets import BOARDS, pil_cycles, qemu, timing
from smcimm.targets import pil as pil_module
from smcimm.targets.build import TargetError, ToolchainMissingError, api_files, find_toolchain
from smcimm.targets.run import cycle_readings

#: Condition suffixes of an instruction in an IT block.
CONDITIONS = set("eq ne cs hs cc lo mi pl vs vc hi ls ge lt gt le".split())


@pytest.fixture(scope="module")
def toolchain():
    try:
        return find_toolchain()
    except ToolchainMissingError as exc:
        if os.environ.get("CI"):
            pytest.fail(f"CI without the toolchain: {exc}")
        pytest.skip(str(exc))


def _instruction(address: int, size: int, text: str) -> timing.Instruction:
    mnemonic, _, operands = text.partition(" ")
    return timing.Instruction(address, size, mnemonic, operands.strip())


def test_each_step_gets_its_paths_cycles(tmp_path):
    """A hand-made instructions.npz: two SMC-IMM paths (one held), one SMC path; the statistics are of
    the steps, so a path taken by most steps weighs as many times."""
    # path 0: mov; add; bx (3 cycles, the return taken); path 1: the same through a vdiv; path 2: mov; bx
    code = {
        0x100: _instruction(0x100, 2, "mov r0, r1"),
        0x102: _instruction(0x102, 2, "adds r0, #1"),
        0x104: _instruction(0x104, 2, "bx lr"),
        0x200: _instruction(0x200, 4, "vdiv.f32 s0, s1, s2"),
        0x204: _instruction(0x204, 4, "vadd.f32 s0, s0, s1"),
        0x208: _instruction(0x208, 2, "bx lr"),
    }
    blocks = [
        np.array([[0x100, 3]], np.uint32),
        np.array([[0x200, 3]], np.uint32),
        np.array([[0x100, 1], [0x104, 1]], np.uint32),  # mov, then a jump to the bx
    ]
    paths = np.array([[1, 2], [0, 2], [0, 2], [0, 2], [1, 2]], np.uint32)
    offsets = np.cumsum([0, *(len(b) for b in blocks)])
    np.savez(
        tmp_path / "instructions.npz",
        instructions=np.zeros((5, 2), np.uint32),
        paths=paths,
        path_blocks_offsets=offsets,
        path_blocks=np.concatenate(blocks),
    )
    _, loaded_paths, loaded_blocks = pil_module.load_instructions(tmp_path / "instructions.npz")
    timed = pil_cycles.time_paths(loaded_blocks, code, BOARDS["cortex-m4f"])
    core = timing.CORES["cortex-m4"]
    for path, cycles in zip(pil_cycles.path_sequences(loaded_blocks, code), timed):
        assert cycles["low"] == timing.cycles(path, core, 0) and cycles["high"] == timing.cycles(
            path, core, 1
        )
        assert cycles["low"] <= cycles["high"] and cycles["flash_low"] >= cycles["low"]
    assert timed[1]["high"] > timed[0]["high"] + 10  # the VDIV's 14 cycles
    # path 2's mov does not fall through to 0x102: a taken branch, dearer than path 0's straight line
    assert [taken for _, taken in pil_cycles.path_sequences(loaded_blocks, code)[2]] == [True, True]
    kinds = np.array(["smc_imm_first", "smc_imm_valid", "smc_imm_valid", "smc_imm_held", "smc_imm_valid"])
    stats = pil_cycles.cycle_statistics(loaded_paths, kinds, timed)
    valid = stats["smc_imm_valid"]["high"]
    assert valid["steps"] == 3 and valid["max"] == timed[1]["high"] and valid["min"] == timed[0]["high"]
    assert valid["mean"] == pytest.approx((2 * timed[0]["high"] + timed[1]["high"]) / 3)
    assert stats["smc_imm_first"]["low"]["max"] == timed[1]["low"]
    assert stats["smc_imm_held"]["high"]["steps"] == 1 and stats["smc"]["high"]["steps"] == 5
    assert stats["smc"]["flash_high"]["max"] == timed[2]["flash_high"]
    overflow = loaded_paths.copy()
    overflow[2, 0] = 0xFFFFFFFF
    with pytest.raises(TargetError, match="more blocks"):
        pil_cycles.cycle_statistics(overflow, kinds, timed)


def test_limits_on_the_worst_valid_step_at_the_default_precision_only():
    code = {0x100: _instruction(0x100, 2, "mov r0, r1"), 0x102: _instruction(0x102, 2, "bx lr")}
    blocks = [np.array([[0x100, 2]], np.uint32)]
    board = BOARDS["cortex-m4f"]
    paths = np.zeros((3, 2), np.uint32)
    kinds = np.array(["smc_imm_first", "smc_imm_valid", "smc_imm_valid"])
    block = pil_cycles.pil_cycles(board, code, paths, blocks, kinds, 1e-4, "single")
    high = block["cycles_per_step"]["smc_imm_valid"]["high"]["max"]
    assert block["step_cycles_range"][1] == high and block["limits"]["cycles_smc_imm_valid"]["met"]
    assert block["budget_fraction"] == pytest.approx(high / board.clock_hz / 1e-4)
    assert set(block["limits"]) == {"cycles_smc_imm_valid", "budget_fraction"}  # no stack nor text
    assert pil_cycles.pil_cycles(board, code, paths, blocks, kinds, 1e-4, "double")["limits"] == {}
    # the first step alone: nothing to check
    first = pil_cycles.pil_cycles(board, code, paths[:1], blocks, kinds[:1], 1e-4, "single")
    assert first["step_cycles_range"] is None and first["limits"] == {}


def test_objdump_operands_are_read_as_qemus():
    assert pil_cycles._qemu_form("r0, 326c <smcimm_f32_imm_step+0x70>") == "r0, 326c"
    assert pil_cycles._qemu_form("r7, [r0, #488]\t@ 0x1e8") == "r7, [r0, #488]"
    assert pil_cycles._qemu_form("APSR_nzcv, fpscr") == "apsr_nzcv, fpscr"
    # registers and their ranges decode alike in objdump's form and QEMU's
    assert timing.decode("vpush", "{d8-d9}") == timing.decode("vpush", "{d8, d9}")


@pytest.mark.slow
@pytest.mark.parametrize("board_name", sorted(BOARDS))
def test_pil_cycles_equal_the_target_commands_timing_of_the_same_run(
    board_name, toolchain, tmp_path, monkeypatch
):
    """The PIL driver run twice on the same inputs, with the plugin and traced as the ``target`` command
    traces (QEMU's in_asm of every executed block between the markers): the same paths step by step,
    the same instructions after decoding, and the same cycles in every reading."""
    board = BOARDS[board_name]
    api = api_files(board.precision)
    steps = 200
    scenario = load_scenario(DEFAULT_SCENARIO_FILE)
    header, records, _ = pil_module.pil_inputs(scenario, 0, board.precision, steps)
    (tmp_path / "pil_in.bin").write_bytes(header + records.tobytes())
    elf = pil_module.build_driver(board, api, toolchain, tmp_path, "-O2", 1, False)
    plugin, problem = pil_module.build_plugin(tmp_path)
    assert problem is None
    pil_module.run_driver(board, elf, tmp_path, pil_module.plugin_argument(plugin, toolchain, elf, tmp_path))
    paths = np.fromfile(tmp_path / "counts.bin", dtype="<u4").reshape(-1, 2)[:, 1]
    path_blocks = pil_module.read_paths(tmp_path / "paths.bin")
    code = pil_cycles.disassemble(toolchain["arm-none-eabi-objdump"], elf)
    timed = pil_cycles.time_paths(path_blocks, code, board)

    nm = toolchain["arm-none-eabi-gcc"].replace("gcc", "nm")
    symbols = {
        f[3]: (int(f[0], 16) & ~1, int(f[1], 16))
        for f in (
            line.split()
            for line in subprocess.run(
                [nm, "-S", str(elf)], capture_output=True, text=True
            ).stdout.splitlines()
        )
        if len(f) == 4
    }
    low = min(address for address, _ in symbols.values())
    high = max(address + size for address, size in symbols.values())
    traced: list[tuple[int, ...]] = []
    monkeypatch.chdir(tmp_path)  # the driver's semihosting files are relative to QEMU's directory
    _, blocks = qemu.trace_marked_steps(
        board,
        elf,
        [(low, high - low)],
        symbols["drv_mark_begin"][0],
        symbols["drv_mark_end"][0],
        traced.append,
        tmp_path,
    )
    assert len(traced) == len(paths) == 2 * steps
    # the plugin's blocks are shorter where its instrumentation fills a translation's op buffer: the
    # same instructions, cut elsewhere (a cut that falls through is no taken branch)
    core = timing.CORES[board.core]
    ours = pil_cycles.path_sequences(path_blocks, code)
    sequences = {path: blocks.sequence(path) for path in set(traced)}
    for p, path in zip(paths.tolist(), traced):
        assert [(i.address, i.size, t) for i, t in ours[p]] == [
            (i.address, i.size, t) for i, t in sequences[path]
        ]
    for p in sorted(set(paths.tolist())):
        theirs = sequences[traced[paths.tolist().index(p)]]
        for (mine, _), (qemus, _) in zip(ours[p], theirs):
            # objdump's aliases (vstmdb sp!, {...}) decode as QEMU's (vpush {...})
            decoded, reference = (timing.decode(i.mnemonic, i.operands) for i in (mine, qemus))
            if decoded != reference:
                # QEMU's disassembler prints some instructions of an IT block without their condition
                # (objdump: vmovhi.f32, cmpne; QEMU: vmov.f32, cmp); the condition adds the flags as a
                # source, which the IT before it has already waited for
                core_name, dot, dtype = mine.mnemonic.partition(".")
                assert core_name[-2:] in CONDITIONS and core_name[:-2] + dot + dtype == qemus.mnemonic
                decoded = dataclasses.replace(
                    decoded, sources=tuple(r for r in decoded.sources if r != "cpsr")
                )
            assert decoded == reference, (mine, qemus)
        for name, (bound, ws) in cycle_readings(board).items():
            fetch = timing.ArtFlash(ws) if ws is not None else None
            assert timed[p][name] == timing.cycles(theirs, core, bound, fetch)
