"""The simulated plant: the nonlinear EHA (5.1)-(5.3), its fault schedule and its noise.

The equations are written once, in :mod:`model.eha.equations`. For speed the closed loop does not call
``model.eha_step`` every step but its coefficient form ``model.coefficient_step`` with one row per mode of
:func:`coefficient_table` (``model.step_coefficients``); :func:`plant_coefficients` checks that form
against ``model.eha_step`` (numpy backend) at test states, so a change of the model that this form cannot
represent fails loudly instead of silently simulating the wrong plant.
"""

from __future__ import annotations

import numpy as np

import model
from smcimm.sim.scenario import FaultInterval, Scenario, TimeGrid

__all__ = [
    "COEFFICIENT_NAMES",
    "plant_parameters",
    "plant_coefficients",
    "coefficient_table",
    "plant_step",
    "mode_sequence",
    "noise_scale",
    "draw_noise",
]

#: Layout of one row of the plant coefficient table (``model.COEFFICIENT_NAMES``).
COEFFICIENT_NAMES = model.COEFFICIENT_NAMES
_CHECK_STATES = ((0.07, 0.08, -0.3), (0.02, -0.05, 1.5), (0.1, 1e-3, 0.0), (0.05, 0.0, 2.0))
_CHECK_INPUTS = (250.0, -40.0, 0.0, 1000.0)


def plant_parameters(parameters: model.ParameterSet, mode: str, factors=None) -> dict[str, float]:
    """Plant parameters of ``mode``: the mode multipliers of ``model/eha/eha.toml`` times ``factors``.

    Parameters
    ----------
    parameters : model.ParameterSet
    mode : str
        Mode name.
    factors : mapping of str -> float, optional
        Modelling-error multipliers (e.g. ``{"B": 1.2}``); none by default.

    Returns
    -------
    dict
        SI parameter values plus ``T`` [s], as accepted by :func:`model.eha_step`.
    """
    values = parameters.mode_parameters(mode)
    for name, factor in (factors or {}).items():
        values[name] = values[name] * factor
    return values


def plant_coefficients(p: dict[str, float]) -> tuple[float, ...]:
    """Coefficients (layout :data:`COEFFICIENT_NAMES`) of one step of (5.1)-(5.3) for parameters ``p``.

    Raises
    ------
    RuntimeError
        If :func:`plant_step` with these coefficients disagrees with ``model.eha_step`` (relative 1e-12).
    """
    coefficients = model.step_coefficients(p)
    _check_against_model(coefficients, p)
    return coefficients


def _check_against_model(coefficients: tuple[float, ...], p: dict[str, float]) -> None:
    for x, u in zip(_CHECK_STATES, _CHECK_INPUTS):
        expected = np.array(model.eha_step(list(x), u, p, np), dtype=float)
        got = np.array(plant_step(coefficients, *x, u))
        if not np.allclose(got, expected, rtol=1e-12, atol=1e-12 * np.max(np.abs(expected))):
            raise RuntimeError(
                f"plant_step disagrees with model.eha_step at x={x}, u={u}: {got} vs "
                f"{expected}; model.eha_step has a form smcimm.sim.plant cannot represent"
            )


def coefficient_table(scenario: Scenario) -> np.ndarray:
    """Plant coefficients of every mode, in the matrices' mode order.

    The modelling-error factors apply to the plant when ``scenario.modelling_error.where == "plant"``.

    Returns
    -------
    ndarray, shape (r, 15)
        Row i: :func:`plant_coefficients` of mode i (layout :data:`COEFFICIENT_NAMES`).
    """
    error = scenario.modelling_error
    factors = error.factors if error.where == "plant" else None
    rows = [
        plant_coefficients(plant_parameters(scenario.parameters, name, factors))
        for name in scenario.matrices.mode_names
    ]
    return np.array(rows, dtype=float)


def plant_step(c, x1: float, x2: float, x3: float, u: float) -> list[float]:
    """One noise-free plant step (5.1)-(5.3) in plain float arithmetic (``model.coefficient_step``).

    Parameters
    ----------
    c : sequence of 15 floats
        One row of :func:`coefficient_table` (a tuple is fastest).
    x1, x2, x3 : float
        State at step k [m, m/s, m/s^2].
    u : float
        Pump speed at step k [rad/s].

    Returns
    -------
    list of 3 floats
        State at step k+1 (without noise).
    """
    return model.coefficient_step(c, x1, x2, x3, u, model.FLOAT)


def mode_sequence(faults: tuple[FaultInterval, ...], time: TimeGrid) -> np.ndarray:
    """True mode index of every step: step k (t_k = k T) is in interval [start, end) of the schedule.

    Boundaries are rounded to the nearest step when within 1e-9 steps of it (so 1.5 s is step 15000).

    Returns
    -------
    ndarray of int, shape (N,)
    """
    modes = np.empty(time.steps, dtype=np.int64)
    for interval in faults:
        first, last = (_boundary_step(t, time.sample_time) for t in (interval.start, interval.end))
        modes[first : min(last, time.steps)] = interval.mode_index
    modes[_boundary_step(faults[-1].start, time.sample_time) :] = faults[-1].mode_index
    return modes


def _boundary_step(t: float, sample_time: float) -> int:
    steps = t / sample_time
    nearest = round(steps)
    return int(nearest) if abs(steps - nearest) <= 1e-9 * max(1.0, abs(steps)) else int(np.ceil(steps))


def noise_scale(scenario: Scenario) -> float:
    """Factor on w_k: T for "sample_time" (T w_k as in (5.1)-(5.3)), 1 for "additive"."""
    return scenario.time.sample_time if scenario.plant.noise_scaling == "sample_time" else 1.0


def draw_noise(scenario: Scenario, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Process and measurement noise of the whole run, drawn up front and shared by both controllers.

    ``rng = numpy.random.default_rng(seed)``; ``W = rng.standard_normal((N, 3)) @ chol(Q_plant).T``,
    then ``V = rng.standard_normal((N, 3)) @ chol(R_plant).T`` (in that order).

    Returns
    -------
    process_noise : ndarray, shape (N, 3)
        ``noise_scale * W``, added to x_{k+1} [m, m/s, m/s^2].
    measurement_noise : ndarray, shape (N, 3)
        V, with z_k = x_k + v_k.
    """
    rng = np.random.default_rng(seed)
    n = scenario.time.steps
    w = _correlate(rng.standard_normal((n, 3)), scenario.plant.process_noise_covariance)
    v = _correlate(rng.standard_normal((n, 3)), scenario.plant.measurement_noise_covariance)
    w *= noise_scale(scenario)
    return w, v


def _correlate(normals: np.ndarray, covariance) -> np.ndarray:
    """``normals @ chol(covariance).T``; for a diagonal covariance scaled in place instead, the same
    numbers (each product's other terms are exact zeros) without a matrix product, whose threaded BLAS
    call on a busy machine can cost many times the draw itself; column by column, as broadcasting over
    rows of 3 costs a few times one pass."""
    factor = np.linalg.cholesky(covariance)
    if np.count_nonzero(factor - np.diag(np.diag(factor))):
        return normals @ factor.T
    for i, scale in enumerate(np.diag(factor)):
        normals[:, i] *= scale
    return normals
