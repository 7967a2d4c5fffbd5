"""Read the generated model matrices (``generated/eha_matrices.json``), the contract of ``python -m codegen``.

The matrices are never typed by hand anywhere else: every consumer reads them through
:func:`load_matrices`.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model.parameters import Variable
from smcimm.io import resources

__all__ = [
    "DEFAULT_MATRICES_FILE",
    "EHAMatrices",
    "MatricesError",
    "load_matrices",
    "plant_states",
    "state_names",
    "state_space",
]

#: The generated tree's matrices (:func:`smcimm.io.resources.generated_dir`).
DEFAULT_MATRICES_FILE = resources.generated_dir() / "eha_matrices.json"


class MatricesError(ValueError):
    """The generated matrices file is missing or malformed (regenerate with ``python -m codegen``)."""


@dataclass(frozen=True)
class EHAMatrices:
    """The per-mode linear models and the SMC bounds.

    Attributes
    ----------
    sample_time : float
        T [s].
    states : tuple of 3 model.Variable
        Name, SI unit and description of x1, x2, x3 (the ``[states]`` table of ``model/eha/eha.toml``).
    input : model.Variable
        The same of the input u.
    mode_names : tuple of str
        r mode names; index 0 is the nominal model.
    F : ndarray, shape (r, 3, 3)
        Discrete system matrices F_1..F_r, (5.4)-(5.6).
    G : ndarray, shape (r, 3)
        Input matrices [m, m/s, m/s^2 per rad/s], (5.7).
    F_tilde_max : ndarray, shape (3, 3)
        Bound on the system-matrix uncertainty, (5.9).
    G_tilde_max : ndarray, shape (3,)
        Bound on the input-matrix uncertainty.
    sliding_surface : ndarray, shape (3,)
        C of (5.8).
    coulomb_bound : float
        |friction term| of (5.3) on x3 in the nominal mode [m/s^2].
    stroke : float
        Maximum cylinder stroke [m].
    source_hash : str
        ``sha256:...`` of the generator's inputs.
    """

    sample_time: float
    states: tuple[Variable, Variable, Variable]
    input: Variable
    mode_names: tuple[str, ...]
    F: np.ndarray
    G: np.ndarray
    F_tilde_max: np.ndarray
    G_tilde_max: np.ndarray
    sliding_surface: np.ndarray
    coulomb_bound: float
    stroke: float
    source_hash: str

    @property
    def n_modes(self) -> int:
        """Number of modes r."""
        return len(self.mode_names)


def _array(data: dict, key: str, shape: tuple[int, ...], path: Path) -> np.ndarray:
    try:
        value = np.asarray(data[key], dtype=float).reshape(shape)
    except (KeyError, TypeError, ValueError):
        raise MatricesError(f"{path}: key '{key}': expected an array of shape {shape}") from None
    value.setflags(write=False)
    return value


def _variables(names: list, units: list, count: int) -> tuple[Variable, ...]:
    """``model.Variable`` of each of ``count`` names and units (the JSON records no descriptions)."""
    if not (len(names) == len(units) == count) or not all(isinstance(v, str) for v in (*names, *units)):
        raise TypeError(f"names {names!r}, units {units!r}: expected {count} strings each")
    return tuple(Variable(str(name), str(unit), "") for name, unit in zip(names, units))


def load_matrices(path: str | Path | None = None) -> EHAMatrices:
    """Load ``eha_matrices.json``.

    Parameters
    ----------
    path : str or Path, optional
        Defaults to ``generated/eha_matrices.json`` of this checkout.

    Returns
    -------
    EHAMatrices
    """
    path = Path(path) if path is not None else DEFAULT_MATRICES_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        modes = data["modes"]
        names = tuple(m["name"] for m in modes)
        states = _variables(data["state"], data["state_units"], 3)
        (input_,) = _variables([data["input"]], [data["input_unit"]], 1)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise MatricesError(f"{path}: expected the JSON written by `python -m codegen` ({exc})") from None
    r = len(names)
    F = _array({"F": [m["F"] for m in modes]}, "F", (r, 3, 3), path)
    G = _array({"G": [m["G"] for m in modes]}, "G", (r, 3), path)
    return EHAMatrices(
        sample_time=float(data["sample_time"]),
        states=states,
        input=input_,
        mode_names=names,
        F=F,
        G=G,
        F_tilde_max=_array(data, "F_tilde_max", (3, 3), path),
        G_tilde_max=_array(data, "G_tilde_max", (3,), path),
        sliding_surface=_array(data, "sliding_surface", (3,), path),
        coulomb_bound=float(data["coulomb_bound"]),
        stroke=float(data["stroke"]),
        source_hash=str(data["source_hash"]),
    )


@functools.cache
def plant_states() -> tuple[Variable, Variable, Variable]:
    """The states (name, unit) of the generated tree's plant, read once: the names every metric and
    figure keys its per-state values by."""
    return load_matrices().states


def state_names() -> tuple[str, ...]:
    """Names of :func:`plant_states`, in state order (``("position", "velocity", "acceleration")``)."""
    return tuple(state.name for state in plant_states())


def state_space(matrices: EHAMatrices | None = None) -> dict:
    """Each mode as a python-control discrete-time system ``StateSpace(F, G, I, 0, dt=T)``.

    Parameters
    ----------
    matrices : EHAMatrices, optional
        Defaults to :func:`load_matrices` ().

    Returns
    -------
    dict of str -> control.StateSpace
        Full-state output (C = I, D = 0), so ``poles()``, ``dcgain()``, ``control.ctrb`` and
        ``control.obsv`` apply directly.
    """
    # python-control imports matplotlib and scipy (seconds): loaded only for the state-space models
    import control

    matrices = matrices if matrices is not None else load_matrices()
    return {
        name: control.ss(
            matrices.F[i], matrices.G[i].reshape(3, 1), np.eye(3), np.zeros((3, 1)), dt=matrices.sample_time
        )
        for i, name in enumerate(matrices.mode_names)
    }
