"""The default runtime tuning of the controller steps, read from the paper's scenario file.

``model/eha/scenarios/paper.toml`` is the one place the defaults are written ([controller] and [imm]); the
generator copies them into the manifest (``generated/smcimm_manifest.json``, read by the runtime) and
into the embedded C's ``smcimm_default_tuning`` and ``smcimm_f32_default_tuning`` (the single-precision
API takes the same values as float constants, with ``z_limit`` capped at its largest accepted value,
:meth:`codegen.emit.precision.EmbeddedPrecision.default_z_limit`). Nothing else types them.

The transition matrix is sized from the plant's modes: the file writes ``transition = { stay = p }``
(:mod:`model.mode_prior`, the same function the runtime's scenario loader uses, so the generated C's
default and the simulation's matrix are the same bits), and a fault mode added to the parameter file
needs no edit here. A per-mode table ``{ stay = { MODE = p, ... } }`` names every mode of the plant
(the generator passes the mode names; the same rows as the scenario loader's). A written-out matrix is
used as it is when it is r x r; a matrix of another size gives its stay probability (its diagonal,
which must then be one value) to the same rule.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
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


def _stays(path: Path, value: Any, mode_names: Sequence[str]) -> tuple[float, ...]:
    """The stay probability of each mode from the file's transition: ``{ stay = p }``,
    ``{ stay = { MODE = p, ... } }`` (:func:`model.mode_prior.stay_probabilities`, as the scenario
    loader reads it) or a square matrix with one value on its diagonal."""
    if isinstance(value, dict):

        def fail(key: str, expected: str, got: object = ...) -> TuningDefaultsError:
            return TuningDefaultsError(path, key, expected, got)

        return mode_prior.stay_probabilities(fail, "imm.transition", value, mode_names)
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
    return (stay,) * len(mode_names)


def _mode_names(modes: int | Sequence[str], value: Any) -> tuple[str, ...]:
    """The mode names; for a bare count r, r placeholders, which serve the one-number forms only (the
    generator always passes the plant's names)."""
    if not isinstance(modes, int):
        return tuple(modes)
    if isinstance(value, dict) and isinstance(value.get("stay"), dict):
        raise ValueError("a per-mode stay table is read against the mode names: pass them, not a count")
    return tuple(f"mode {j}" for j in range(modes))


def default_transition(modes: int | Sequence[str], value: Any, path: Path | None = None) -> list[list[float]]:
    """The default r x r transition from the file's ``imm.transition``: the matrix itself when it is
    r x r, else row i with the stay probability p_i on the diagonal and (1 - p_i) / (r - 1) elsewhere
    (:func:`model.mode_prior.stay_transition`; [[1.0]] for r = 1), p_i one number for every mode or the
    per-mode table's entry of mode i.

    Parameters
    ----------
    modes : int or sequence of str
        The plant's mode names in order (r entries), or r (then a per-mode table is refused).
    value : Any
        The file's ``imm.transition``.
    path : Path, optional
        The file, for the error message (default :data:`DEFAULT_TUNING_FILE`).
    """
    path = DEFAULT_TUNING_FILE if path is None else path
    mode_names = _mode_names(modes, value)
    r = len(mode_names)
    if isinstance(value, list) and len(value) == r:
        return _matrix(path, "imm.transition", value, r, r)
    return mode_prior.stay_transition(_stays(path, value, mode_names))


def default_tuning(modes: int | Sequence[str], path: str | Path | None = None) -> dict[str, Any]:
    """The default tuning of the plant's IMM modes, as plain numbers.

    Parameters
    ----------
    modes : int or sequence of str
        The mode names in order (r entries; a per-mode stay table is read against them), or r;
        a transition matrix of the file that is not r x r gives its stay probability
        (:func:`default_transition`).
    path : str or Path, optional
        Scenario file (default :data:`DEFAULT_TUNING_FILE`, ``model/eha/scenarios/paper.toml``, read
        when called).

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
    path = Path(DEFAULT_TUNING_FILE if path is None else path)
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
        "transition": default_transition(modes, get("imm.transition"), path),
        "Q": _matrix(path, "imm.process_noise_covariance", get("imm.process_noise_covariance"), 3, 3),
        "R": _matrix(path, "imm.measurement_noise_covariance", get("imm.measurement_noise_covariance"), 3, 3),
    }
