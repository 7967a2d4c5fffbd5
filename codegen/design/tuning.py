"""The default runtime tuning of the controller steps, read from the paper's scenario file.

``model/eha/scenarios/paper.toml`` is the one place the defaults are written ([controller] and [imm]); the
generator copies them into the manifest (``generated/smcimm_manifest.json``, read by the runtime) and
into the embedded C's ``smcimm_default_tuning`` and ``smcimm_f32_default_tuning`` (the single-precision
API takes the same values as float constants, with ``z_limit`` capped at its largest accepted value,
:meth:`codegen.emit.precision.EmbeddedPrecision.default_z_limit`). Nothing else types them.

The transition matrix is sized from the plant's modes: the file writes ``transition = { stay = p }``
(:mod:`model.mode_prior`, the same function the runtime's scenario loader uses, so the generated C's
default and the simulation's matrix are the same bits), and a fault mode added to the parameter file
needs no edit here. A written-out matrix is used as it is when it is r x r; a matrix of another size
gives its stay probability (its diagonal, which must then be one value) to the same rule. A per-mode
table ``{ stay = { MODE = p } }`` is for scenario files: the generated default takes one stay
probability for every mode.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from model import mode_prior
from model.errors import ModelInputError, read_toml
from model.parameters import DEFAULT_PARAMETER_FILE

__all__ = ["DEFAULT_TUNING_FILE", "TuningDefaultsError", "default_transition", "default_tuning"]

#: Scenario file whose [controller] and [imm] tables hold the default tuning.
DEFAULT_TUNING_FILE = DEFAULT_PARAMETER_FILE.parent / "scenarios" / "paper.toml"


class TuningDefaultsError(ModelInputError):
    """The scenario file does not hold a usable default tuning (one line naming the file, the key and
    what was expected): bad input, exit status 2 of the generator."""


def _number(path: Path, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TuningDefaultsError(path, key, "a finite number", value)
    return float(value)


def _matrix(path: Path, key: str, value: Any, rows: int, cols: int) -> list[list[float]]:
    if (
        not isinstance(value, list)
        or len(value) != rows
        or any(not isinstance(row, list) or len(row) != cols for row in value)
    ):
        raise TuningDefaultsError(path, key, f"a {rows} x {cols} array", value)
    return [[_number(path, key, v) for v in row] for row in value]


def _stay(path: Path, value: Any) -> float:
    """The stay probability of the file's transition: ``{ stay = p }`` or a square matrix with one
    value on its diagonal."""
    if isinstance(value, dict):
        if isinstance(value.get("stay"), dict):
            raise TuningDefaultsError(
                path,
                "imm.transition.stay",
                "one stay probability for every mode (a per-mode table is for scenario files; the "
                "generated default tuning takes one number)",
                value["stay"],
            )

        def fail(key: str, expected: str, got: object = ...) -> TuningDefaultsError:
            return TuningDefaultsError(path, key, expected, got)

        return mode_prior.stay_probabilities(fail, "imm.transition", value, ("nominal",))[0]
    n = len(value) if isinstance(value, list) else 0
    diagonal = {v for v in (row[i] for i, row in enumerate(_matrix(path, "imm.transition", value, n, n)))}
    if len(diagonal) != 1:
        raise TuningDefaultsError(
            path,
            "imm.transition",
            "one stay probability on the diagonal to derive another mode count's default",
            value,
        )
    stay = diagonal.pop()
    if not 0.0 < stay <= 1.0:
        raise TuningDefaultsError(path, "imm.transition", "a stay probability in (0, 1]", stay)
    return stay


def default_transition(n_modes: int, value: Any, path: Path = DEFAULT_TUNING_FILE) -> list[list[float]]:
    """The default r x r transition from the file's ``imm.transition``: the matrix itself when it is
    r x r, else the stay probability p on the diagonal and (1 - p) / (r - 1) elsewhere
    (:func:`model.mode_prior.stay_transition`; [[1.0]] for r = 1)."""
    if isinstance(value, list) and len(value) == n_modes:
        return _matrix(path, "imm.transition", value, n_modes, n_modes)
    return mode_prior.stay_transition([_stay(path, value)] * n_modes)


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
        Unreadable file or TOML syntax error (with its line and column), missing key or wrong shape.
    """
    path = Path(path)
    _, data = read_toml(path, TuningDefaultsError)

    def get(dotted: str) -> Any:
        table, name = dotted.split(".")
        section = data.get(table)
        if not isinstance(section, dict) or name not in section:
            raise TuningDefaultsError(path, dotted, "a value of the default tuning (key is missing)")
        return section[name]

    return {
        "epsilon": _number(path, "controller.epsilon", get("controller.epsilon")),
        "u_max": _number(path, "controller.u_max_rad_s", get("controller.u_max_rad_s")),
        "v_max": _matrix(path, "controller.v_max", [get("controller.v_max")], 1, 3)[0],
        "mu_floor": _number(path, "imm.mu_floor", get("imm.mu_floor")),
        "use_estimate": get("controller.input") == "estimate",
        "z_limit": _number(path, "controller.z_limit", get("controller.z_limit")),
        "transition": default_transition(n_modes, get("imm.transition"), path),
        "Q": _matrix(path, "imm.process_noise_covariance", get("imm.process_noise_covariance"), 3, 3),
        "R": _matrix(path, "imm.measurement_noise_covariance", get("imm.measurement_noise_covariance"), 3, 3),
    }
