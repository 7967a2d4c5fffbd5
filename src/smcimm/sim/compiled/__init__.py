"""Compiled C backend: the generated controller code as a shared library loaded with casadi.external.

* :func:`library_for` / :func:`build_library` compile a current generated tree into
  ``<build dir>/libsmcimm_<hash>_<digest>.so`` (``python -m smcimm build``; the simulation builds on
  first use); a stale tree is never compiled (see :mod:`smcimm.sim.compiled.library`).
* :class:`LibraryPolicy` says whether a missing library may be built (``--no-build``: refuse).
* :func:`rollout_compiled` runs a whole N-step closed loop in C in one call per 10^k chunk.
* :class:`CompiledBackend` / :func:`compiled_backend` implement ``smcimm.sim.simulate``'s backend protocol.
* :class:`SinglePrecisionBackend` / :func:`single_backend` (``precision="single"``): the float32 embedded
  API in a C closed loop around the double plant (:mod:`smcimm.sim.compiled.single`).
* :mod:`smcimm.sim.compiled.toolchain` finds and runs the C compiler.
"""

from smcimm.sim.compiled.backend import CompiledBackend, compiled_backend
from smcimm.sim.compiled.library import (
    LibraryError,
    LibraryPolicy,
    LibraryRefusedError,
    build_library,
    library_for,
    load_function,
)
from smcimm.sim.compiled.rollout import ClosedLoopStream, ImmInit, RolloutError, Tuning, rollout_compiled
from smcimm.sim.compiled.single import (
    SingleClosedLoop,
    SinglePrecisionBackend,
    rollout_single,
    single_backend,
)
from smcimm.sim.compiled.toolchain import CompileError, CompilerNotFoundError, CompileSettings

__all__ = [
    "ClosedLoopStream",
    "CompileError",
    "CompilerNotFoundError",
    "CompileSettings",
    "CompiledBackend",
    "ImmInit",
    "LibraryError",
    "LibraryPolicy",
    "LibraryRefusedError",
    "RolloutError",
    "Tuning",
    "build_library",
    "compiled_backend",
    "library_for",
    "load_function",
    "rollout_compiled",
    "SingleClosedLoop",
    "SinglePrecisionBackend",
    "rollout_single",
    "single_backend",
]
