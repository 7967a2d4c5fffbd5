"""Design of the sliding surface C from the desired poles of the sliding dynamics.

The method is the regular form of Edwards and Spurgeon (*Sliding Mode Control: Theory and
Applications*, Taylor & Francis, 1998, the chapter on sliding mode design): an orthogonal change of
coordinates ``x_r = T_r x`` puts the input matrix in the form ``T_r G = [0, ..., 0, g2]``, splitting
``x_r = [x_1 (n-1), x_2 (1)]`` with

    x_1' = A11 x_1 + A12 x_2,        x_2' = A21 x_1 + A22 x_2 + g2 u.

On the surface ``s = C2 (M x_1 + x_2) = 0`` the reduced state obeys ``x_1' = (A11 - A12 M) x_1``: the
sliding dynamics, whose n - 1 eigenvalues the gain M places (a single-input pole placement of the pair
``(A11, A12)``). Then ``C = C2 [M, 1] T_r``.

Poles are continuous-time [rad/s] (``[controller] sliding_poles_rad_s``), as a control engineer
specifies a bandwidth. The plant is discretised by forward Euler, ``F = I + T A``, ``G = T B``, so the
design runs on ``A = (F - I) / T``, ``B = G / T`` of the nominal mode, and the discrete sliding dynamics
of ``(F, G)`` under the same C have eigenvalues ``1 + T lambda_i`` exactly: placing ``lambda_i`` for
``(A, B)`` is placing ``1 + T lambda_i`` for ``(F, G)``. The paper's C = [2500, 100, 1] of (5.8) is the
surface of the double pole ``lambda = -50 rad/s`` (``s^2 + 100 s + 2500 = (s + 50)^2``).

The placement is python-control's ``control.place`` (scipy's robust pole placement) for distinct poles
and ``control.acker`` (Ackermann's formula) where a pole repeats, which ``place`` refuses for a single
input. Normalisation: ``C2 = 1`` in the regular form, that is ``C G = |G|_2 > 0`` on the nominal mode;
when the input drives only the last state (the EHA) this is ``C[-1] = 1``, the form of (5.8).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["SurfaceDesignError", "SurfaceDesign", "regular_form", "design_surface", "sliding_eigenvalues"]


class SurfaceDesignError(ValueError):
    """The poles cannot be placed for this model (uncontrollable reduced pair, complex poles without
    their conjugates); the message says which."""


@dataclass(frozen=True)
class SurfaceDesign:
    """A designed sliding surface.

    Attributes
    ----------
    sliding_surface : ndarray, shape (n,)
        C, normalised to ``C G = |G|_2`` on the nominal mode.
    poles_rad_s : tuple of complex or float
        The requested continuous-time poles of the sliding dynamics [rad/s] (n - 1).
    method : str
        ``"place"`` or ``"acker"``: the python-control function that placed them.
    """

    sliding_surface: np.ndarray
    poles_rad_s: tuple
    method: str


def regular_form(G: np.ndarray) -> np.ndarray:
    """The orthogonal T_r (n x n) with ``T_r G = [0, ..., 0, |G|_2]``.

    A Householder reflection of the unit input direction onto the last axis (the identity when G
    already points along it, as the EHA's does, so its C comes out in its own coordinates).

    Parameters
    ----------
    G : ndarray, shape (n,)
        Input matrix of one mode, non-zero.
    """
    g = np.asarray(G, dtype=float).reshape(-1)
    n = g.size
    target = np.zeros(n)
    target[-1] = np.linalg.norm(g)
    v = g - target
    if np.linalg.norm(v) <= 1e-15 * target[-1]:
        return np.eye(n)
    v /= np.linalg.norm(v)
    return np.eye(n) - 2.0 * np.outer(v, v)


def _continuous(F: np.ndarray, G: np.ndarray, sample_time: float) -> tuple[np.ndarray, np.ndarray]:
    """A = (F - I) / T, B = G / T: the forward-Euler model's continuous-time matrices."""
    n = F.shape[0]
    return (np.asarray(F, float) - np.eye(n)) / sample_time, np.asarray(G, float).reshape(n) / sample_time


def design_surface(
    F: np.ndarray, G: np.ndarray, sample_time: float, poles_rad_s: Sequence[complex]
) -> SurfaceDesign:
    """C whose sliding dynamics on the forward-Euler model ``(F, G)`` have the continuous-time poles
    ``poles_rad_s``.

    Parameters
    ----------
    F : ndarray, shape (n, n)
        Discrete system matrix of the nominal mode.
    G : ndarray, shape (n,)
        Its input matrix.
    sample_time : float
        T [s] of the forward-Euler discretisation.
    poles_rad_s : sequence of n - 1 numbers
        Desired poles [rad/s]; complex ones with their conjugates.

    Returns
    -------
    SurfaceDesign

    Raises
    ------
    SurfaceDesignError
        Wrong number of poles, or the pair (A11, A12) not controllable for them.
    """
    A, B = _continuous(F, G, sample_time)
    n = A.shape[0]
    poles = np.asarray(poles_rad_s, dtype=complex)
    if poles.size != n - 1:
        raise SurfaceDesignError(f"{n - 1} poles for {n} states (the sliding dynamics have order n - 1)")
    if n == 1:  # one state: s = C x, no sliding dynamics to place
        return SurfaceDesign(np.ones(1) * np.sign(B[0]), (), "none")
    # python-control imports scipy.signal and matplotlib (about 2.7 s): only a designed surface pays it,
    # not every generation of a plant that gives C
    import control

    Tr = regular_form(B)
    Ar = Tr @ A @ Tr.T
    A11, A12 = Ar[: n - 1, : n - 1], Ar[: n - 1, n - 1 :]
    if np.linalg.matrix_rank(control.ctrb(A11, A12)) < n - 1:
        raise SurfaceDesignError("the reduced pair (A11, A12) of the regular form is not controllable")
    distinct = len({complex(round(p.real, 12), round(p.imag, 12)) for p in poles}) == poles.size
    # place (scipy's robust method) refuses a pole repeated more often than B has columns (one here)
    method = "place" if distinct else "acker"
    placer = control.place if distinct else control.acker
    try:
        M = np.real(np.asarray(placer(A11, A12, poles), dtype=complex)).reshape(1, n - 1)
    except ValueError as exc:
        raise SurfaceDesignError(f"python-control's {method} refused the poles: {exc}") from None
    C = (np.hstack([M, np.ones((1, 1))]) @ Tr).reshape(n)
    # 12 significant digits: the generated tree must not depend on the last bits the BLAS build gives
    # the placement (python -m codegen --check on another machine); the eigenvalues move by ~1e-12
    # relative, far below any design tolerance
    C = np.array([float(f"{c:.12g}") for c in C])
    return SurfaceDesign(C, tuple(_plain(p) for p in poles), method)


def sliding_eigenvalues(F: np.ndarray, G: np.ndarray, C: np.ndarray) -> np.ndarray:
    """The n - 1 eigenvalues of the discrete sliding dynamics of ``(F, G)`` on ``C x = 0``: those of
    ``(I - G (C G)^-1 C) F`` (the equivalent-control closed loop) other than the one at 0, which
    belongs to the direction the projection removes.

    Returns
    -------
    ndarray, shape (n - 1,), complex
    """
    n = F.shape[0]
    G = np.asarray(G, float).reshape(n, 1)
    C = np.asarray(C, float).reshape(1, n)
    closed = (np.eye(n) - G @ C / float((C @ G)[0, 0])) @ np.asarray(F, float)
    eigenvalues = np.linalg.eigvals(closed)
    return np.delete(eigenvalues, int(np.argmin(np.abs(eigenvalues))))


def _plain(p: complex) -> float | complex:
    return float(p.real) if p.imag == 0 else complex(p)
