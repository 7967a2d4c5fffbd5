"""Settings of a generator run (frozen: built once from the command line, never mutated)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from model.parameters import DEFAULT_PARAMETER_FILE

__all__ = ["REPOSITORY_ROOT", "DEFAULT_OUT_DIR", "GenerateSettings"]

#: The checkout this package lives in (the project is used from a clone with ``pip install -e``).
REPOSITORY_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT_DIR = REPOSITORY_ROOT / "generated"


@dataclass(frozen=True)
class GenerateSettings:
    """One run of ``python -m codegen``.

    Attributes
    ----------
    params : Path
        Parameter file (default ``model/eha.toml``).
    out_dir : Path
        Output directory (default ``generated/``).
    check : bool
        Compare instead of writing.
    quiet : bool
        Do not print the matrices.
    """

    params: Path = DEFAULT_PARAMETER_FILE
    out_dir: Path = DEFAULT_OUT_DIR
    check: bool = False
    quiet: bool = False
