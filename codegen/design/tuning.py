"""The default runtime tuning of the controller steps, read from the paper's scenario file.

``model/eha/scenarios/paper.toml`` is the one place the defaults are written ([controller] and [imm]); the
generator copies them into the manifest (``generated/smcimm_manifest.json``, read by the runtime) and
into the embedded C's ``smcimm_default_tuning`` and ``smcimm_f32_default_tuning`` (the single-precision
API takes the same values as float constants, with ``z_limit`` capped at its largest accepted value,
:meth:`codegen.emit.precision.EmbeddedPrecision.default_z_limit`). Nothing else types them.

The transition matrix of a model with another number of modes than the file's: the file's stay
probability (its diagonal, which must then be one value) on the diagonal and the rest of each row
spread evenly over the other modes, the scenario format's ``{ stay = p }``; ``[[1.0]]`` for one mode.
The file may also give ``transition = { stay = p }`` itself.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import tomllib

from model.parameters import DEFAULT_PARAMETER_FILE

__all__ = ["DEFAULT_TUNING_FILE", "TuningDefaultsError", "default_transition", "default_tuning"]

#: Scenario file whose [controller] and [imm] tables hold the default tuning.
DEFAULT_TUNING_FILE = DEFAULT_PARAMETER_FILE.parent / "scenarios" / "paper.toml"


class TuningDefaultsError(ValueError):
    """The scenario file does not hold a usable default tuning (names the file and the key)."""


def _number(path: Path, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TuningDefaultsError(f"{path}: key {key!r}: expected a finite number, got {value!r}")
    return float(value)


def _matrix(path: Path, key: str, value: Any, rows: int, cols: int) -> list[list[float]]:
    if (
        not isinstance(value, list)
        or len(value) != rows
        or any(not isinstance(row, list) or len(row) != cols for row in value)
    ):
        raise TuningDefaultsError(f"{path}: key {key!r}: expected a {rows} x {cols} array, got {value!r}")
    return [[_number(path, key, v) for v in row] for row in value]


def _stay(path: Path, value: Any) -> float:
    """The stay probability of the file's transition: ``{ stay = p }`` or a square matrix with one
    value on its diagonal."""
    if isinstance(value, dict):
        stay = _number(path, "imm.transition.stay", value.get("stay"))
    else:
        n = len(value) if isinstance(value, list) else 0
        diagonal = {v for v in (row[i] for i, row in enumerate(_matrix(path, "imm.transition", value, n, n)))}
        if len(diagonal) != 1:
            raise TuningDefaultsError(
                f"{path}: key 'imm.transition': expected one stay probability on the "
                f"diagonal to derive another mode count's default, got {value!r}"
            )
        stay = diagonal.pop()
    if not 0.0 < stay <= 1.0:
        raise TuningDefaultsError(
            f"{path}: key 'imm.transition': expected a stay probability in (0, 1], got {stay!r}"
        )
    return stay


def default_transition(n_modes: int, value: Any, path: Path = DEFAULT_TUNING_FILE) -> list[list[float]]:
    """The default r x r transition from the file's ``imm.transition``: the matrix itself when it is
    r x r, else the stay probability p on the diagonal and (1 - p) / (r - 1) elsewhere ([[1.0]] for
    r = 1)."""
    if isinstance(value, list) and len(value) == n_modes:
        return _matrix(path, "imm.transition", value, n_modes, n_modes)
    stay = _stay(path, value)
    if n_modes == 1:
        return [[1.0]]
    other = (1.0 - stay) / (n_modes - 1)
    return [[stay if i == j else other for j in range(n_modes)] for i in range(n_modes)]


def default_tuning(n_modes: int, path: str | Path = DEFAULT_TUNING_FILE) -> dict[str, Any]:
    """The default tuning of ``n_modes`` IMM modes, as plain numbers.

    Parameters
    ----------
    n_modes : int
        r; a transition matrix of the file that is not r x r gives its stay probability
        (:func:`default_transition`).
    path : str or Path
        Scenario file (default ``model/eha/scenarios/paper.toml``).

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
            "transition": default_transition(n_modes, imm["transition"], path),
            "Q": _matrix(path, "imm.process_noise_covariance", imm["process_noise_covariance"], 3, 3),
            "R": _matrix(path, "imm.measurement_noise_covariance", imm["measurement_noise_covariance"], 3, 3),
        }
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise TuningDefaultsError(f"{path}: expected a readable TOML scenario file ({exc})") from None
    except (KeyError, TypeError) as exc:
        raise TuningDefaultsError(
            f"{path}: expected the default tuning in [controller] and [imm], missing {exc}"
        ) from None
