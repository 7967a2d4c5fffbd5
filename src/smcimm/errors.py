"""Exceptions shared by the simulation front end and its backends."""

from __future__ import annotations

__all__ = ["BackendUnavailableError"]


class BackendUnavailableError(RuntimeError):
    """The requested simulation backend exists in name but cannot run (no compiler, refused build, ...)."""
