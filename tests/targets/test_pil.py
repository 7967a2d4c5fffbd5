"""Processor in the loop (python -m smcimm pil BOARD): the scenario's run with the firmware step on
QEMU, compared bit for bit with the host backend of the same precision, per-step instructions from
the TCG plugin.

The runs need arm-none-eabi-gcc, newlib and qemu-system-arm (skipped without them outside CI, failing
in CI, as tests/targets/test_targets_qemu.py) and are slow (a build and a QEMU run each); the argument
errors and the helpers are quick."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import smcimm.sim.simulate as simulate_module
from smcimm.cli.main import main
from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, load_scenario
from smcimm.targets import BOARDS, INSTALL_HINT
from smcimm.targets import pil as pil_module
from smcimm.targets.build import ToolchainMissingError, api_files, find_toolchain
from smcimm.targets.qemu import count_marked_instructions, run_qemu
from tests.conftest import REPOSITORY

#: A short run: 2,000 steps (0.2 s of the experiment) cover the first step, valid steps and the
#: start of the closed loop's transients; the whole horizon is the command's default.
STEPS = 2000


@pytest.fixture(scope="module")
def toolchain():
    try:
        find_toolchain()
    except ToolchainMissingError as exc:
        if os.environ.get("CI"):
            pytest.fail(f"CI without the toolchain: {exc}")
        pytest.skip(str(exc))


# ---------------------------------------------------------------- argument errors (no toolchain)


@pytest.mark.parametrize(
    "argv,expected",
    [
        (["pil", "cortex-m0"], "argument board: invalid choice"),
        (["pil", "cortex-m4f", "--steps", "0"], "argument --steps: expected an integer >= 1"),
        (["pil", "cortex-m4f", "--steps", "x"], "argument --steps: expected an integer >= 1"),
        (["pil", "cortex-m4f", "--block", "0"], "argument --block: expected an integer >= 1"),
        (["pil", "cortex-m4f", "--seed", "-1"], "argument --seed: expected an integer >= 0"),
        (["pil", "cortex-m7", "--exp", "fast"], "argument --exp: invalid choice"),
        (["pil", "cortex-m7", "--precision", "half"], "argument --precision: invalid choice"),
    ],
)
def test_usage_errors_are_one_line_and_exit_2(argv, expected, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("smcimm pil: error: ") and expected in err, err


def test_steps_beyond_the_horizon_one_line_and_nothing_written(tmp_path, capsys):
    out = tmp_path / "out"
    horizon = load_scenario(DEFAULT_SCENARIO_FILE).time.steps
    assert main(["pil", "cortex-m4f", "--steps", str(horizon + 1), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"smcimm pil: error: --steps {horizon + 1}"), err
    assert "time.steps" in err and not out.exists()


def test_out_that_is_a_file_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "F").write_text("")
    assert main(["pil", "cortex-m4f", "--out", str(tmp_path / "F")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("smcimm pil: error: --out "), err


def test_bad_scenario_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n")
    assert main(["pil", "cortex-m4f", "--scenario", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("smcimm pil: error: ") and str(bad) in err, err
    assert not (tmp_path / "out").exists()


def test_without_the_toolchain_one_line_and_exit_2(tmp_path):
    empty = tmp_path / "bin"
    empty.mkdir()
    env = {**os.environ, "PATH": str(empty)}  # the interpreter by its full path, no tool on PATH
    done = subprocess.run(
        [sys.executable, "-m", "smcimm", "pil", "cortex-m4f", "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPOSITORY,
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and INSTALL_HINT in lines[0], done.stderr
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------- helpers (no toolchain)


def test_compare_runs_is_bitwise():
    n = 4
    target = {
        "smc_u": np.array([1.0, 2.0, 3.0, 4.0]),
        "smc_imm_mu": np.ones((n, 3)) / 3,
        "smc_imm_skipped": np.zeros(n, dtype=bool),
    }
    host = {key: value.copy() for key, value in target.items()}
    assert pil_module.compare_runs(target, host)["bit_identical"]
    host["smc_imm_mu"][2, 1] = np.nextafter(host["smc_imm_mu"][2, 1], 1.0)  # one ulp
    result = pil_module.compare_runs(target, host)
    assert not result["bit_identical"] and result["first_differing_step"] == 2
    assert 0 < result["max_abs_difference"]["smc_imm_mu"] < 1e-16
    zero = {"smc_u": np.array([0.0]), "smc_imm_mu": np.zeros((1, 3)), "smc_imm_skipped": np.zeros(1, bool)}
    signed = {**zero, "smc_u": np.array([-0.0])}
    assert not pil_module.compare_runs(zero, signed)["bit_identical"]  # the same bits, not only ==


def test_instruction_statistics_per_kind():
    counts = np.array([[200, 10], [1000, 11], [1010, 12], [900, 10]], dtype=np.uint32)
    kinds = np.array(["smc_imm_first", "smc_imm_valid", "smc_imm_valid", "smc_imm_held"])
    stats = pil_module.instruction_statistics(counts, kinds)
    assert stats["smc_imm_valid"]["max"] == 1010 and stats["smc_imm_valid"]["steps"] == 2
    assert stats["smc_imm_held"]["mean"] == 900 and stats["smc"]["max"] == 12


def test_read_paths_reads_the_plugin_layout(tmp_path):
    words = [2, 0x100, 5, 0x120, 3, 1, 0x200, 7]
    (tmp_path / "paths.bin").write_bytes(np.array(words, dtype="<u4").tobytes())
    paths = pil_module.read_paths(tmp_path / "paths.bin")
    assert [p.tolist() for p in paths] == [[[0x100, 5], [0x120, 3]], [[0x200, 7]]]


def test_records_have_the_driver_layout():
    # struct pil_input: 9 doubles and two int32; struct pil_output for r modes: (8 + r) doubles, two int32
    assert pil_module.INPUT_DTYPE.itemsize == 80
    assert pil_module.output_dtype(3).itemsize == 8 * 11 + 8


# ---------------------------------------------------------------- runs on QEMU (slow)


@pytest.mark.slow
@pytest.mark.parametrize("board", sorted(BOARDS))
def test_short_pil_run_is_bit_identical_to_the_host_backend(board, toolchain, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["pil", board, "--steps", str(STEPS), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "bit-identical to the host backend" in printed
    document = json.loads((out / "metrics.json").read_text())
    pil = document["pil"]
    assert pil["board"] == board and pil["precision"] == BOARDS[board].precision
    assert pil["steps"] == STEPS == document["steps"]
    assert pil["bit_identical"] is True and pil["first_differing_step"] is None
    assert pil["host_build_bit_identical"] is True
    assert set(pil["max_abs_difference"].values()) == {0}
    assert pil["qemu_version"].startswith("QEMU emulator version")
    assert document["backend"] == f"pil:{board}" and document["provenance"]["precision"] == pil["precision"]
    assert (out / "pil.elf").read_bytes()[:4] == b"\x7fELF"
    with np.load(out / "instructions.npz") as counts:
        instructions = counts["instructions"]
        assert instructions.shape == (STEPS, 2) and counts["paths"].shape == (STEPS, 2)
        offsets, blocks = counts["path_blocks_offsets"], counts["path_blocks"]
        # each step's count is the sum of its path's blocks
        for step in (1, STEPS // 2, STEPS - 1):
            for call in (0, 1):
                p = counts["paths"][step, call]
                assert blocks[offsets[p] : offsets[p + 1], 1].sum() == instructions[step, call]
    loaded, paths, path_blocks = pil_module.load_instructions(out / "instructions.npz")
    assert np.array_equal(loaded, instructions) and len(path_blocks) == pil["distinct_paths"]
    assert all(path_blocks[p][:, 1].sum() == loaded[k, 0] for k, p in enumerate(paths[:50, 0]))
    valid = pil["instructions_per_step"]["smc_imm_valid"]
    assert valid["steps"] == STEPS - 1 and valid["min"] <= valid["mean"] <= valid["p99"] <= valid["max"]
    # cycles: every kind and reading, low <= high; the board's cycle and budget limits on the worst step
    cycles = pil["cycles_per_step"]
    assert set(cycles) == {"smc_imm_first", "smc_imm_valid", "smc"}
    readings = {"low", "high"} | ({"flash_low", "flash_high"} if BOARDS[board].flash_wait_states else set())
    for kind, by_reading in cycles.items():
        assert set(by_reading) == readings
        for stats in by_reading.values():
            assert 0 < stats["min"] <= stats["mean"] <= stats["p99"] <= stats["max"]
            assert stats["steps"] == (1 if kind == "smc_imm_first" else STEPS if kind == "smc" else STEPS - 1)
        assert by_reading["low"]["max"] <= by_reading["high"]["max"]
        assert by_reading["low"]["mean"] <= by_reading["high"]["mean"]
    assert pil["step_cycles_range"] == [
        cycles["smc_imm_valid"]["low"]["max"],
        cycles["smc_imm_valid"]["high"]["max"],
    ]
    assert pil["budget_fraction"] == pytest.approx(
        pil["step_cycles_range"][1] / pil["clock_hz"] / pil["sample_time_s"], rel=1e-12
    )
    assert set(pil["limits"]) == {"cycles_smc_imm_valid", "budget_fraction"}
    assert all(limit["met"] for limit in pil["limits"].values()), pil["limits"]
    assert "SMC-IMM valid step cycles" in printed


@pytest.mark.slow
def test_the_shipped_double_exp_differs_from_the_host_backend_only_in_last_bits(toolchain, tmp_path):
    """The double firmware's own exp (within 1 ulp of glibc's) against CasADi's step with glibc's exp;
    the same C on the host is still bit for bit the target's."""
    scenario = load_scenario(DEFAULT_SCENARIO_FILE)
    result = pil_module.run_pil("cortex-m7", scenario, steps=STEPS, exp="own", count=False, work=tmp_path)
    pil = result.metrics["pil"]
    assert pil["host_build_bit_identical"] is True and pil["instructions_per_step"] is None
    # an ulp of mu (2.2e-16) through the law's gain of about 1e3 per unit of mu, and its echo in the
    # plant over the run: far below the noise (1e-3) and a real arithmetic difference
    assert pil["max_abs_difference"]["smc_imm_u"] < 1e-7
    assert pil["max_abs_difference"]["smc_u"] == 0  # the SMC calls no exp


