"""The firmware kit's board example (generated/board/stm32f4): built with CMake and its toolchain file
(arm-none-eabi-gcc, Cortex-M4F hard float) and run on QEMU's netduinoplus2 (an STM32F405) for 1,000
SysTick steps, as far as QEMU models the part.

QEMU 7.2 models the Cortex-M4's SysTick and SCB but neither the RCC (the PLL never reports lock) nor the
DWT cycle counter (CYCCNT reads 0): the example must say so instead of printing cycle numbers. With
``-icount shift=3,sleep=off`` QEMU's clock advances 2^3 ns per instruction and jumps over idle time, so
SysTick, and the example's SysTick-measured step, count instructions deterministically.

Each CMake build and QEMU run takes about 10 s on this machine's shared cores (three builds: the
default, a period shorter than the step, the UART report): the tests are slow (``.ci/run`` runs them).
Without the tools they are skipped outside CI and fail in CI."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import struct
import subprocess

import pytest

from codegen.design.tuning import default_tuning
from codegen.emit.example import BOARD_DIR, INITIAL_STATE
from smcimm.targets import INSTALL_HINT
from tests.conftest import REPOSITORY

pytestmark = pytest.mark.slow

BOARD = REPOSITORY / "generated" / BOARD_DIR
TOOLCHAIN_FILE = BOARD / "arm-none-eabi-cortex-m4f.cmake"
TOOLS = ("cmake", "arm-none-eabi-gcc", "arm-none-eabi-objcopy", "arm-none-eabi-readelf", "qemu-system-arm")
TICKS = 1000
#: QEMU's instruction clock: 2^ICOUNT_SHIFT ns per instruction.
ICOUNT_SHIFT = 3
HCLK_HZ = 168_000_000
#: SysTick clocks (HCLK) per emulated instruction under -icount shift=ICOUNT_SHIFT.
CLOCKS_PER_INSTRUCTION = HCLK_HZ * 2**ICOUNT_SHIFT * 1e-9
#: The saturation of the generated default tuning [rad/s] (model/eha/scenarios/paper.toml).
U_MAX = default_tuning(3)["u_max"]
QEMU_TIMEOUT_S = 120


def _missing() -> list[str]:
    missing = [tool for tool in TOOLS if shutil.which(tool) is None]
    if shutil.which("make") is None and shutil.which("ninja") is None:
        missing.append("make or ninja")
    return missing


def _build(build, *options: str):
    """Configure and build the example in ``build`` (outside generated/); its ELF."""
    for command in (
        ["cmake", "-S", str(BOARD), "-B", str(build), f"-DCMAKE_TOOLCHAIN_FILE={TOOLCHAIN_FILE}", *options],
        ["cmake", "--build", str(build)],
    ):
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        assert done.returncode == 0, f"{' '.join(command)}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return build / "smcimm_board.elf"


@pytest.fixture(scope="module")
def tools():
    missing = _missing()
    if missing and os.environ.get("CI"):
        pytest.fail(f"CI without {', '.join(missing)}: .ci/run installs them ({INSTALL_HINT}, cmake)")
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed ({INSTALL_HINT}, cmake)")


@pytest.fixture(scope="module")
def elf(tools, tmp_path_factory):
    """The example built for 1,000 ticks."""
    return _build(tmp_path_factory.mktemp("board"), f"-DBOARD_TICKS={TICKS}")


def _run(elf, *icount: str) -> str:
    command = ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none", "-serial", "none"]
    command += [*icount, "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=QEMU_TIMEOUT_S, check=False)
    assert done.returncode == 0, f"exit {done.returncode}:\n{done.stdout}\n{done.stderr}"
    return done.stdout


def _report(elf) -> dict:
    """The example's report under QEMU's instruction clock: first word of each line -> its key=value
    pairs (and "_line", the line); "_text": the whole report."""
    out = _run(elf, "-icount", f"shift={ICOUNT_SHIFT},sleep=off")
    lines: dict = {}
    for line in out.splitlines():
        pairs = dict(re.findall(r"(\w+)=(\S+)", line))
        lines[line.split("=", 1)[0].split()[0]] = pairs | {"_line": line}
    print(out)  # what QEMU allowed, in the test log (-s)
    lines["_text"] = out
    return lines


@pytest.fixture(scope="module")
def report(elf) -> dict:
    return _report(elf)


def test_build_has_the_vector_table_at_flash_and_the_hard_float_abi(elf):
    headers = subprocess.run(
        ["arm-none-eabi-readelf", "-h", "-S", str(elf)], capture_output=True, text=True, check=True
    ).stdout
    assert re.search(r"\.isr_vector\s+PROGBITS\s+08000000", headers)
    assert "hard-float ABI" in headers
    assert (elf.parent / "smcimm_board.bin").stat().st_size > 0


def test_runs_every_tick_with_finite_u(report):
    steps = report["steps"]
    assert int(steps["steps"]) == TICKS
    assert int(steps["errors"]) == 0 and int(steps["nonfinite_u"]) == 0
    assert report["end"]["status"] == "0"
    u = struct.unpack("<f", struct.pack("<I", int(steps["u_last_bits"], 16)))[0]
    assert math.isfinite(u) and abs(u) <= U_MAX
    assert float(steps["u_last"]) == pytest.approx(u, abs=1e-6)  # the printed value is the bits' value


def test_says_what_qemu_does_not_model(report):
    # QEMU has no RCC model and no DWT cycle counter: reported as such, no cycle numbers printed.
    assert report["board"]["pll"] == "not-locked"
    assert report["board"]["tick_clocks"] == str(HCLK_HZ // 10_000)
    assert report["dwt"]["_line"].startswith("dwt=not-counting")
    assert "step_cycles" not in report and "isr_cycles" not in report


def test_systick_measures_the_step_in_emulated_instructions(report):
    step = report["step_systick"]
    mean_instructions = float(step["mean"]) / CLOCKS_PER_INSTRUCTION
    max_instructions = int(step["max"]) / CLOCKS_PER_INSTRUCTION
    print(
        f"QEMU instruction clock: step mean {mean_instructions:.0f}, max {max_instructions:.0f} instructions"
    )
    # The single-precision SMC-IMM step is about 1,400 instructions (docs/firmware.md, "Measured on the
    # targets"); the range leaves room for the generator's changes and fails on a step not measured.
    assert 500 < mean_instructions <= max_instructions < 3000
    # Instructions, not cycles, so no budget claim: but on QEMU's clock the loop kept its period.
    assert int(report["steps"]["overruns"]) == 0


#: The board's loop (main.c's SysTick_Handler without the timing) for the host: the same API, plant stub,
#: desired ramp and initial state, printing the last u's bits and the FNV-1a hash of every u's bits.
HOST_LOOP = r"""
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "board_io.h"
#include "smcimm_embedded_f32.h"

