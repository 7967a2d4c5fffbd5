"""Bare-metal targets (python -m smcimm target cortex-m4f|cortex-m7): the embedded API built with
arm-none-eabi-gcc and newlib, run on QEMU, and the measurements in target-PRECISION.json.

Without the toolchain these tests are skipped outside CI and fail in CI (``.ci/run`` installs it)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from smcimm.cli.main import main
from smcimm.targets import BOARDS, INSTALL_HINT
from smcimm.targets.build import api_files
from smcimm.targets.run import SOFTWARE_DOUBLE_TRACE_STEPS, target_json_name
from tests.conftest import REPOSITORY

TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-objdump", "qemu-system-arm")
#: the run's steps, every one traced (statistics over at least 2,400 steps)
STEPS = 2400
KEYS = {
    "traced_steps",
    "instructions_per_step_stats",
    "cycles_per_step",
    "us_per_step",
    "timing_model",
    "step_cycles_range",
    "limits",
    "target",
    "precision",
    "compiler",
    "compiler_flags",
    "sources",
    "instructions_per_step",
    "instruction_counting",
    "text_bytes",
    "data_bytes",
    "bss_bytes",
    "stack_bytes",
    "stack_bytes_painted",
    "max_abs_error_vs_host",
    "clock_hz",
    "step_us_at_clock",
    "budget_fraction",
}
#: target vs host, double: both run the same IEEE-754 operations in the same order (-std=c99: no
#: contraction); only the math library's exp may differ (newlib's fdlibm exp on the M4 multilib, within
#: 1 ulp of glibc's), and the closed loop carries such a difference into later steps, with gains of
#: about 1e3 from mu to u. 1e-9 rad/s on u (|u| ~ 1e2) and 1e-12 on mu leave that room and fail on any
#: real arithmetic difference.
DOUBLE_U_ATOL, DOUBLE_MU_ATOL = 1e-9, 1e-12
#: float: the same argument at float resolution (2^-24 ~ 6e-8): newlib's expf (fdlibm) and glibc's
#: differ by an ulp on some arguments; the bound on u is the one the firmware is asked to meet, and mu
#: (likelihood ratios of nearly equal models near a mode change) is allowed 1e-4.
SINGLE_U_RTOL, SINGLE_MU_ATOL = 1e-6, 1e-4


def _toolchain_missing() -> list[str]:
    missing = [tool for tool in TOOLS if shutil.which(tool) is None]
    if not missing:
        specs = subprocess.run(
            ["arm-none-eabi-gcc", "-print-file-name=rdimon.specs"], capture_output=True, text=True
        ).stdout.strip()
        missing += [] if os.path.isabs(specs) else ["newlib"]
    return missing


@pytest.fixture(scope="module")
def toolchain():
    missing = _toolchain_missing()
    if missing and os.environ.get("CI"):
        pytest.fail(f"CI without {', '.join(missing)}: .ci/run installs them ({INSTALL_HINT})")
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed ({INSTALL_HINT})")


#: (board, --precision): each board's default, the M7's single-precision build and the M4F's double
#: build (software double). Every run is slow (a QEMU build and a traced run of 2,400 steps each); the
#: timing model itself is tested quickly on hand-written sequences (test_timing.py).
RUNS = [
    pytest.param(run, marks=pytest.mark.slow)
    for run in [(board, None) for board in sorted(BOARDS)]
    + [("cortex-m7", "single"), ("cortex-m4f", "double")]
]


def _built_precision(board: str, requested: str | None) -> str:
    """The API a run builds: the requested or the board's precision, double if generated/ lacks it."""
    wanted = requested or BOARDS[board].precision
    return wanted if api_files(wanted) is not None else "double"


@pytest.fixture(scope="module")
def board_dirs(tmp_path_factory):
    """One output directory per board, shared by its runs (as results/target/BOARD is)."""
    return {board: tmp_path_factory.mktemp(board) for board in BOARDS}


@pytest.fixture(scope="module", params=RUNS, ids=lambda run: "-".join(filter(None, run)))
def measured(request, toolchain, board_dirs):
    board, precision = request.param
    out = board_dirs[board]
    name = target_json_name(_built_precision(board, precision), board)
    others = {p.name: p.read_bytes() for p in out.iterdir() if p.name != name}
    extra = ["--precision", precision] if precision else []
    assert main(["target", board, "--out", str(out), "--steps", str(STEPS), *extra]) == 0
    # the run wrote its own precision's file and left the other precision's run alone
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.name != name} == others
    result = json.loads((out / name).read_text())
    result["_requested_precision"], result["_file"] = precision, name
    return result


