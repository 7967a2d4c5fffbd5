"""The default runtime tuning of the controller steps, read from the paper's scenario file.

``model/scenarios/paper.toml`` is the one place the defaults are written ([controller] and [imm]); the
generator copies them into the manifest (``generated/smcimm_manifest.json``, read by the runtime) and
into the embedded C's ``smcimm_default_tuning`` and ``smcimm_f32_default_tuning`` (the single-precision
API takes the same values as float constants, with ``z_limit`` capped at its largest accepted value,
:meth:`codegen.precision.EmbeddedPrecision.default_z_limit`). Nothing else types them.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from model.parameters import DEFAULT_PARAMETER_FILE

__all__ = ["DEFAULT_TUNING_FILE", "TuningDefaultsError", "default_tuning"]

#: Scenario file whose [controller] and [imm] tables hold the default tuning.
DEFAULT_TUNING_FILE = DEFAULT_PARAMETER_FILE.parent / "scenarios" / "paper.toml"


class TuningDefaultsError(ValueError):
    """The scenario file does not hold a usable default tuning (names the file and the key)."""


def _number(path: Path, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TuningDefaultsError(f"{path}: key {key!r}: expected a finite number, got {value!r}")
    return float(value)


def _matrix(path: Path, key: str, value: Any, rows: int, cols: int) -> list[list[float]]:
    if not isinstance(value, list) or len(value) != rows or any(
            not isinstance(row, list) or len(row) != cols for row in value):
        raise TuningDefaultsError(f"{path}: key {key!r}: expected a {rows} x {cols} array, got {value!r}")
    return [[_number(path, key, v) for v in row] for row in value]


def default_tuning(n_modes: int, path: str | Path = DEFAULT_TUNING_FILE) -> dict[str, Any]:
    """The default tuning of ``n_modes`` IMM modes, as plain numbers.

    Parameters
    ----------
    n_modes : int
        r; the file's transition matrix must be r x r.
    path : str or Path
        Scenario file (default ``model/scenarios/paper.toml``).

    Returns
    -------
    dict
        ``epsilon``, ``u_max`` [rad/s], ``v_max`` (3,), ``mu_floor``, ``use_estimate`` (bool),
        ``z_limit``, ``transition`` (r, r), ``Q``, ``R`` (3, 3): the keys of the tuning layout.

    Raises
    ------
    TuningDefaultsError
        Unreadable file, missing key or wrong shape.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
        controller, imm = data["controller"], data["imm"]
        return {
            "epsilon": _number(path, "controller.epsilon", controller["epsilon"]),
            "u_max": _number(path, "controller.u_max_rad_s", controller["u_max_rad_s"]),
            "v_max": _matrix(path, "controller.v_max", [controller["v_max"]], 1, 3)[0],
            "mu_floor": _number(path, "imm.mu_floor", imm["mu_floor"]),
            "use_estimate": controller["input"] == "estimate",
            "z_limit": _number(path, "controller.z_limit", controller["z_limit"]),
            "transition": _matrix(path, "imm.transition", imm["transition"], n_modes, n_modes),
            "Q": _matrix(path, "imm.process_noise_covariance", imm["process_noise_covariance"], 3, 3),
            "R": _matrix(path, "imm.measurement_noise_covariance", imm["measurement_noise_covariance"], 3, 3),
        }
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise TuningDefaultsError(f"{path}: expected a readable TOML scenario file ({exc})") from None
    except (KeyError, TypeError) as exc:
        raise TuningDefaultsError(f"{path}: expected the default tuning in [controller] and [imm], "
                                  f"missing {exc}") from None
