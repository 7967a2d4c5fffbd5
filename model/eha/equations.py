"""Discrete-time nonlinear EHA model, equations (5.1)-(5.3) of the paper, written once.

Every function is generic over the backend: ``backend`` is a module providing ``sign`` (``sympy``,
``casadi`` or ``numpy``); the arithmetic operators do the rest, so the same code yields sympy
expressions, CasADi SX graphs or numpy floats.

Modelling notes
---------------
* The left side of (5.3) is printed as ``x_{1,k+1}``; it is ``x_{3,k+1}`` (typo in the paper).
* The process noise terms ``T w_{i,k}`` of (5.1)-(5.3) are not part of these deterministic
  equations; the simulation adds noise itself (see ``smcimm.sim.plant``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["STATE", "INPUT", "eha_step", "coulomb_term", "smooth_step"]

#: Names of the three states: x1 [m], x2 [m/s], x3 [m/s^2].
STATE = ("position", "velocity", "acceleration")
#: Name of the input u: pump rotational speed [rad/s].
INPUT = "pump_speed"


def _coefficients(p: Mapping[str, Any]) -> dict[str, Any]:
    """Continuous-time coefficients of the third state equation (5.3), divided out by M V0."""
    m_v0 = p["M"] * p["V0"]
    return {
        "damping": (p["B"] * p["V0"] + p["M"] * p["beta_e"] * p["L"]) / m_v0,
        "stiffness": (p["A"] ** 2 + p["B"] * p["L"]) * p["beta_e"] / m_v0,
        "input_gain": p["A"] * p["Dp"] * p["beta_e"] / m_v0,
    }


def smooth_step(x: Sequence[Any], u: Any, p: Mapping[str, Any]) -> list[Any]:
    """Linear (smooth) part of (5.1)-(5.3): the step without the sign(x2) friction term.

    Parameters
    ----------
    x : sequence of 3
        State ``[x1 m, x2 m/s, x3 m/s^2]`` at step k.
    u : scalar
        Pump speed at step k [rad/s].
    p : mapping
        Parameters ``A, Dp, M, V0, beta_e, B, L`` (SI units, see ``model/eha/eha.toml``) and ``T`` [s].

    Returns
    -------
    list of 3
        State at step k+1 without the friction term.
    """
    x1, x2, x3 = x
    T = p["T"]
    c = _coefficients(p)
    return [
        x1 + T * x2,  # (5.1)
        x2 + T * x3,  # (5.2)
        (1 - T * c["damping"]) * x3 - T * c["stiffness"] * x2 + T * c["input_gain"] * u,  # (5.3)
    ]


def coulomb_term(x: Sequence[Any], p: Mapping[str, Any], backend: Any) -> Any:
    """The non-smooth friction term of (5.3), added to ``x3`` at step k+1.

    ``-T [2 B2 V0 x2 x3 / (M V0) + beta_e L (B2 x2^2 + B0) / (M V0)] sign(x2)``.

    Parameters
    ----------
    x : sequence of 3
        State at step k.
    p : mapping
        Parameters ``M, V0, beta_e, L, B0, B2`` and ``T``.
    backend : module
        Provides ``sign`` (``sympy``, ``casadi`` or ``numpy``). ``sign(0) = 0`` in all three.

    Returns
    -------
    scalar
        Contribution to ``x_{3,k+1}`` [m/s^2].
    """
    _, x2, x3 = x
    m_v0 = p["M"] * p["V0"]
    magnitude = (2 * p["B2"] * p["V0"] * x2 * x3 + p["beta_e"] * p["L"] * (p["B2"] * x2**2 + p["B0"])) / m_v0
    return -p["T"] * magnitude * backend.sign(x2)


def eha_step(x: Sequence[Any], u: Any, p: Mapping[str, Any], backend: Any) -> list[Any]:
    """One noise-free step of the nonlinear EHA, equations (5.1)-(5.3).

    Parameters
    ----------
    x : sequence of 3
        State ``[x1 m, x2 m/s, x3 m/s^2]`` at step k.
    u : scalar
        Pump speed at step k [rad/s].
    p : mapping
        Parameters (see :func:`smooth_step` and :func:`coulomb_term`), values or symbols.
    backend : module
        ``sympy``, ``casadi`` or ``numpy``.

    Returns
    -------
    list of 3
        State at step k+1.
    """
    x_next = smooth_step(x, u, p)
    x_next[2] = x_next[2] + coulomb_term(x, p, backend)
    return x_next