@pytest.mark.slow
def test_plugin_counts_equal_the_single_step_trace(toolchain, tmp_path, monkeypatch):
    """The plugin's per-step counts against the target command's method (one instruction per block,
    every block logged) on the same driver, over a window of steps."""
    board = BOARDS["cortex-m4f"]
    tools = find_toolchain()
    api = api_files(board.precision)
    scenario = load_scenario(DEFAULT_SCENARIO_FILE)
    steps = 40
    header, records, _ = pil_module.pil_inputs(scenario, 0, board.precision, steps)
    (tmp_path / "pil_in.bin").write_bytes(header + records.tobytes())
    elf = pil_module.build_driver(board, api, tools, tmp_path, "-O2", 1, False)
    plugin, problem = pil_module.build_plugin(tmp_path)
    assert problem is None
    pil_module.run_driver(board, elf, tmp_path, pil_module.plugin_argument(plugin, tools, elf, tmp_path))
    counted = np.fromfile(tmp_path / "counts.bin", dtype="<u4").reshape(-1, 2)[:, 0]
    nm = subprocess.run(
        [tools["arm-none-eabi-gcc"].replace("gcc", "nm"), "-S", str(elf)], capture_output=True, text=True
    ).stdout
    symbols = {
        f[3]: (int(f[0], 16) & ~1, int(f[1], 16))
        for f in (line.split() for line in nm.splitlines())
        if len(f) == 4
    }
    monkeypatch.chdir(tmp_path)  # the driver's semihosting files are relative to QEMU's directory
    run_qemu(board, elf, trace_log=tmp_path / "trace.log")
    traced = [count for count, _ in count_marked_instructions(tmp_path / "trace.log", symbols)]
    assert len(traced) == len(counted) == 2 * steps
    assert traced == counted.tolist()


@pytest.mark.slow
def test_invalid_measurements_are_held_alike_on_target_and_host(toolchain, tmp_path, monkeypatch):
    """NaN, inf, a glitch above the single API's z_limit and a value beyond the float range in the
    measurement noise: the held steps are bit for bit the host's too, and counted as held."""
    original = simulate_module.draw_noise

    def glitched(scenario, seed):
        process, measurement = original(scenario, seed)
        measurement = measurement.copy()
        measurement[100, 1] = np.nan
        measurement[200, 0] = np.inf
        measurement[300, 2] = 1e3  # above the single API's z_limit (500), below the double's
        measurement[400, 1] = 1e39  # beyond the float range: inf for the single API
        measurement[401:404, :] = np.nan
        return process, measurement

    monkeypatch.setattr(simulate_module, "draw_noise", glitched)
    scenario = load_scenario(DEFAULT_SCENARIO_FILE)
    result = pil_module.run_pil("cortex-m4f", scenario, steps=STEPS, work=tmp_path)
    pil = result.metrics["pil"]
    assert pil["bit_identical"] is True and pil["host_build_bit_identical"] is True
    assert pil["instructions_per_step"]["smc_imm_held"]["steps"] == 7
