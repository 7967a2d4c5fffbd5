"""Permanent-magnet DC servo: continuous-time equations and their Euler step, written once.

States ``x = [theta rad, omega rad/s, i A]`` (shaft angle, shaft speed, armature current), input the
armature voltage ``V`` [V]:

* ``dtheta/dt = omega``
* ``J domega/dt = K_t i - b omega - tau_c sign(omega)`` (viscous bearing friction ``b`` and Coulomb
  friction ``tau_c`` of bearings and brushes)
* ``L di/dt = V - R i - K_e omega``

Every function is generic over the backend, as :mod:`model.eha.equations`: ``backend`` provides
``sign`` (``sympy``, ``casadi``, ``numpy`` or :data:`model.eha.equations.FLOAT` for Python floats); the
arithmetic operators do the rest. The Coulomb term is kept apart from the smooth part (as the EHA's), so
that the Jacobian at an operating point with ``omega != 0`` is that of the smooth part alone: the sign
term is constant there. The discretisation is the one ``model/dcservo/dcservo.toml`` names
(``[discretisation] method = "euler"``): ``x_{k+1} = x_k + T f(x_k, u_k)``.

The parameters ``p`` are a mapping with ``J, b, tau_c, K_t, K_e, R, L`` (SI units, see
``dcservo.toml``) and, for the discrete step, ``T`` [s]. The angle is not wrapped: the servo is a
positioning axis with a multi-turn encoder, its reference stays within +-pi.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

__all__ = [
    "smooth_derivatives",
    "coulomb_derivative",
    "derivatives",
    "smooth_step",
    "coulomb_term",
    "step",
    "coulomb_bound",
]


def smooth_derivatives(x: Sequence[Any], u: Any, p: Mapping[str, Any]) -> list[Any]:
    """The smooth (linear) part of ``f(x, u)``: the derivatives without the Coulomb friction.

    Parameters
    ----------
    x : sequence of 3
        State ``[theta rad, omega rad/s, i A]``.
    u : scalar
        Armature voltage [V].
    p : mapping
        Parameters ``J, b, K_t, K_e, R, L`` (SI units).

    Returns
    -------
    list of 3
        ``[dtheta/dt rad/s, domega/dt rad/s^2, di/dt A/s]`` without ``-tau_c sign(omega) / J``.
    """
    _, omega, i = x
    return [
        omega,
        (p["K_t"] * i - p["b"] * omega) / p["J"],
        (u - p["R"] * i - p["K_e"] * omega) / p["L"],
    ]


def coulomb_derivative(x: Sequence[Any], p: Mapping[str, Any], backend: Any) -> Any:
    """The non-smooth part of ``domega/dt``: ``-tau_c sign(omega) / J`` [rad/s^2].

    Parameters
    ----------
    x : sequence of 3
        State ``[theta, omega, i]``.
    p : mapping
        Parameters ``tau_c, J``.
    backend : module
        Provides ``sign``; ``sign(0) = 0`` in every backend (no friction torque at rest: the model does
        not represent stiction).
    """
    return -p["tau_c"] * backend.sign(x[1]) / p["J"]


def derivatives(x: Sequence[Any], u: Any, p: Mapping[str, Any], backend: Any) -> list[Any]:
    """``f(x, u) = dx/dt`` of the DC servo (smooth part plus Coulomb friction).

    Parameters
    ----------
    x : sequence of 3
        State ``[theta rad, omega rad/s, i A]``.
    u : scalar
        Armature voltage [V].
    p : mapping
        Parameters ``J, b, tau_c, K_t, K_e, R, L`` (SI units), values or symbols.
    backend : module
        ``sympy``, ``casadi``, ``numpy`` or ``FLOAT``.

    Returns
    -------
    list of 3
        ``[rad/s, rad/s^2, A/s]``.
    """
    f = smooth_derivatives(x, u, p)
    f[1] = f[1] + coulomb_derivative(x, p, backend)
    return f


def smooth_step(x: Sequence[Any], u: Any, p: Mapping[str, Any]) -> list[Any]:
    """Euler step of the smooth part: ``x + T f_smooth(x, u)`` (linear in ``x`` and ``u``).

    Parameters
    ----------
    x : sequence of 3
        State at step k.
    u : scalar
        Armature voltage at step k [V].
    p : mapping
        Parameters as :func:`smooth_derivatives` and ``T`` [s].
    """
    T = p["T"]
    return [xj + T * fj for xj, fj in zip(x, smooth_derivatives(x, u, p))]


def coulomb_term(x: Sequence[Any], p: Mapping[str, Any], backend: Any) -> Any:
    """The Coulomb friction's contribution to ``omega_{k+1}``: ``-T tau_c sign(omega_k) / J`` [rad/s]."""
    return p["T"] * coulomb_derivative(x, p, backend)


def step(x: Sequence[Any], u: Any, p: Mapping[str, Any], backend: Any) -> list[Any]:
    """One noise-free Euler step ``x_{k+1} = x_k + T f(x_k, u_k)``.

    Parameters
    ----------
    x : sequence of 3
        State ``[theta rad, omega rad/s, i A]`` at step k.
    u : scalar
        Armature voltage at step k [V], held over the step (zero-order hold).
    p : mapping
        Parameters as :func:`derivatives` and ``T`` [s].
    backend : module
        ``sympy``, ``casadi``, ``numpy`` or ``FLOAT``.

    Returns
    -------
    list of 3
        State at step k+1.
    """
    x_next = smooth_step(x, u, p)
    x_next[1] = x_next[1] + coulomb_term(x, p, backend)
    return x_next


def coulomb_bound(p: Mapping[str, float]) -> float:
    """Half the jump of the sign(omega) term of the step across ``omega = 0``: ``T tau_c / J`` [rad/s].

    Parameters
    ----------
    p : mapping
        Parameter values (floats) ``T, tau_c, J``.
    """
    return float(abs(p["T"] * p["tau_c"] / p["J"]))
