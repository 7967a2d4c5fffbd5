"""Compiled C backend: the generated controller code as a shared library loaded with casadi.external.

* :func:`library_for_model` / :func:`build_library` compile the current sources into
  ``build/libsmcimm_<hash>_<digest>.so`` (``python -m codegen --build``; the simulation builds on first
  use); a stale ``generated/`` is never compiled (see :mod:`smcimm.compiled.library`).
* :class:`LibraryPolicy` says whether a missing library may be built (``--no-build``: refuse).
* :func:`rollout_compiled` runs a whole N-step closed loop in C in one call per 10^k chunk.
* :class:`CompiledBackend` / :func:`compiled_backend` implement ``smcimm.simulate``'s backend protocol.
"""

from codegen.ccompile import CompileError, CompilerNotFoundError, CompileSettings
from smcimm.compiled.backend import CompiledBackend, compiled_backend, controller_model
from smcimm.compiled.library import (BUILD_DIR, LibraryError, LibraryPolicy, LibraryRefusedError,
                                     build_library, current_source_hash, library_for_model, load_function)
from smcimm.compiled.rollout import ImmInit, RolloutError, Tuning, default_model, rollout_compiled

__all__ = [
    "BUILD_DIR", "CompileError", "CompilerNotFoundError", "CompileSettings", "CompiledBackend",
    "ImmInit", "LibraryError", "LibraryPolicy", "LibraryRefusedError", "RolloutError", "Tuning",
    "build_library", "compiled_backend", "controller_model", "current_source_hash", "default_model",
    "library_for_model", "load_function", "rollout_compiled",
]
