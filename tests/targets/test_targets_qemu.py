"""Bare-metal targets (python -m smcimm target cortex-m4f|cortex-m7): the embedded API built with
arm-none-eabi-gcc and newlib, run on QEMU, and the measurements in target.json.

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
from tests.conftest import REPOSITORY

TOOLS = ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-objdump", "qemu-system-arm")
STEPS = 2000
KEYS = {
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


#: (board, --precision): each board's default, and the M4F's double build (software double). The quick
#: run builds and runs the M4F's default; the other runs are slow (a QEMU build and run each).
RUNS = [
    run if run == ("cortex-m4f", None) else pytest.param(run, marks=pytest.mark.slow)
    for run in [(board, None) for board in sorted(BOARDS)] + [("cortex-m4f", "double")]
]
#: Limits set for each board's default build of the paper's controller (README, "Measured on the
#: targets"); another model (more modes, other structural zeros) has other counts.
LIMITS = {
    "cortex-m4f": {
        "smc_imm_valid": 1500,
        "budget_fraction": 0.10,
        "stack_bytes": 768,
        "text_bytes": 16 * 1024,
    },
    "cortex-m7": {"smc_imm_valid": 1300, "stack_bytes": 1024},
}


@pytest.fixture(scope="module", params=RUNS, ids=lambda run: "-".join(filter(None, run)))
def measured(request, toolchain, tmp_path_factory):
    board, precision = request.param
    out = tmp_path_factory.mktemp(board)
    extra = ["--precision", precision] if precision else []
    assert main(["target", board, "--out", str(out), "--steps", str(STEPS), *extra]) == 0
    result = json.loads((out / "target.json").read_text())
    result["_requested_precision"] = precision
    return result


def test_target_json_has_every_measurement(measured):
    assert KEYS <= set(measured)
    assert set(measured["instructions_per_step"]) == {"smc_imm_valid", "smc_imm_held", "smc"}
    assert "arm-none-eabi-gcc" in measured["compiler"]
    assert BOARDS[measured["target"]].cpu_flags[0] in measured["compiler_flags"]


def test_precision_follows_the_generated_tree(measured):
    wanted = measured["_requested_precision"] or BOARDS[measured["target"]].precision
    expected = wanted if api_files(wanted) is not None else "double"
    assert measured["precision"] == expected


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


@pytest.mark.paper
def test_default_builds_meet_their_limits(measured):
    if measured["_requested_precision"] is not None:
        pytest.skip("the limits are set for the board's default precision")
    limits = LIMITS[measured["target"]]
    values = {**measured["instructions_per_step"], **measured}
    assert {name: values[name] for name in limits} == {
        name: min(values[name], limit) for name, limit in limits.items()
    }


def test_budget_is_the_valid_step_at_the_clock(measured):
    step_s = measured["instructions_per_step"]["smc_imm_valid"] / measured["clock_hz"]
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
