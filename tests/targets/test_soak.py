"""The firmware soak (python -m smcimm soak BOARD): the soak driver's generator and its reproducibility on
the host, the command's argument and toolchain errors, and a short soak on QEMU (slow).

Without the cross toolchain the QEMU test is skipped outside CI and fails in CI (``.ci/run`` installs it)."""

from __future__ import annotations

import json
import os
import shutil

import pytest

from smcimm.cli.main import main
from smcimm.targets import INSTALL_HINT, build
from smcimm.targets.soak import MIN_STEPS, host_soak, parse_soak_output, run_soak

#: The first outputs of PCG32 seeded with 42 on stream 54: the reference implementation's demo
#: (pcg32-demo of the PCG family's minimal C library), so the driver's generator is the published one.
PCG32_SEED42_STREAM54 = [0xA15C02B7, 0x7B47F409, 0xBA1D3330, 0x83D2F293, 0xBFA4784B, 0xCBED606E]


def _host_compiler_or_skip() -> None:
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no host C compiler")


def test_generator_is_pcg32(tmp_path):
    _host_compiler_or_skip()
    lines = host_soak(MIN_STEPS, 42, tmp_path, print_rng=len(PCG32_SEED42_STREAM54)).split()
    words = [int(w, 16) for w in lines[1::2] if w != "done"]
    assert words == PCG32_SEED42_STREAM54


@pytest.mark.slow  # three host soaks, about 4 s
def test_host_soak_is_a_function_of_its_seed(tmp_path):
    _host_compiler_or_skip()
    first, again = (parse_soak_output(host_soak(20_000, 7, tmp_path)) for _ in range(2))
    other = parse_soak_output(host_soak(20_000, 8, tmp_path))
    assert first == again
    assert (first["faults"], first["counts"]) != (other["faults"], other["counts"])
    assert sum(episodes for episodes, _ in first["faults"].values()) > 0  # faults were injected
    assert first["counts"]["u_imm_nonfinite"] == first["counts"]["u_smc_nonfinite"] == 0


def test_parse_soak_output_rejects_a_run_without_summary():
    with pytest.raises(build.TargetError, match="no summary"):
        parse_soak_output("done\n")


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--steps", "10"], "--steps: expected an integer in [10000,"),
        (["--steps", "many"], "--steps: expected an integer in [10000,"),
        (["--seed", "-1"], "--seed: expected an integer in [0, 4294967295]"),
    ],
)
def test_bad_arguments_are_one_line_exit_2(tmp_path, capsys, extra, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["soak", "cortex-m4f", "--out", str(tmp_path / "out"), *extra])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_missing_toolchain_is_one_line_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(build.shutil, "which", lambda name: None)
    assert main(["soak", "cortex-m4f", "--steps", str(MIN_STEPS), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("smcimm soak: error: ") and INSTALL_HINT in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_steps_outside_the_range_are_refused_before_any_build():
    with pytest.raises(build.TargetError, match="steps: expected"):
        run_soak("cortex-m4f", 5, 1)


@pytest.fixture(scope="module")
def toolchain():
    try:
        build.find_toolchain()
    except build.ToolchainMissingError as exc:
        if os.environ.get("CI"):
            pytest.fail(f"CI without the cross toolchain: .ci/run installs it ({exc})")
        pytest.skip(str(exc))


@pytest.mark.slow
def test_short_soak_on_the_m4f(toolchain, tmp_path, capsys):
    out = tmp_path / "soak"
    code = main(["soak", "cortex-m4f", "--steps", "20000", "--seed", "3", "--out", str(out)])
    result = json.loads((out / "soak.json").read_text())
    assert code == (0 if result["passed"] else 1)
    assert result["steps"] == 20_000 and result["seed"] == 3 and result["precision"] == "single"
    # a step returns an error only for a corrupted tuning (SMCIMM_ESTATE), and the driver re-initialises it
    assert result["u_finite"] and result["u_within_u_max"]
    assert result["step_errors"] == result["reinits_after_estate"]
    assert result["estimate"]["bank_nonfinite_steps"] == 0  # the firmware re-initialised every corruption
    stack = result["stack"]
    assert stack["within_bound"] and stack["paint_window_exceeded"] == 0
    for entry in ("imm_step", "smc_step"):
        assert 0 < stack["high_water_bytes"][entry] <= stack["bound_bytes"][entry]
    assert sum(f["episodes"] for f in result["faults_injected"].values()) > 0
    assert sum(result["corruptions_injected"].values()) > 0
    assert result["measurement_skipped_steps"] > 0
    # the target runs the host's sequence: the same seed draws the same faults
    host = parse_soak_output(host_soak(20_000, 3, tmp_path))
    assert {k: {"episodes": e, "steps": s} for k, (e, s) in host["faults"].items()} == result[
        "faults_injected"
    ]
    assert host["corruptions"] == result["corruptions_injected"]
    assert f"wrote {out / 'soak.json'}" in capsys.readouterr().out


def test_watchdog_zero_never_reinitialises(tmp_path):
    _host_compiler_or_skip()
    parsed = parse_soak_output(host_soak(MIN_STEPS, 1, tmp_path, watchdog_steps=0))
    assert parsed["params"]["watchdog_steps"] == 0 and parsed["counts"]["watchdog_reinits"] == 0
