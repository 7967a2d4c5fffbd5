"""Cross-compilation of the embedded API and the closed-loop driver with arm-none-eabi-gcc and newlib,
and the host build of the same driver."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from smcimm.io import resources
from smcimm.targets.boards import Board

__all__ = [
    "TargetError",
    "ToolchainMissingError",
    "INSTALL_HINT",
    "ApiFiles",
    "PACKAGE_DIR",
    "GENERATED_DIR",
    "COMMON_FLAGS",
    "OPTIMISATION_FLAGS",
    "HOST_FLAGS",
    "target_flags",
    "find_toolchain",
    "api_files",
    "compiler_version",
    "cross_build",
    "host_build",
    "run_host",
    "object_sizes",
    "undefined_symbols",
    "generated_sources",
]

PACKAGE_DIR = Path(__file__).resolve().parent
#: The generated tree (:func:`smcimm.io.resources.generated_dir`: the checkout's generated/, or the installed
#: package smcimm_generated).
GENERATED_DIR = resources.generated_dir()
INSTALL_HINT = "apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
#: Flags of every build, host and target: ISO C99 (so no FMA contraction), warnings as in the README.
COMMON_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic")
#: GCC flags given after the optimisation level (the ones smcimm.mk names SMCIMM_GCC_OPTFLAGS): no
#: errno, so that sqrt is the bare instruction, and registers renamed after allocation. Neither
#: changes a result; the host reference is built with them too.
OPTIMISATION_FLAGS = ("-fno-math-errno", "-frename-registers")
#: The host reference build's flags after its optimisation level: no FMA contraction, as CasADi's
#: simulation code is built.
HOST_FLAGS = (*OPTIMISATION_FLAGS, *COMMON_FLAGS, "-ffp-contract=off")


def target_flags(board: Board, opt: str) -> list[str]:
    """Compiler flags of every file of a firmware build for ``board`` at ``opt`` (as target.json
    records them)."""
    return [*board.cpu_flags, opt, *OPTIMISATION_FLAGS, *COMMON_FLAGS]


_SUPPORT_SOURCES = ("startup.c", "stack_paint.c")


class TargetError(Exception):
    """A target build or run failed (message: one line)."""


class ToolchainMissingError(TargetError):
    """arm-none-eabi-gcc, newlib or qemu-system-arm is not installed."""


@dataclass(frozen=True)
class ApiFiles:
    """The embedded API of one precision in the generated tree.

    Attributes
    ----------
    precision : str
        ``"single"`` or ``"double"``.
    header, source : Path
        The API's header and the translation unit compiled for the controller object.
    real : str
        C type of the API's reals (the driver's ``DRIVER_REAL``).
    prefix : str
        Prefix of the API's type and function names (the driver's ``DRIVER_API_PREFIX``).
    defines : tuple of str
        ``-D`` flags selecting the precision when one source serves both.
    """

    precision: str
    header: Path
    source: Path
    real: str
    prefix: str
    defines: tuple[str, ...] = ()


def find_toolchain() -> dict[str, str]:
    """Paths of arm-none-eabi-gcc, -size, -objdump, qemu-system-arm; newlib's rdimon.specs checked.

    Raises
    ------
    ToolchainMissingError
        One line naming what is missing and the apt-get command that installs it.
    """
    tools = {
        name: shutil.which(name)
        for name in ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-objdump", "qemu-system-arm")
    }
    missing = [name for name, path in tools.items() if path is None]
    if not missing:
        specs = _run([tools["arm-none-eabi-gcc"], "-print-file-name=rdimon.specs"]).strip()
        if not os.path.isabs(specs):
            missing.append("newlib (rdimon.specs)")
    if missing:
        raise ToolchainMissingError(f"{', '.join(missing)} not found; install the toolchain: {INSTALL_HINT}")
    return tools


def api_files(precision: str, generated: Path = GENERATED_DIR) -> ApiFiles | None:
    """The generated embedded API of ``precision``, or None when the tree has none."""
    if precision == "double":
        header, source = generated / "smcimm_embedded.h", generated / "smcimm_embedded.c"
        return ApiFiles("double", header, source, "double", "smcimm_") if source.is_file() else None
    header, source = generated / "smcimm_embedded_f32.h", generated / "smcimm_embedded_f32.c"
    if source.is_file() and header.is_file():
        return ApiFiles("single", header, source, "float", "smcimm_f32_")
    return None


def compiler_version(compiler: str) -> str:
    """First line of ``compiler --version``."""
    return _run([compiler, "--version"]).splitlines()[0].strip()


def _run(command: Sequence[str], cwd: Path | None = None, stderr_lines: list[str] | None = None) -> str:
    """stdout of ``command``; its stderr lines appended to ``stderr_lines`` if given."""
    try:
        done = subprocess.run(list(map(str, command)), cwd=cwd, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise TargetError(f"cannot run {command[0]}: {exc}") from None
    if done.returncode != 0:
        first = (done.stderr.strip() or done.stdout.strip() or "no output").splitlines()
        raise TargetError(
            f"{Path(str(command[0])).name} failed (exit {done.returncode}): {' | '.join(first[:3])}"
        )
    if stderr_lines is not None:
        stderr_lines.extend(done.stderr.splitlines())
    return done.stdout


def _driver_defines(api: ApiFiles, steps: int, trace: bool, paint: bool) -> list[str]:
    return [
        f'-DDRIVER_API_HEADER="{api.header.name}"',
        f"-DDRIVER_API_PREFIX={api.prefix}",
        f"-DDRIVER_REAL={api.real}",
        f"-DDRIVER_STEPS={steps}",
        f"-DDRIVER_TRACE={int(trace)}",
        f"-DDRIVER_PAINT={int(paint)}",
        *api.defines,
    ]


def cross_build(
    board: Board,
    api: ApiFiles,
    tools: dict[str, str],
    work: Path,
    opt: str,
    runs: dict[str, tuple[int, bool, bool]],
    warnings: list[str],
) -> dict[str, Path]:
    """Compile the controller object once (with ``-fstack-usage``; its warnings appended to
    ``warnings``) and link it into one driver executable per entry of ``runs`` (name -> (steps, trace,
    paint)). The start-up, stack-painting and driver files are compiled with ``-Werror``.

    Returns
    -------
    dict
        ``"controller"``: the controller object; each run name: its ELF file.
    """
    gcc = tools["arm-none-eabi-gcc"]
    flags = target_flags(board, opt)
    include = ["-I", str(api.header.parent), "-I", str(GENERATED_DIR), "-I", str(PACKAGE_DIR)]
    controller = work / "controller.o"
    _run(
        [gcc, *flags, *api.defines, "-fstack-usage", *include, "-c", api.source, "-o", controller],
        cwd=work,
        stderr_lines=warnings,
    )
    support = []
    for name in _SUPPORT_SOURCES:
        obj = work / (Path(name).stem + ".o")
        _run([gcc, *flags, "-Werror", "-c", PACKAGE_DIR / name, "-o", obj], cwd=work)
        support.append(obj)
    built = {"controller": controller}
    for run, (steps, trace, paint) in runs.items():
        driver = work / f"driver_{run}.o"
        _run(
            [
                gcc,
                *flags,
                "-Werror",
                *include,
                *_driver_defines(api, steps, trace, paint),
                "-c",
                PACKAGE_DIR / "driver.c",
                "-o",
                driver,
            ],
            cwd=work,
        )
        elf = work / f"driver_{run}.elf"
        _run(
            [
                gcc,
                *flags,
                "--specs=rdimon.specs",
                "-nostartfiles",
                "-T",
                PACKAGE_DIR / board.linker_script,
                *support,
                driver,
                controller,
                "-lm",
                "-o",
                elf,
            ],
            cwd=work,
        )
        built[run] = elf
    return built


def host_build(api: ApiFiles, work: Path, steps: int, opt: str) -> tuple[Path, str]:
    """The same driver and controller compiled with the host C compiler (``$CC``, else cc or gcc).

    Returns
    -------
    (Path, str)
        The executable and the compiler used.
    """
    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not compiler or not shutil.which(compiler):
        raise TargetError(f"no host C compiler found (CC={os.environ.get('CC')!r}) for the reference run")
    exe = work / "driver_host"
    _run(
        [
            compiler,
            opt,
            *HOST_FLAGS,
            "-I",
            str(api.header.parent),
            "-I",
            str(GENERATED_DIR),
            *_driver_defines(api, steps, False, False),
            PACKAGE_DIR / "driver.c",
            api.source,
            "-lm",
            "-o",
            exe,
        ],
        cwd=work,
    )
    return exe, compiler


def run_host(exe: Path) -> str:
    """stdout of the host driver."""
    return _run([exe])


def generated_sources(board: Board, api: ApiFiles, tools: dict[str, str], opt: str) -> list[str]:
    """Generated files the firmware build reads (the controller and the driver's dependencies),
    relative to the directory that holds the generated tree (in a checkout: the checkout), from the
    compiler's ``-MM`` output."""
    files: set[str] = set()
    for source, extra in (
        (api.source, list(api.defines)),
        (PACKAGE_DIR / "driver.c", [f'-DDRIVER_API_HEADER="{api.header.name}"']),
    ):
        deps = _run(
            [
                tools["arm-none-eabi-gcc"],
                *board.cpu_flags,
                opt,
                "-std=c99",
                *extra,
                "-I",
                str(api.header.parent),
                "-I",
                str(GENERATED_DIR),
                "-MM",
                source,
            ]
        )
        for token in deps.replace("\\\n", " ").split()[1:]:
            path = Path(token).resolve()
            if path.parent == GENERATED_DIR.resolve() or path.parent == api.header.parent.resolve():
                base = GENERATED_DIR.resolve().parent
                files.add(path.relative_to(base).as_posix() if path.is_relative_to(base) else str(path))
    return sorted(files)


def object_sizes(tools: dict[str, str], obj: Path) -> dict[str, int]:
    """text, data and bss bytes of ``obj`` (arm-none-eabi-size, Berkeley format)."""
    lines = _run([tools["arm-none-eabi-size"], obj]).splitlines()
    text, data, bss = (int(v) for v in re.split(r"\s+", lines[1].strip())[:3])
    return {"text_bytes": text, "data_bytes": data, "bss_bytes": bss}


def undefined_symbols(tools: dict[str, str], obj: Path) -> list[str]:
    """Symbols ``obj`` needs from elsewhere (libm, libgcc: ``__aeabi_d*`` is software double)."""
    nm = Path(tools["arm-none-eabi-size"]).with_name("arm-none-eabi-nm")
    return sorted(line.split()[-1] for line in _run([nm, "-u", obj]).splitlines() if line.strip())
