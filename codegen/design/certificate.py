"""The sliding-variable recursion of the closed loop, derived with sympy, and the design-time coverage check.

Misawa's discrete law (2.5)-(2.8) with the variable gain (2.9)-(2.10), applied to the EHA (5.1)-(5.3),
gives one step of the sliding variable ``s_k = C (x_{d,k} - y_k)`` (2.3) as

    s_{k+1} = s_k - K_c sat(s_k / psi_k) - C w_k,

where ``C w_k`` (the lumped uncertainty of (2.1)-(2.2)) is a sum of named terms (:data:`TERM_NAMES`):

* ``model_x``     C (F_plant - F_m) x_k: the plant against the controller's model of the true mode m
  (the modelling error);
* ``mode_mixing`` C (F_m - F_hat) x_k = -sum_i mu_i C (F_i - F_m) x_k: the model the law uses against
  that of the true mode (SMC: F_hat = F_1, so this is C (F_m - F_1) x_k; SMC-IMM: F_hat = F_mu);
* ``model_u``     C (G_plant - G_hat) u_k;
* ``noise_k``     -C F_hat (y_k - x_k): the measurement error the law acts on at k;
* ``noise_k1``    C (y_{k+1} - x_{k+1}): the measurement error in s_{k+1};
* ``coulomb``     C e_3 c(x_k), c the sign(x2) term of (5.3) (``model.coulomb_term``);
* ``process``     C w_k^p, the process noise T w_k as added to x_{k+1};
* ``saturation``  C G_hat (u_k - u_k^law): the input saturation's deviation from (2.5).

The derivation starts from ``model.eha_step`` and the law, defines ``C w_k`` as
``s_k - K_c sat - s_{k+1}`` and proves (by expansion to zero) that it equals the sum of the terms; the
plant's linear part is the Jacobian of ``model.smooth_step``, as in :mod:`codegen.design.linearise`. Nothing
runs at import; :func:`derive_recursion` is cached.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy

from codegen.design.linearise import LinearModels
from model import coulomb_term, eha_step, smooth_step
from model.parameters import PHYSICAL_SCHEMA

__all__ = [
    "TERM_NAMES",
    "SlidingRecursion",
    "derive_recursion",
    "evaluate_terms",
    "bound_coverage",
    "format_coverage_warning",
]

#: The terms of C w_k, in the order of the module docstring.
TERM_NAMES = ("model_x", "mode_mixing", "model_u", "noise_k", "noise_k1", "coulomb", "process", "saturation")


def _vector(name: str, n: int = 3) -> sympy.Matrix:
    return sympy.Matrix(sympy.symbols(f"{name}1:{n + 1}", real=True))


def _matrix(name: str) -> sympy.Matrix:
    return sympy.Matrix(3, 3, lambda i, j: sympy.Symbol(f"{name}_{i + 1}{j + 1}", real=True))


@dataclass(frozen=True)
class SlidingRecursion:
    """The symbolic recursion of one controller.

    Attributes
    ----------
    controller : str
        ``"smc"`` (model F_1, G_1) or ``"smc_imm"`` (F_mu, G_mu over ``n_modes`` modes).
    n_modes : int
        r (1 for the standard SMC).
    symbols : dict of str -> sympy.Matrix or sympy.Symbol
        ``x, u, xd_k, xd_next, y_k, y_next, w`` (3-vectors), ``C`` (3), ``K_c, sat`` (scalars),
        ``mu`` (r), ``F`` (list of r 3x3), ``G`` (list of r 3-vectors), ``F_m``, ``G_m`` (the
        controller's model of the true mode), ``p`` (plant parameters, dict).
    s_k, s_next, u_law : sympy.Expr
        s_k = C (x_{d,k} - y_k), s_{k+1} with x_{k+1} = eha_step(x_k, u_k) + w, and the unsaturated
        law (2.5)/(4.1) with ``sat`` and ``K_c`` as symbols.
    lumped : sympy.Expr
        C w_k := s_k - K_c sat - s_{k+1}.
    terms : dict of str -> sympy.Expr
        The terms :data:`TERM_NAMES`; their sum equals ``lumped`` identically (checked at derivation).
    """

    controller: str
    n_modes: int
    symbols: dict
    s_k: sympy.Expr
    s_next: sympy.Expr
    u_law: sympy.Expr
    lumped: sympy.Expr
    terms: dict


@functools.cache
def derive_recursion(controller: str = "smc_imm", n_modes: int = 3) -> SlidingRecursion:
    """Derive s_{k+1} = s_k - K_c sat(s_k/psi_k) - C w_k with C w_k term by term.

    Parameters
    ----------
    controller : {"smc", "smc_imm"}
        Standard SMC (2.5)-(2.6) on F_1, G_1, or SMC-IMM (4.1)-(4.2) on F_mu = sum mu_i F_i,
        G_mu = sum mu_i G_i with sum mu_i = 1.
    n_modes : int
        r, the number of IMM modes (ignored for ``"smc"``).

    Returns
    -------
    SlidingRecursion

    Raises
    ------
    AssertionError
        If the sum of the terms is not identically the lumped uncertainty, or the model's step is not
        its Jacobian part plus the Coulomb term (a model change this decomposition does not cover).
    """
    r = 1 if controller == "smc" else int(n_modes)
    x, xd_k, xd_next = _vector("x"), _vector("xd"), _vector("xn")
    y_k, y_next, w = _vector("y"), _vector("yn"), _vector("w")
    C = sympy.Matrix(sympy.symbols("C1:4", real=True)).T
    u, K_c, sat = sympy.symbols("u K_c sat", real=True)
    p = {n: sympy.Symbol(f"p_{n}", nonnegative=True) for n in [*PHYSICAL_SCHEMA, "T"]}
    F = [_matrix(f"F{i + 1}") for i in range(r)]
    G = [_vector(f"G{i + 1}_") for i in range(r)]
    F_m, G_m = _matrix("Fm"), _vector("Gm_")
    mu = list(sympy.symbols(f"mu1:{r + 1}", real=True))
    mu_last = 1 - sum(mu[:-1], sympy.Integer(0))  # sum mu_i = 1 (the IMM's (3.7)-(3.8))
    weights = mu[:-1] + [mu_last]
    F_hat = sum((wt * Fi for wt, Fi in zip(weights, F)), sympy.zeros(3, 3))
    G_hat = sum((wt * Gi for wt, Gi in zip(weights, G)), sympy.zeros(3, 1))

    # The law (2.3)-(2.8) / (4.1)-(4.2), with K_c and sat(s/psi) as symbols: they cancel identically.
    s_k = (C * (xd_k - y_k))[0]  # (2.3)
    CG = (C * G_hat)[0]
    u_law = ((C * xd_next)[0] - (C * F_hat * y_k)[0] - s_k + K_c * sat) / CG  # (2.5)-(2.6)
    # The plant: (5.1)-(5.3) at the applied u, plus the process noise.
    x_next = sympy.Matrix(eha_step(list(x), u, p, sympy)) + w
    s_next = (C * (xd_next - y_next))[0]
    lumped = sympy.expand(s_k - K_c * sat - s_next)

    smooth = sympy.Matrix(smooth_step(list(x), u, p))
    F_plant, G_plant = smooth.jacobian(x), smooth.diff(u)
    c_x = coulomb_term(list(x), p, sympy)
    e3 = sympy.Matrix([0, 0, 1])
    assert sympy.expand(
        sympy.Matrix(eha_step(list(x), u, p, sympy)) - F_plant * x - G_plant * u - c_x * e3
    ) == sympy.zeros(3, 1), "eha_step is not F x + G u + coulomb e3"
    terms = {
        "model_x": (C * (F_plant - F_m) * x)[0],
        "mode_mixing": -sum(((wt * C * (Fi - F_m) * x)[0] for wt, Fi in zip(weights, F)), sympy.Integer(0)),
        "model_u": (C * (G_plant - G_hat))[0] * u,
        "noise_k": -(C * F_hat * (y_k - x))[0],
        "noise_k1": (C * (y_next - x_next))[0],
        "coulomb": (C * e3)[0] * c_x,
        "process": (C * w)[0],
        "saturation": CG * u - CG * u_law,
    }
    # Proof of the decomposition: lumped - sum(terms) expands to 0 for all symbols.
    residual = sympy.expand(sympy.cancel(lumped - sum(terms.values(), sympy.Integer(0))))
    assert residual == 0, f"C w_k is not the sum of its terms: residual {residual}"
    symbols = {
        "x": x,
        "u": u,
        "xd_k": xd_k,
        "xd_next": xd_next,
        "y_k": y_k,
        "y_next": y_next,
        "w": w,
        "C": C,
        "K_c": K_c,
        "sat": sat,
        "mu": mu,
        "F": F,
        "G": G,
        "F_m": F_m,
        "G_m": G_m,
        "p": p,
    }
    return SlidingRecursion(controller, r, symbols, s_k, s_next, u_law, lumped, terms)


def _flat_symbols(rec: SlidingRecursion) -> list[sympy.Symbol]:
    s = rec.symbols
    flat = [
        *s["x"],
        s["u"],
        *s["xd_k"],
        *s["xd_next"],
        *s["y_k"],
        *s["y_next"],
        *s["w"],
        *s["C"],
        s["K_c"],
        s["sat"],
        *s["mu"],
    ]
    for Fi, Gi in zip(s["F"], s["G"]):
        flat += [*Fi, *Gi]
    return flat + [*s["F_m"], *s["G_m"], *s["p"].values()]


@functools.cache
def _term_functions(controller: str, n_modes: int) -> tuple[Callable, ...]:
    rec = derive_recursion(controller, n_modes)
    args = _flat_symbols(rec)
    return tuple(sympy.lambdify(args, rec.terms[name], modules="numpy") for name in TERM_NAMES)


def evaluate_terms(controller: str, values: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Evaluate the derived terms of C w_k on numeric (possibly per-step) data.

    Parameters
    ----------
    controller : {"smc", "smc_imm"}
    values : mapping
        ``x, xd_k, xd_next, y_k, y_next, w`` arrays (N, 3); ``u, K_c, sat`` (N,); ``C`` (3,);
        ``mu`` (N, r) (``"smc"``: omitted); ``F`` (r, 3, 3) and ``G`` (r, 3) (``"smc"``: the nominal
        model only, shape (1, 3, 3) / (1, 3)); ``F_m`` (N, 3, 3), ``G_m`` (N, 3) the model of the true
        mode; ``p`` a dict of plant parameters (Table 1 names and ``T``), each a scalar or (N,).

    Returns
    -------
    dict of str -> ndarray (N,)
        Each term of :data:`TERM_NAMES`; their sum is C w_k.
    """
    F, G = np.asarray(values["F"], dtype=float), np.asarray(values["G"], dtype=float)
    r = 1 if controller == "smc" else F.shape[0]
    mu = np.ones((len(values["u"]), 1)) if controller == "smc" else np.asarray(values["mu"], dtype=float)
    cols = lambda a: list(np.asarray(a, dtype=float).reshape(len(values["u"]), -1).T)  # noqa: E731
    flat = [
        *cols(values["x"]),
        np.asarray(values["u"], dtype=float),
        *cols(values["xd_k"]),
        *cols(values["xd_next"]),
        *cols(values["y_k"]),
        *cols(values["y_next"]),
        *cols(values["w"]),
        *np.asarray(values["C"], dtype=float),
        np.asarray(values["K_c"], dtype=float),
        np.asarray(values["sat"], dtype=float),
        *mu[:, :r].T,
    ]
    for i in range(r):
        flat += [*F[i].reshape(9), *G[i].reshape(3)]
    flat += [*cols(values["F_m"]), *cols(values["G_m"])]
    flat += [values["p"][name] for name in [*PHYSICAL_SCHEMA, "T"]]
    n = len(values["u"])
    return {
        name: np.broadcast_to(np.asarray(fn(*flat), dtype=float), (n,)).copy()
        for name, fn in zip(TERM_NAMES, _term_functions(controller, r))
    }


def bound_coverage(models: LinearModels) -> list[dict[str, Any]]:
    """Whether F_tilde_max and G_tilde_max cover each mode's deviation from the standard SMC's model.

    (2.9)-(2.10) bound ``C (F - F_hat) x`` by ``C F_tilde_max |x|`` only if ``|F - F_hat| <=
    F_tilde_max`` elementwise (for C >= 0), and likewise for G. Here F_hat, G_hat = F_1, G_1 (the
    nominal mode, the standard SMC's model) and F, G = each mode's matrices.

    Parameters
    ----------
    models : LinearModels

    Returns
    -------
    list of dict
        Per mode ``{"mode", "covered", "worst_ratio", "entry"}``: ``worst_ratio`` the largest
        ``|X_i - X_1| / X_tilde_max`` over the entries of F and G (0 for no deviation; ``None``, which
        means unbounded, for a deviation where the bound is 0), ``entry`` its 1-based place (e.g.
        ``"F[3,2]"``, ``None`` if the mode does not deviate), ``covered`` = worst ratio <= 1.
    """
    result = []
    for i, name in enumerate(models.mode_names):
        worst, entry = 0.0, None
        pairs = [
            ("F", np.abs(models.F[i] - models.F[0]), models.F_tilde_max),
            ("G", np.abs(models.G[i] - models.G[0]), models.G_tilde_max),
        ]
        for label, deviation, bound in pairs:
            for index in zip(*np.nonzero(deviation)):
                ratio = np.inf if bound[index] == 0.0 else float(deviation[index] / bound[index])
                if ratio > worst:
                    worst, entry = ratio, f"{label}[{','.join(str(int(j) + 1) for j in index)}]"
        result.append(
            {
                "mode": name,
                "covered": bool(worst <= 1.0),
                "worst_ratio": None if np.isinf(worst) else worst,
                "entry": entry,
            }
        )
    return result


def format_coverage_warning(coverage: list[dict[str, Any]]) -> str | None:
    """One warning line naming every uncovered mode with its worst ratio and entry, or None (without the
    ``codegen: warning:`` prefix, which the command line adds)."""
    uncovered = [c for c in coverage if not c["covered"]]
    if not uncovered:
        return None
    detail = ", ".join(
        f"{c['mode']} ({'unbounded' if c['worst_ratio'] is None else format(c['worst_ratio'], '.3g')}"
        f" x the bound at {c['entry']})"
        for c in uncovered
    )
    return (
        f"F_tilde_max/G_tilde_max do not cover the deviation from the nominal model of mode(s) "
        f"{detail}; the sliding condition (2.9)-(2.10) is not guaranteed in them (docs/stability.md)"
    )
