"""Settings of a generator run (frozen: built once from the command line, never mutated)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from model.parameters import DEFAULT_PARAMETER_FILE

__all__ = ["REPOSITORY_ROOT", "DEFAULT_OUT_DIR", "GenerateSettings"]


def _checkout() -> Path | None:
    root = Path(__file__).resolve().parents[1]
    return root if (root / "pyproject.toml").is_file() else None


#: The checkout this package lives in (``pyproject.toml`` beside it), or None when installed from a wheel.
REPOSITORY_ROOT = _checkout()
#: The checkout's generated/, or ./generated when installed (never into the installed packages).
DEFAULT_OUT_DIR = (REPOSITORY_ROOT or Path.cwd()) / "generated"


@dataclass(frozen=True)
class GenerateSettings:
    """One run of ``python -m codegen``.

    Attributes
    ----------
    params : Path
        Parameter file (default ``model/eha/eha.toml``).
    out_dir : Path
        Output directory (default ``generated/``).
    check : bool
        Compare instead of writing.
    quiet : bool
        Do not print the matrices.
    debug : bool
        Print the traceback of a generator error.
    """

    params: Path = DEFAULT_PARAMETER_FILE
    out_dir: Path = DEFAULT_OUT_DIR
    check: bool = False
    quiet: bool = False
    debug: bool = False
