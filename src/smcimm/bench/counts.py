"""Instruction counts of the embedded API's controller steps with valgrind's callgrind (gcc -O2, baseline
x86-64 and, where the CPU runs it, x86-64-v3): a driver calls the step once more vs not, after warm-up
steps, with binding at load time, so the difference is one step's instructions."""

from __future__ import annotations

import platform
import re
import shutil
import subprocess
from pathlib import Path

from smcimm.sim.compiled.toolchain import compile_c

__all__ = ["instruction_counts", "cpu_runs_x86_64_v3", "X86_64_V3_FLAGS"]

#: The counting driver (``c/count_steps.c``).
COUNT_DRIVER_SOURCE = Path(__file__).resolve().parent / "c" / "count_steps.c"


def _callgrind(exe: Path, args: list[str]) -> int:
    result = subprocess.run(
        ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", str(exe), *args],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if result.returncode != 0:
        raise RuntimeError(f"valgrind failed: {result.stderr[-500:]}")
    match = re.search(r"(?:Collected|I\s+refs)\s*:\s*([\d,]+)", result.stderr)
    if match is None:
        raise RuntimeError(f"no instruction count in valgrind output: {result.stderr[-500:]}")
    return int(match.group(1).replace(",", ""))


def instruction_counts(sources: Path, work: Path, settings) -> dict[str, int] | None:
    """Instructions of one SMC-IMM step (valid and held measurement) and one SMC step of the embedded API
    in ``sources``, compiled in ``work`` with ``settings``; None without valgrind."""
    if shutil.which("valgrind") is None:
        return None
    exe = compile_c(
        [COUNT_DRIVER_SOURCE, sources / "smcimm_embedded.c"],
        work / "count",
        flags=["-std=c99", "-Wl,-z,now"],
        include_dirs=[sources],
        settings=settings,
    )
    return {
        key: _callgrind(exe, [arg, "1"]) - _callgrind(exe, [arg, "0"])
        for key, arg in (("smc_imm", "imm"), ("smc_imm_held", "held"), ("smc", "smc"))
    }


#: /proc/cpuinfo flags of the x86-64-v3 level (AVX2, FMA, BMI1/2, F16C, LZCNT, MOVBE, XSAVE).
X86_64_V3_FLAGS = frozenset({"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"})


def cpu_runs_x86_64_v3(cpuinfo: str | Path = "/proc/cpuinfo") -> bool:
    """True on an x86-64 CPU whose flags include every x86-64-v3 feature (a -march=x86-64-v3 binary
    would die of SIGILL elsewhere)."""
    if platform.machine() != "x86_64":
        return False
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return False
    flags = re.search(r"^flags\s*:(.*)$", text, flags=re.M)
    return flags is not None and X86_64_V3_FLAGS <= set(flags.group(1).split())