def test_target_json_has_every_measurement(measured):
    assert KEYS <= set(measured)
    assert set(measured["instructions_per_step"]) == {"smc_imm_valid", "smc_imm_held", "smc"}
    assert "arm-none-eabi-gcc" in measured["compiler"]
    assert BOARDS[measured["target"]].cpu_flags[0] in measured["compiler_flags"]


def test_precision_follows_the_generated_tree(measured):
    expected = _built_precision(measured["target"], measured["_requested_precision"])
    assert measured["precision"] == expected
    assert measured["_file"] == f"target-{measured['target']}-{expected}.json"


def test_sources_are_the_generated_firmware_files(measured):
    sources = measured["sources"]
    assert "generated/eha_matrices.h" in sources
    assert any(s.startswith("generated/smcimm_embedded") and s.endswith(".c") for s in sources)
    assert not any("rollout" in s for s in sources)  # simulation-only code stays out of the firmware
    assert all((REPOSITORY / s).is_file() for s in sources)


def test_instruction_counts_are_ordered(measured):
    counts = measured["instructions_per_step"]
    # the valid step runs the full IMM cycle, the held one prediction only, the SMC no filter
    assert counts["smc_imm_valid"] > counts["smc_imm_held"] > counts["smc"] > 0


def test_controller_object_has_no_mutable_globals(measured):
    assert measured["text_bytes"] > 0
    assert measured["data_bytes"] == 0 and measured["bss_bytes"] == 0


def test_single_precision_object_has_no_double_arithmetic(measured):
    needed = measured["controller_undefined_symbols"]
    double = [s for s in needed if s.startswith("__aeabi_d") or s in ("exp", "sqrt", "fmin", "fmax", "fabs")]
    if measured["precision"] == "single":
        assert double == []
    elif measured["target"] == "cortex-m4f":  # double on a single-precision FPU: software double
        assert any(s.startswith("__aeabi_d") for s in double)


def test_painted_stack_within_the_static_estimate(measured):
    painted = measured["stack_bytes_painted"]
    assert set(painted) >= {"smc_imm_valid", "smc_imm_held", "smc"}
    # painting sees only written words: at most the static worst path (16 B: rounding to words and
    # the caller's alignment)
    assert 0 < max(painted.values()) <= measured["stack_bytes"] + 16
    assert max(measured["stack_bytes_by_entry"].values()) == measured["stack_bytes"]


def test_target_matches_the_host_build(measured):
    err = measured["max_abs_error_vs_host"]
    assert err["steps"] >= STEPS and err["non_finite_u_or_mu"] == 0
    assert err["skipped_measurements"] >= 2 and err["mode_switches"] >= 2  # NaN/inf and faults exercised
    if measured["precision"] == "double":
        assert err["u"] <= DOUBLE_U_ATOL and err["mu"] <= DOUBLE_MU_ATOL
    else:
        assert err["u_relative"] <= SINGLE_U_RTOL and err["mu"] <= SINGLE_MU_ATOL


def test_every_step_is_traced_and_its_statistics_are_ordered(measured):
    software_double = measured["precision"] == "double" and not BOARDS[measured["target"]].fpu_double
    steps = SOFTWARE_DOUBLE_TRACE_STEPS if software_double else STEPS
    assert measured["traced_steps"] == 2 * steps  # an SMC-IMM and an SMC step per closed-loop step
    stats = measured["instructions_per_step_stats"]
    assert stats["smc_imm_valid"]["steps"] + stats["smc_imm_held"]["steps"] == steps - 1  # and the first
    for kind, readings in measured["cycles_per_step"].items():
        assert measured["instructions_per_step"][kind] == stats[kind]["max"]
        for reading in readings.values():
            assert reading["min"] <= reading["mean"] <= reading["max"]
            assert reading["min"] <= reading["p99"] <= reading["max"]
        assert readings["low"]["max"] <= readings["high"]["max"]
        # at most two instructions issue per cycle (one on the M4)
        width = measured["timing_model"]["issue_width"]
        assert readings["low"]["mean"] >= stats[kind]["mean"] / width
        if "flash_low" in readings:  # wait states only add cycles
            assert readings["flash_low"]["max"] >= readings["low"]["max"]
            assert readings["flash_high"]["max"] >= readings["high"]["max"]


def test_valid_step_instruction_count_is_bounded(measured):
    """A valid step runs no data-dependent library path: its instruction count over the run varies by at
    most 2 % (what is left is the compare-and-select helpers' NaN tests and the law's saturation). The
    software double on a single-precision FPU runs the C library's double arithmetic, whose paths
    depend on the operands: not held to it."""
    if measured["precision"] == "double" and not BOARDS[measured["target"]].fpu_double:
        pytest.skip("software double arithmetic: the library's paths depend on the operands")
    valid = measured["instructions_per_step_stats"]["smc_imm_valid"]
    assert valid["max"] <= 1.02 * valid["min"], valid


