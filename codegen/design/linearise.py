"""Per-mode linearisation of the nonlinear EHA model with sympy, and the SMC uncertainty bounds.

This module only builds expressions and numbers; nothing is written to disk here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import sympy

from codegen.design.surface import SurfaceDesign, SurfaceDesignError, design_surface
from model import coulomb_bound, eha_step
from model.errors import ParameterError
from model.parameters import PHYSICAL_SCHEMA, ParameterSet

__all__ = ["LinearModels", "symbolic_step", "linearise_mode", "linearise", "uncertainty_bounds"]


@dataclass(frozen=True)
class LinearModels:
    """Everything derived from one parameter file.

    Attributes
    ----------
    mode_names : tuple of str
        r modes, index 0 nominal.
    F : ndarray, shape (r, 3, 3)
        Discrete system matrices (Jacobian of (5.1)-(5.3) w.r.t. x, x2 != 0).
    G : ndarray, shape (r, 3)
        Input matrices (derivative w.r.t. u) [per rad/s].
    F_tilde_max : ndarray, shape (3, 3)
        System-matrix uncertainty bound of (2.9)-(2.10).
    G_tilde_max : ndarray, shape (3,)
        Input-matrix uncertainty bound.
    coulomb_bounds : ndarray, shape (r,)
        Half the jump of the sign(x2) term at x2 = 0, on x3 [m/s^2], per mode.
    sliding_surface : ndarray, shape (3,)
        C of (5.8): the file's, or designed from its ``sliding_poles_rad_s``.
    surface_design : SurfaceDesign or None
        The design of C (:func:`codegen.design.surface.design_surface` on the nominal mode), None when
        the file gives C.
    """

    mode_names: tuple[str, ...]
    F: np.ndarray
    G: np.ndarray
    F_tilde_max: np.ndarray
    G_tilde_max: np.ndarray
    coulomb_bounds: np.ndarray
    sliding_surface: np.ndarray
    surface_design: SurfaceDesign | None = None


def symbolic_step() -> tuple[sympy.Matrix, sympy.Matrix, sympy.Symbol, dict[str, sympy.Symbol]]:
    """The step (5.1)-(5.3) as sympy expressions in symbolic states, input and parameters.

    Returns
    -------
    f : sympy.Matrix, shape (3, 1)
        x_{k+1} as a function of the symbols.
    x : sympy.Matrix, shape (3, 1)
        State symbols x1, x2, x3.
    u : sympy.Symbol
        Input symbol.
    p : dict of str -> sympy.Symbol
        Parameter symbols (Table 1 names and ``T``), all positive except where zero is allowed.
    """
    x = sympy.Matrix(sympy.symbols("x1 x2 x3", real=True))
    u = sympy.Symbol("u", real=True)
    names = [*PHYSICAL_SCHEMA, "T"]
    p = {n: sympy.Symbol(n, nonnegative=True) for n in names}
    f = sympy.Matrix(eha_step(list(x), u, p, sympy))
    return f, x, u, p


def linearise_mode(
    parameters: ParameterSet, mode: str, factors: Mapping[str, float] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Linearise one mode: ``F = df/dx``, ``G = df/du`` at the file's operating point.

    Parameters
    ----------
    parameters : ParameterSet
        Validated parameter file.
    mode : str
        Mode name; its multipliers are applied to the Table 1 values.
    factors : mapping, optional
        Extra multipliers (e.g. a modelling error) applied on top of the mode's.

    Returns
    -------
    F : ndarray, shape (3, 3)
    G : ndarray, shape (3,)
    """
    f, x, u, p = symbolic_step()
    values = parameters.mode_parameters(mode)
    for name, factor in (factors or {}).items():
        values[name] *= factor
    # sign(x2) differentiates to 2 DiracDelta(x2), which vanishes at the (non-zero velocity) point.
    point = dict(zip(x, parameters.operating_point)) | {u: 0.0}
    subs = {p[n]: v for n, v in values.items()} | point
    F = np.array(f.jacobian(x).subs(subs).evalf(), dtype=float)
    G = np.array(f.diff(u).subs(subs).evalf(), dtype=float).reshape(3)
    return F, G