static void desired(uint32_t k, float xd[3]) {
    xd[0] = 0.07f + 0.01f * ((float)k * SAMPLE_TIME);
    xd[1] = 0.01f;
    xd[2] = 0.0f;
}

int main(void) {
    static const float x0[3] = {X0};
    static const float P0[9] = {1e-6f, 0.0f, 0.0f, 0.0f, 1e-6f, 0.0f, 0.0f, 0.0f, 1e-6f};
    float mu0[SMCIMM_N_MODES] = {1.0f};
    float xd[3], xd_next[3], z[3], u = 0.0f;
    uint32_t k, bits = 0, hash = 2166136261UL;
    int i;
    smcimm_f32_tuning tuning;
    smcimm_f32_imm_state controller;
    smcimm_f32_output out;
    smcimm_f32_default_tuning(&tuning);
    desired(0U, xd);
    if (smcimm_f32_imm_init(&controller, &tuning, xd, P0, mu0) != SMCIMM_OK) return 1;
    board_io_init(x0);
    for (k = 0U; k < TICKS; ++k) {
        desired(k, xd);
        desired(k + 1U, xd_next);
        board_read_measurement(k, z);
        u = smcimm_f32_imm_step(&controller, z, xd, xd_next, &out) == SMCIMM_OK ? out.u : 0.0f;
        board_write_actuator(k, u);
        memcpy(&bits, &u, sizeof bits);
        for (i = 0; i < 4; ++i) hash = (hash ^ ((bits >> (8 * i)) & 0xFFU)) * 16777619UL;
    }
    printf("0x%08lx 0x%08lx\n", (unsigned long)bits, (unsigned long)hash);
    return 0;
}
"""


def test_every_u_equals_the_host_build_of_the_same_loop(report, tmp_path):
    # -std=c99 on both (no contraction into FMA), the API's own exp: the M4F's single-precision
    # arithmetic and the host's SSE give the same bits, step for step (the FNV-1a hash covers all 1,000).
    compiler = shutil.which("gcc") or shutil.which("cc")
    if compiler is None and os.environ.get("CI"):
        pytest.fail("CI without a host C compiler (.ci/run installs gcc)")
    if compiler is None:
        pytest.skip("no host C compiler")
    sample_time = json.loads((REPOSITORY / "generated" / "eha_matrices.json").read_text())["sample_time"]
    source = tmp_path / "host_loop.c"
    source.write_text(
        HOST_LOOP.replace("SAMPLE_TIME", f"{sample_time!r}f")
        .replace("X0", ", ".join(f"{v!r}f" for v in INITIAL_STATE))
        .replace("TICKS", f"{TICKS}U")
    )
    program = tmp_path / "host_loop"
    generated = REPOSITORY / "generated"
    build = [compiler, "-std=c99", "-O2", f"-I{generated}", f"-I{BOARD}", str(source)]
    build += [str(generated / "smcimm_embedded_f32.c"), str(BOARD / "plant_sim.c"), "-lm", "-o", str(program)]
    subprocess.run(build, check=True, capture_output=True)
    host_bits, host_hash = subprocess.run(
        [str(program)], check=True, capture_output=True, text=True
    ).stdout.split()
    assert (report["steps"]["u_last_bits"], report["steps"]["u_fnv1a"]) == (host_bits, host_hash)


#: A SysTick period shorter than the step (about 1,930 clocks on QEMU's instruction clock).
SHORT_TICK_CLOCKS = 1500


def test_a_step_longer_than_the_period_is_an_overrun_and_still_timed(tools, report, tmp_path):
    short = _report(_build(tmp_path, f"-DBOARD_TICKS={TICKS}", f"-DBOARD_TICK_CLOCKS={SHORT_TICK_CLOCKS}"))
    assert short["board"]["tick_clocks"] == str(SHORT_TICK_CLOCKS)
    # Every step with an IMM cycle misses its deadline (the first, without one, fits); all still run,
    # back to back, with the same u.
    assert int(short["steps"]["steps"]) == TICKS and int(short["steps"]["overruns"]) == TICKS - 1
    assert short["steps"]["u_fnv1a"] == report["steps"]["u_fnv1a"]
    # SysTick cannot time a step during which it reloaded: those are left out and counted.
    assert int(short["step_systick_unmeasured"]["step_systick_unmeasured"]) == TICKS - 1
    assert int(report["step_systick_unmeasured"]["step_systick_unmeasured"]) == 0


def test_the_uart_report_is_the_semihosting_report(tools, report, tmp_path):
    # -DBOARD_REPORT=uart: the same report on USART1 (QEMU's first serial port), for a board without a
    # debugger; the program then idles for ever, so QEMU is stopped once the last line is out.
    elf = _build(tmp_path, f"-DBOARD_TICKS={TICKS}", "-DBOARD_REPORT=uart")
    command = ["qemu-system-arm", "-M", "netduinoplus2", "-display", "none", "-monitor", "none"]
    command += ["-serial", "stdio", "-icount", f"shift={ICOUNT_SHIFT},sleep=off", "-kernel", str(elf)]
    lines = []
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True) as qemu:
        try:
            for line in qemu.stdout:
                lines.append(line.rstrip("\n"))
                if line.startswith("end "):
                    break
        finally:
            qemu.kill()
    assert lines == report["_text"].splitlines()


def test_without_icount_the_run_still_completes(elf):
    # QEMU's clock is then the host's: overruns and SysTick times are the host's and not checked.
    out = _run(elf)
    assert f"steps={TICKS} " in out and "nonfinite_u=0" in out and "dwt=not-counting" in out
