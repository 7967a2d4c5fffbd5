"""Compile C sources with the system compiler: atomic outputs, clear errors.

Every output is written to a temporary file beside its target and renamed into place, so a failed or
interrupted compile never leaves a half-written library (``casadi.external`` caches libraries by path:
a path must never change content while a process may have it loaded).

Sanitizers: with ``SMCIMM_SANITIZE=1`` in the environment every compile adds :func:`sanitizer_flags`,
AddressSanitizer and UndefinedBehaviorSanitizer in an executable, UndefinedBehaviorSanitizer alone in a
shared library, each aborting at its first report (``.ci/run`` runs the C-level tests so, with GCC).
A shared library is loaded into Python (ctypes, ``casadi.external``), where ASan's runtime would have to
be the process's first library, an ``LD_PRELOAD`` of libasan under the interpreter; and then CasADi's
first plugin load aborts the process (CasADi opens its plugins with ``RTLD_DEEPBIND``, which ASan's
runtime refuses). GCC's UBSan runtime is linked into the library and works loaded late.
Clang links no UBSan runtime into a shared library: use GCC (``CC=gcc``) for a sanitized library.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "CompileError",
    "CompilerNotFoundError",
    "CompileSettings",
    "find_compiler",
    "compile_c",
    "STRICT_FLAGS",
    "HOST_FLAGS",
    "SANITIZE_VARIABLE",
    "sanitizer_flags",
]

#: The warning contract of the C the project compiles itself (simulation library, rollout loops, example).
STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2")
#: Extra flags for code that only ever runs on the machine that builds it (the simulation library in
#: build/ and the benchmark's plain C loop): the build machine's instruction set with generic
#: scheduling. The results are bit-identical to a portable build (tested): the sources are compiled
#: with -std=c99, which turns floating-point contraction (FMA) off, and -O2 never reassociates.
#: What it buys on x86-64 with AVX is the three-operand encoding (fewer register copies).
HOST_FLAGS = ("-march=native", "-mtune=generic")
#: Environment variable: ``1`` compiles everything with :func:`sanitizer_flags` (module docstring).
SANITIZE_VARIABLE = "SMCIMM_SANITIZE"
#: -fno-sanitize-recover=all: the first report aborts the program (a failing exit, not a line on stderr
#: that a passing test would ignore); a frame pointer for ASan's stack traces.
_EXECUTABLE_SANITIZERS = (
    "-fsanitize=address,undefined",
    "-fno-sanitize-recover=all",
    "-fno-omit-frame-pointer",
)
_SHARED_SANITIZERS = ("-fsanitize=undefined", "-fno-sanitize-recover=all")


def sanitizer_flags(shared: bool = False) -> tuple[str, ...]:
    """The sanitizer flags of a compile under ``$SMCIMM_SANITIZE`` (none when unset, empty or ``0``):
    ASan and UBSan for an executable, UBSan for a ``shared`` library (module docstring). The
    sanitizers change no floating-point result: neither instruments floating-point arithmetic
    (float-divide-by-zero and float-cast-overflow are not part of -fsanitize=undefined)."""
    if os.environ.get(SANITIZE_VARIABLE, "") in ("", "0"):
        return ()
    return _SHARED_SANITIZERS if shared else _EXECUTABLE_SANITIZERS


class CompileError(RuntimeError):
    """The C compiler failed; the message carries the command and the compiler's output."""


class CompilerNotFoundError(CompileError):
    """No C compiler was found (set ``CC`` or install gcc/clang)."""