def uncertainty_bounds(
    parameters: ParameterSet, F: np.ndarray, G: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """F_tilde_max and G_tilde_max of (2.9)-(2.10) by the rule chosen in the parameter file.

    ``mode_deviation``: ``factor * |X_mode - X_nominal|`` (the paper's (5.9): 0.8 |F2 - F1|).
    ``max_deviation``: ``factor * max_i |X_i - X_nominal|``, elementwise over all modes.

    Parameters
    ----------
    parameters : ParameterSet
    F : ndarray, shape (r, 3, 3)
    G : ndarray, shape (r, 3)

    Returns
    -------
    F_tilde_max : ndarray, shape (3, 3)
    G_tilde_max : ndarray, shape (3,)
    """
    names = parameters.mode_names
    if parameters.bound_rule == "mode_deviation":
        i = names.index(parameters.bound_mode)
        dF, dG = np.abs(F[i] - F[0]), np.abs(G[i] - G[0])
    else:
        dF, dG = np.abs(F - F[0]).max(axis=0), np.abs(G - G[0]).max(axis=0)
    # The deviations of exactly representable entries (1, T, 0) must stay exactly zero.
    return parameters.bound_factor * dF, parameters.bound_factor * dG


def _surface_key(parameters: ParameterSet) -> str:
    """The key C comes from: the surface as written, or the poles it was designed from."""
    return (
        "controller.sliding_surface" if parameters.sliding_poles is None else "controller.sliding_poles_rad_s"
    )


def _check_sliding_surface(parameters: ParameterSet, C: np.ndarray, G: np.ndarray) -> None:
    """C G must be non-zero with one sign in every mode, so that any mixture G_mu keeps C G_mu != 0."""
    cg = G @ C
    if np.any(cg == 0) or not (np.all(cg > 0) or np.all(cg < 0)):
        detail = ", ".join(f"{n}: {v:.6g}" for n, v in zip(parameters.mode_names, cg))
        raise ParameterError(
            parameters.path,
            _surface_key(parameters),
            f"C G non-zero and of one sign in every mode (C G = {detail}; C = {C.tolist()})",
        )


def _sliding_surface(parameters: ParameterSet, F: np.ndarray, G: np.ndarray) -> tuple:
    """C and its design: the file's C, or the one designed on the nominal mode from its poles."""
    if parameters.sliding_poles is None:
        return np.array(parameters.sliding_surface), None
    try:
        design = design_surface(F[0], G[0], parameters.sample_time, parameters.sliding_poles)
    except SurfaceDesignError as exc:
        raise ParameterError(
            parameters.path, "controller.sliding_poles_rad_s", f"poles the surface design can place ({exc})"
        ) from None
    return design.sliding_surface, design


def _mode_key(parameters: ParameterSet, name: str) -> str:
    """The key a mode's model comes from: its table if it changes a parameter, else ``parameters``."""
    changes = dict(parameters.modes)[name] or parameters.mode_values.get(name)
    return f"modes.{name}" if changes else "parameters"


def _check_input(parameters: ParameterSet, G: np.ndarray) -> None:
    """Every mode's step must depend on the input (G = df/du not zero at the operating point): an SMC
    acts through G only, and the law divides by C G."""
    for name, G_mode in zip(parameters.mode_names, G):
        if not np.any(G_mode):
            raise ParameterError(
                parameters.path,
                _mode_key(parameters, name),
                f"equations whose step depends on the input {parameters.input.name} in mode '{name}' "
                f"(G = df/du = 0 at linearisation.operating_point; model/eha/equations.py)",
            )


def _check_observable(parameters: ParameterSet, F: np.ndarray) -> None:
    """(F_i, H) observable in every mode: the filters estimate the whole state from z. Tested on the
    pair ((F_i - I) / T, H), observable exactly when (F_i, H) is, whose observability matrix is not
    near-singular merely because F_i is near I at a small T."""
    measurement = parameters.measurement
    if measurement is None:
        return
    H = np.array(measurement.H)
    n = F.shape[1]
    for name, F_mode in zip(parameters.mode_names, F):
        A = (F_mode - np.eye(n)) / parameters.sample_time
        blocks, block = [], H
        for _ in range(n):
            blocks.append(block)
            block = block @ A
        rank = int(np.linalg.matrix_rank(np.vstack(blocks)))
        if rank < n:
            raise ParameterError(
                parameters.path,
                "measurement",
                f"a measurement of {', '.join(measurement.names)} that observes every state in every mode "
                f"((F, H) observable; mode '{name}': rank {rank} of {n})",
            )


def _check_full_state(parameters: ParameterSet) -> None:
    """The generated controller, the numpy reference and the firmware API take the whole state as
    z (H = I); a valid partial measurement is refused here, after its own checks, until they estimate
    the state from fewer sensors."""
    measurement = parameters.measurement
    n = len(parameters.states)
    if measurement is not None and measurement.H != tuple(
        tuple(1.0 if i == j else 0.0 for j in range(n)) for i in range(n)
    ):
        raise ParameterError(
            parameters.path,
            "measurement",
            "every state measured in state order (H = I): the generated controller does not yet act on a "
            f"partial measurement ({', '.join(measurement.names)})",
        )


def _check_discretisation(parameters: ParameterSet, F: np.ndarray) -> None:
    """Each mode's forward-Euler model must be stable: spectral radius of its velocity-acceleration
    block below 1. Otherwise (5.1)-(5.3) at this T is a numerical artefact (e.g. friction x10 at
    T = 0.1 ms gives F33 = -2.88), not the damped physics, and the simulated plant diverges."""
    for name, F_mode in zip(parameters.mode_names, F):
        radius = float(np.max(np.abs(np.linalg.eigvals(F_mode[1:, 1:]))))
        if not radius < 1.0:
            key = _mode_key(parameters, name)
            raise ParameterError(
                parameters.path,
                key,
                f"a mode whose forward-Euler model (5.1)-(5.3) is stable at T = "
                f"{parameters.sample_time:g} s (spectral radius of the velocity-acceleration "
                f"block {radius:.4g} >= 1; reduce sample_time or the fault)",
            )


def linearise(parameters: ParameterSet) -> LinearModels:
    """Linearise every mode and derive the bounds.

    Parameters
    ----------
    parameters : ParameterSet

    Returns
    -------
    LinearModels

    Raises
    ------
    ParameterError
        If a mode's step does not depend on the input (G = 0); if C G = 0 (or changes sign) for some
        mode: the SMC law (2.5) divides by C G; if a mode's forward-Euler discretisation is unstable;
        if the surface's poles cannot be placed.
    """
    models = [linearise_mode(parameters, name) for name in parameters.mode_names]
    F = np.stack([m[0] for m in models])
    G = np.stack([m[1] for m in models])
    _check_input(parameters, G)
    _check_discretisation(parameters, F)
    _check_observable(parameters, F)
    _check_full_state(parameters)
    C, design = _sliding_surface(parameters, F, G)
    _check_sliding_surface(parameters, C, G)
    F_tilde_max, G_tilde_max = uncertainty_bounds(parameters, F, G)
    coulomb = np.array([coulomb_bound(parameters.mode_parameters(n)) for n in parameters.mode_names])
    return LinearModels(parameters.mode_names, F, G, F_tilde_max, G_tilde_max, coulomb, C, design)
