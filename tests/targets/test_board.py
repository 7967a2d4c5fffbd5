"""The firmware kit's board example (generated/board/stm32f4): built with CMake and its toolchain file
(arm-none-eabi-gcc, Cortex-M4F hard float) and run on QEMU's netduinoplus2 (an STM32F405) for 1,000
SysTick steps, as far as QEMU models the part.

QEMU 7.2 models the Cortex-M4's SysTick and SCB but neither the RCC (the PLL never reports lock) nor the
DWT cycle counter (CYCCNT reads 0): the example must say so instead of printing cycle numbers. With
``-icount shift=3,sleep=off`` QEMU's clock advances 2^3 ns per instruction and jumps over idle time, so
SysTick, and the example's SysTick-measured step, count instructions deterministically.

A CMake build and a QEMU run take about 10 s on this machine's shared cores: the tests are slow
(``.ci/run`` runs them). Without the tools they are skipped outside CI and fail in CI."""

from __future__ import annotations

import math
import os
import re
import shutil
import struct
import subprocess

import pytest

from codegen.design.tuning import default_tuning
from codegen.emit.example import BOARD_DIR
from smcimm.targets import INSTALL_HINT
from tests.conftest import REPOSITORY

pytestmark = pytest.mark.slow

BOARD = REPOSITORY / "generated" / BOARD_DIR
TOOLCHAIN_FILE = BOARD / "arm-none-eabi-cortex-m4f.cmake"
TOOLS = ("cmake", "arm-none-eabi-gcc", "arm-none-eabi-objcopy", "qemu-system-arm")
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


@pytest.fixture(scope="module")
def elf(tmp_path_factory):
    """The example built for 1,000 ticks, in a build directory outside generated/."""
    missing = _missing()
    if missing and os.environ.get("CI"):
        pytest.fail(f"CI without {', '.join(missing)}: .ci/run installs them ({INSTALL_HINT}, cmake)")
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed ({INSTALL_HINT}, cmake)")
    build = tmp_path_factory.mktemp("board")
    for command in (
        [
            "cmake",
            "-S",
            str(BOARD),
            "-B",
            str(build),
            f"-DCMAKE_TOOLCHAIN_FILE={TOOLCHAIN_FILE}",
            f"-DBOARD_TICKS={TICKS}",
        ],
        ["cmake", "--build", str(build)],
    ):
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        assert done.returncode == 0, f"{' '.join(command)}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return build / "smcimm_board.elf"


def _run(elf, *icount: str) -> str:
    command = ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none", "-serial", "none"]
    command += [*icount, "-semihosting-config", "enable=on,target=native", "-kernel", str(elf)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=QEMU_TIMEOUT_S, check=False)
    assert done.returncode == 0, f"exit {done.returncode}:\n{done.stdout}\n{done.stderr}"
    return done.stdout


@pytest.fixture(scope="module")
def report(elf) -> dict[str, dict[str, str]]:
    """The example's report under QEMU's instruction clock: first word of each line -> its key=value pairs."""
    out = _run(elf, "-icount", f"shift={ICOUNT_SHIFT},sleep=off")
    lines = {}
    for line in out.splitlines():
        pairs = dict(re.findall(r"(\w+)=(\S+)", line))
        lines[line.split("=", 1)[0].split()[0]] = pairs | {"_line": line}
    print(out)  # what QEMU allowed, in the test log (-s)
    return lines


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


def test_without_icount_the_run_still_completes(elf):
    # QEMU's clock is then the host's: overruns and SysTick times are the host's and not checked.
    out = _run(elf)
    assert f"steps={TICKS} " in out and "nonfinite_u=0" in out and "dwt=not-counting" in out
