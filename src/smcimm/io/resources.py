"""Where the runtime's data lives: the generated tree, the scenarios, the build directory, outputs.

The one module that knows the layout. In a checkout (``src/smcimm`` beside ``generated/`` and
``pyproject.toml``) everything is in the checkout; installed from a wheel, ``generated/`` is the
package ``smcimm_generated`` and the scenarios are package data of ``model``. Nothing is imported to
find them (``importlib.util.find_spec`` only locates a package).
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

__all__ = [
    "BUILD_DIR_VARIABLE",
    "ResourceError",
    "checkout",
    "package_dir",
    "generated_dir",
    "scenarios_dir",
    "sweeps_dir",
    "build_dir",
    "output_dir",
]

#: Environment variable naming the directory of compiled libraries (overrides the default).
BUILD_DIR_VARIABLE = "SMCIMM_BUILD_DIR"
_PACKAGE = Path(__file__).resolve().parents[1]
_CHECKOUT = _PACKAGE.parent.parent


class ResourceError(FileNotFoundError):
    """A data directory of the installation is missing (a broken install or checkout)."""


def checkout() -> Path | None:
    """The checkout this package is used from (``src/smcimm`` with ``pyproject.toml`` and ``generated/``
    beside it), or None when installed."""
    root = _CHECKOUT
    if (
        _PACKAGE == root / "src" / "smcimm"
        and (root / "pyproject.toml").is_file()
        and (root / "generated").is_dir()
    ):
        return root
    return None


def package_dir(name: str) -> Path:
    """Directory of the top-level package ``name`` (e.g. ``"model"``, ``"codegen"``), not imported.

    Raises
    ------
    ResourceError
        Not installed.
    """
    spec = importlib.util.find_spec(name)
    locations = list(spec.submodule_search_locations or []) if spec is not None else []
    if not locations:
        raise ResourceError(f"package {name!r} not found: reinstall smcimm (`pip install .`)")
    return Path(locations[0]).resolve()


def generated_dir() -> Path:
    """The generated tree: ``<checkout>/generated``, else the installed package ``smcimm_generated``."""
    root = checkout()
    return root / "generated" if root is not None else package_dir("smcimm_generated")


def scenarios_dir() -> Path:
    """``model/eha/scenarios`` (the paper's scenario ``paper.toml``)."""
    return package_dir("model") / "eha" / "scenarios"


def sweeps_dir() -> Path:
    """``model/eha/sweeps`` (grids of scenario variants)."""
    return package_dir("model") / "eha" / "sweeps"


def build_dir() -> Path:
    """Directory of compiled libraries: ``$SMCIMM_BUILD_DIR``, else ``<checkout>/build``, else
    ``$XDG_CACHE_HOME/smcimm`` (``~/.cache/smcimm``): never inside an installed package."""
    named = os.environ.get(BUILD_DIR_VARIABLE)
    if named:
        return Path(named).expanduser()
    root = checkout()
    if root is not None:
        return root / "build"
    cache = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(cache) / "smcimm"


def output_dir() -> Path:
    """Base of default output paths (results/, REPRODUCTION.md): the checkout, else the working directory."""
    root = checkout()
    return root if root is not None else Path.cwd()