@dataclass(frozen=True)
class CompileSettings:
    """How to invoke the compiler.

    Attributes
    ----------
    compiler : str or None
        Executable; default ``$CC``, else the first of ``cc``, ``gcc``, ``clang`` on ``PATH``.
    optimisation : str
        E.g. ``"-O2"``.
    extra_flags : tuple of str
        Appended to every command (e.g. ``("-march=native",)``).
    timeout : float
        Seconds per compiler run.
    """

    compiler: str | None = None
    optimisation: str = "-O2"
    extra_flags: tuple[str, ...] = ()
    timeout: float = 300.0

    @classmethod
    def host(cls, **changes) -> CompileSettings:
        """Settings with :data:`HOST_FLAGS` (the default of the simulation library's build)."""
        return cls(extra_flags=HOST_FLAGS, **changes)

    @property
    def flags(self) -> tuple[str, ...]:
        """Optimisation and extra flags, and a shared library's sanitizers under ``$SMCIMM_SANITIZE``:
        what, besides the sources, decides the compiled library (so a sanitized library has a path of
        its own)."""
        return (self.optimisation, *self.extra_flags, *sanitizer_flags(shared=True))

    def portable(self) -> CompileSettings:
        """The same settings without :data:`HOST_FLAGS`."""
        return dataclasses.replace(
            self, extra_flags=tuple(f for f in self.extra_flags if f not in HOST_FLAGS)
        )


def find_compiler(settings: CompileSettings = CompileSettings()) -> str:
    """Path of the C compiler, or raise :class:`CompilerNotFoundError`.

    ``settings.compiler``, else ``$CC``, else the first of ``cc``, ``gcc``, ``clang``: a compiler that is
    named and missing is an error, not a reason to quietly use another one.
    """
    named = settings.compiler or os.environ.get("CC")
    candidates = [named] if named else ["cc", "gcc", "clang"]
    for name in candidates:
        if name:
            path = shutil.which(name)
            if path:
                return path
    tried = ", ".join(c for c in candidates if c)
    raise CompilerNotFoundError(
        f"no C compiler found (tried {tried}); install gcc or set CC. "
        "The reference backend (--backend reference) does not need one."
    )


def compile_c(
    sources: Sequence[Path],
    output: Path,
    *,
    shared: bool = False,
    flags: Sequence[str] = (),
    include_dirs: Sequence[Path] = (),
    settings: CompileSettings = CompileSettings(),
) -> Path:
    """Compile and link ``sources`` into ``output`` (an executable, or a shared library if ``shared``).

    Parameters
    ----------
    sources : sequence of Path
    output : Path
        Target; written atomically (temporary file in the same directory, then ``os.replace``).
    shared : bool
        Build a shared library (``-shared -fPIC``).
    flags : sequence of str
        Extra compiler flags (before the sources).
    include_dirs : sequence of Path
    settings : CompileSettings

    Returns
    -------
    Path
        ``output``.

    Raises
    ------
    CompilerNotFoundError, CompileError
    """
    compiler = find_compiler(settings)
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{output.name}.", suffix=".tmp", dir=output.parent)
    os.close(fd)
    command = [
        compiler,
        settings.optimisation,
        *flags,
        *settings.extra_flags,
        *sanitizer_flags(shared),
        *(f"-I{d}" for d in include_dirs),
        *(["-shared", "-fPIC"] if shared else []),
        *(str(s) for s in sources),
        "-o",
        tmp_name,
        # libm when linking only: Clang reports a linker input of a compile-only (-c) run, an error
        # under -Werror.
        *([] if "-c" in flags else ["-lm"]),
    ]
    try:
        result = subprocess.run(command, capture_output=True, text=True, timeout=settings.timeout)
        if result.returncode != 0:
            raise CompileError(
                f"C compile failed (exit {result.returncode}): {' '.join(command)}\n"
                f"{result.stderr.strip() or result.stdout.strip()}"
            )
        os.chmod(tmp_name, 0o755)
        os.replace(tmp_name, output)
    except subprocess.TimeoutExpired as exc:
        raise CompileError(f"C compile timed out after {settings.timeout} s: {' '.join(command)}") from exc
    except OSError as exc:
        raise CompileError(f"could not run the C compiler: {' '.join(command)}: {exc}") from exc
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return output