@pytest.mark.paper
def test_default_builds_meet_their_limits(measured):
    if measured["_requested_precision"] is not None:
        pytest.skip("the limits are set for the board's default precision")
    limits = measured["limits"]
    assert {name: check["limit"] for name, check in limits.items()} == BOARDS[measured["target"]].limits
    assert (
        limits["cycles_smc_imm_valid"]["value"] == measured["cycles_per_step"]["smc_imm_valid"]["high"]["max"]
    )
    assert [name for name, check in limits.items() if not check["met"]] == []


def test_budget_is_the_valid_step_at_the_clock(measured):
    worst = measured["cycles_per_step"]["smc_imm_valid"]
    assert measured["step_cycles_range"] == [worst["low"]["max"], worst["high"]["max"]]
    step_s = worst["high"]["max"] / measured["clock_hz"]
    assert measured["step_us_at_clock"] == pytest.approx(step_s * 1e6, rel=1e-12)
    sample_time = json.loads((REPOSITORY / "generated" / "eha_matrices.json").read_text())["sample_time"]
    assert measured["budget_fraction"] == pytest.approx(step_s / sample_time, rel=1e-12)


def test_without_the_toolchain_one_line_and_exit_2(tmp_path):
    empty = tmp_path / "bin"
    empty.mkdir()
    env = {**os.environ, "PATH": str(empty)}  # the interpreter by its full path, no tool on PATH
    done = subprocess.run(
        [sys.executable, "-m", "smcimm", "target", "cortex-m7", "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPOSITORY,
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and INSTALL_HINT in lines[0]
    assert not (tmp_path / "out").exists()


def _fake_measurement(name, opt="-O2", steps=2400, precision=None, **_):
    """What :func:`smcimm.targets.run.measure_target` returns, as far as the command reads it."""
    return {
        "target": name,
        "precision": precision or BOARDS[name].precision,
        "compiler_flags": [opt],
        "instructions_per_step": {"smc_imm_valid": 3, "smc_imm_held": 2, "smc": 1},
        "cycles_per_step": {
            kind: {name: {"mean": 1.0, "p99": 1.0, "max": 1} for name in ("low", "high")}
            for kind in ("smc_imm_valid", "smc_imm_held", "smc")
        },
        "traced_steps": 2 * steps,
        "step_cycles_range": [1, 1],
        "step_us_range": [1.0, 1.0],
        "limits": {"budget_fraction": {"limit": 0.1, "value": 0.01, "met": True}},
        "max_abs_error_vs_host": {"u": 0.0, "mu": 0.0},
        "step_us_at_clock": 1.0,
        "clock_hz": 25e6,
        "budget_fraction": 0.01,
        "text_bytes": 1,
        "stack_bytes": 1,
        "stack_bytes_painted": {"smc_imm": 1},
        "steps": steps,
    }


def test_each_target_and_precision_has_its_own_file_name():
    names = {(p, b): target_json_name(p, b) for p in ("single", "double") for b in BOARDS}
    assert names[("single", "cortex-m4f")] == "target-cortex-m4f-single.json"
    assert len(set(names.values())) == len(names)


def test_runs_of_both_precisions_leave_both_files(tmp_path, monkeypatch, capsys):
    """`target cortex-m4f` then `--precision double` (no toolchain needed: the measurement is faked)."""
    import smcimm.cli.target as target_cli

    monkeypatch.setattr(target_cli, "measure_target", _fake_measurement)  # where the command looks it up
    out = tmp_path / "cortex-m4f"
    assert main(["target", "cortex-m4f", "--out", str(out)]) == 0
    single = (out / "target-cortex-m4f-single.json").read_bytes()
    assert main(["target", "cortex-m4f", "--out", str(out), "--precision", "double"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "target-cortex-m4f-double.json",
        "target-cortex-m4f-single.json",
    ]
    assert (out / "target-cortex-m4f-single.json").read_bytes() == single  # not overwritten
    assert json.loads((out / "target-cortex-m4f-double.json").read_text())["precision"] == "double"
    # a second run of one precision replaces its own file only
    assert main(["target", "cortex-m4f", "--out", str(out), "--steps", "3000"]) == 0
    assert json.loads((out / "target-cortex-m4f-single.json").read_text())["steps"] == 3000
    assert json.loads((out / "target-cortex-m4f-double.json").read_text())["steps"] == 2400
    assert f"wrote {out / 'target-cortex-m4f-double.json'}" in capsys.readouterr().out
    umask = os.umask(0)
    os.umask(umask)
    assert (
        out / "target-cortex-m4f-single.json"
    ).stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary file left
