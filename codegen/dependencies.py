"""The generator's third-party packages, and the message for a Python that lacks one (a run with the
system's Python instead of the project's environment)."""

from __future__ import annotations

import sys

__all__ = ["DEPENDENCIES", "ERROR_PREFIX", "WARNING_PREFIX", "missing_dependency"]

#: Prefix of every error message of the generator (one line each): ``codegen: error: <message>``.
ERROR_PREFIX = "codegen: error:"
#: Prefix of every warning of the generator (one line each, exit status unchanged):
#: ``codegen: warning: <message>``.
WARNING_PREFIX = "codegen: warning:"

#: Top-level names of the packages the generator and the model import (in pyproject.toml's dependencies).
DEPENDENCIES = frozenset({"casadi", "numpy", "sympy"})


def missing_dependency(exc: BaseException) -> str | None:
    """One line for ``exc`` if it is the import failure of a package of :data:`DEPENDENCIES`, else None
    (a failing import of anything else is a broken generator)."""
    name = exc.name if isinstance(exc, ModuleNotFoundError) else None
    package = (name or "").split(".")[0]
    if package not in DEPENDENCIES:
        return None
    return (
        f"{package} is not installed in {sys.executable}; run the Python of the project's environment, "
        f"or install the project there: pip install -e ."
    )
