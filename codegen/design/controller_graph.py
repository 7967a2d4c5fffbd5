"""CasADi SX graphs of the controller steps: standard SMC (2.3)-(2.10) and SMC-IMM (3.1)-(3.10), (4.1)-(4.2).

Written from the paper (Gadsden et al., "A Sliding Mode Controller Based on the Interacting Multiple Model
Strategy"), independently of the numpy reference
(``smcimm.control`` is never imported here). The model matrices ``F_i, G_i, C, F_tilde_max,
G_tilde_max`` are baked in as constants, so CasADi folds their zeros and ones; everything a parameter
sweep may change is a runtime input (the tuning vector, see :func:`tuning_layout`).

Data layout (flat column vectors, shared by the Functions, the embedded C API and ``smcimm.sim.compiled``):

* ``mu`` (r): mode probabilities; ``xs`` (3r): per-mode estimates, ``xs[3j + a]``;
  ``Ps`` (9r): per-mode covariances, row-major ``Ps[9j + 3a + b]``. Covariances, ``Q`` and ``R`` are
  symmetric by contract: only their upper triangles are read, and every output covariance is exactly
  symmetric (its upper triangle is computed and mirrored, which is ``(P + P^T)/2``).
* ``tuning``: ``epsilon, u_max, v_max[3], mu_floor, use_estimate, z_limit, Pi[r*r] (row-major, rows =
  from), Q[9], R[9]`` (row-major). ``use_estimate`` > 0.5 makes SMC-IMM act on the IMM combined estimate.

NaN policy: a non-finite ``z_i`` is replaced by the held value; the IMM then takes the prediction-only branch
(``x = xp``, ``P = Pp``, selected entry by entry over the update), and ``mu`` takes ``cbar``. The embedded API
and the rollout loops test z in C and call the step specialised to the branch (:data:`MEASUREMENTS`), which
computes only that branch. Finiteness is tested as ``fabs(x) < inf`` (false for NaN and inf; SX folds
``x == x`` to true, so that idiom is not used). Measurement validity bound: a finite component with
``fabs(z_i) > z_limit`` (tuning, default 1e6) is treated exactly like a non-finite one (held, prediction only,
flagged), so that a glitch such as ``z = [1e300, 0, 0]`` never reaches the covariances, which it would
overflow (NaN estimates for good). A NaN control is replaced by 0 before the saturation (C99 ``fmin``/``fmax``
would ignore the NaN).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from codegen.design.imm_graph import combined_estimate, imm_cycle
from codegen.design.model_constants import ControllerConstants
from codegen.design.sx_algebra import add as _add
from codegen.design.sx_algebra import const as _const
from codegen.design.sx_algebra import dot as _dot
from codegen.design.sx_algebra import elements as _list
from codegen.design.sx_algebra import is_const as _is_const
from codegen.design.sx_algebra import mul as _mul
from codegen.design.sx_algebra import reciprocal as _reciprocal
from codegen.design.sx_algebra import times_reciprocal as _times_reciprocal

__all__ = [
    "FUNCTION_OPTIONS",
    "MEASUREMENTS",
    "ControllerConstants",
    "tuning_layout",
    "tuning_size",
    "tuning_values",
    "smc_law",
    "hold_measurement",
    "imm_cycle",
    "combined_estimate",
    "imm_law",
    "smc_step_function",
    "smc_imm_step_function",
    "smc_imm_step_by_mode_function",
    "smc_imm_first_function",
]

#: Options of every SX Function built here: common-subexpression elimination merges the nodes that the
#: scalar-level construction builds twice (e.g. the mirrored entries of S^-1); exact, since merged nodes
#: are the same operation on the same operands. It shortens the CasADi VM's instruction list; the
#: compiled code is unchanged (gcc -O2 finds the same redundancy).
FUNCTION_OPTIONS = {"cse": True}

#: Specialisations of the SMC-IMM step by the measurement z (see :func:`smc_imm_step_function`).
MEASUREMENTS = ("any", "valid", "held")

_SCALARS = (("epsilon", 1), ("u_max", 1), ("v_max", 3), ("mu_floor", 1), ("use_estimate", 1), ("z_limit", 1))


def tuning_layout(n_modes: int) -> dict[str, slice]:
    """Slices of the runtime tuning vector for ``n_modes`` IMM modes (field name -> slice)."""
    sizes = list(_SCALARS) + [("transition", n_modes * n_modes), ("Q", 9), ("R", 9)]
    layout, start = {}, 0
    for name, size in sizes:
        layout[name] = slice(start, start + size)
        start += size
    return layout


def tuning_size(n_modes: int) -> int:
    """Length of the tuning vector."""
    return tuning_layout(n_modes)["R"].stop


def tuning_values(tuning: Any, n_modes: int) -> dict[str, list[Any]]:
    """Split a symbolic tuning vector into named lists of elements."""
    return {name: [tuning[i] for i in range(s.start, s.stop)] for name, s in tuning_layout(n_modes).items()}


# --------------------------------------------------------------------------------------------------
# the equations


def smc_law(
    model: ControllerConstants,
    c_f: Sequence[Any],
    cg: Any,
    y: Sequence[Any],
    xd: Sequence[Any],
    xd_next: Sequence[Any],
    tun: dict[str, list[Any]],
) -> Any:
    """Control law (2.3)-(2.10) for a model ``(F_hat, G_hat)`` given as ``c_f = C F_hat`` (row, 3) and
    ``cg = C G_hat``, the only forms in which (2.5)-(2.6) use it; NaN to 0, then saturation at ``u_max``."""
    C = _const(model.C)
    c_ft = _const(model.C @ model.F_tilde_max)  # C F_tilde_max, a constant row
    c_gt = _dot(C, _const(model.G_tilde_max))
    eps, u_max = tun["epsilon"][0], tun["u_max"][0]
    xd, xd_next = _list(xd), _list(xd_next)
    e = [xd[i] - y[i] for i in range(3)]
    s = _dot(C, e)  # (2.3)
    # 1 / (C G_hat) once: a constant where C G is the same in every mode (folded here), else one
    # reciprocal for the law's three divisions by it.
    inv_cg = _reciprocal(cg)
    u_eq = _times_reciprocal(_dot(C, xd_next) - _dot(c_f, y), inv_cg)  # (2.6)
    gamma = _add(
        _add(
            _add(_dot(c_ft, [ca.fabs(v) for v in e]), _dot(c_ft, [ca.fabs(v) for v in xd])), _mul(c_gt, u_max)
        ),
        _dot(C, tun["v_max"]),
    )
    if model.gain_offset != 0.0:  # certified gain
        gamma = gamma + float(model.gain_offset)
    psi = gamma + eps  # (2.10)
    k_c = psi + eps  # (2.9)
    sat = ca.fmin(ca.fmax(s / psi, -1.0), 1.0)  # (2.8)
    u = (u_eq - _times_reciprocal(s, inv_cg)) + _times_reciprocal(k_c * sat, inv_cg)  # (2.5)
    return ca.if_else(u <= ca.inf, ca.fmin(ca.fmax(u, -u_max), u_max), 0.0)


def hold_measurement(z: Any, y_hold: Any, z_limit: Any) -> tuple[list[Any], Any]:
    """Elementwise hold of invalid measurements (non-finite or ``|z_i| > z_limit``); returns
    ``(y, all_valid)``. Both comparisons are false for NaN; ``< inf`` also rejects inf whatever z_limit."""
    finite = [ca.logic_and(ca.fabs(z[i]) < ca.inf, ca.fabs(z[i]) <= z_limit) for i in range(3)]
    y = [ca.if_else(finite[i], z[i], y_hold[i]) for i in range(3)]
    return y, ca.logic_and(ca.logic_and(finite[0], finite[1]), finite[2])


def _imm_model(model: ControllerConstants, mu: Sequence[Any]) -> tuple[list[Any], Any]:
    """(4.1)-(4.2) as the law uses them: ``C F_mu = sum mu_i (C F_i)``, ``C G_mu = sum mu_i (C G_i)``.

    ``C F_i`` and ``C G_i`` are constants, so this costs 4 r-term sums instead of forming F_mu. They are
    written about mode 0, ``C F_0 + sum_{i>0} mu_i (C F_i - C F_0)`` (``sum_i mu_i = 1``, as in
    :func:`_mix`): an entry that is the same in every mode (here the position column of ``C F`` and all
    of ``C G``, since the fault modes change only the pressure row of F) is then a constant, folded
    away.
    """
    rest = range(1, model.n_modes)

    def about_mode_0(values: np.ndarray) -> Any:
        return _add(
            float(values[0]), _dot([mu[i] for i in rest], [float(values[i] - values[0]) for i in rest])
        )

    c_f = [about_mode_0(model.C @ model.F[:, :, c].T) for c in range(3)]
    return c_f, about_mode_0(model.G @ model.C)


def _flat(values: Sequence[Any]) -> Any:
    return ca.vertcat(*[ca.SX(v) if _is_const(v) else v for v in values])


def _symbols(model: ControllerConstants, names: Sequence[str]) -> dict[str, Any]:
    r = model.n_modes
    sizes = {
        "z": 3,
        "xd": 3,
        "xd_next": 3,
        "mu": r,
        "xs": 3 * r,
        "Ps": 9 * r,
        "u_prev": 1,
        "y_hold": 3,
        "tuning": tuning_size(r),
    }
    return {n: ca.SX.sym(n, sizes[n]) for n in names}


def smc_step_function(model: ControllerConstants, name: str = "smc_step") -> ca.Function:
    """Standard SMC step with the nominal model ``(F_1, G_1)``.

    ``(z, xd, xd_next, y_hold, tuning) -> (u, y_hold_next)``.
    """
    model.validate()
    s = _symbols(model, ("z", "xd", "xd_next", "y_hold", "tuning"))
    tun = tuning_values(s["tuning"], model.n_modes)
    y, _ = hold_measurement(s["z"], s["y_hold"], tun["z_limit"][0])
    u = smc_law(
        model, _const(model.C @ model.F[0]), float(model.C @ model.G[0]), y, s["xd"], s["xd_next"], tun
    )
    return ca.Function(name, list(s.values()), [u, _flat(y)], list(s), ["u", "y_hold_next"], FUNCTION_OPTIONS)


def _measurement(kind: str, z: Any, y_hold: Any, z_limit: Any) -> tuple[list[Any], Any]:
    """``(y, all_valid)`` of a step specialised by :data:`MEASUREMENTS`."""
    if kind == "valid":
        return [z[i] for i in range(3)], 1.0
    y, finite = hold_measurement(z, y_hold, z_limit)
    if kind == "held":
        return y, 0.0
    if kind != "any":
        raise ValueError(f"measurement: expected one of {MEASUREMENTS}, got {kind!r}")
    return y, finite


def smc_imm_step_function(
    model: ControllerConstants, name: str = "smc_imm_step", measurement: str = "any"
) -> ca.Function:
    """SMC-IMM step k >= 1: IMM cycle with ``(u_prev, z)``, then the law with the new ``mu``.

    ``(z, xd, xd_next, mu, xs, Ps, u_prev, y_hold, tuning) ->
    (xs_next, Ps_next, mu_next, xhat, u, y_hold_next, measurement_skipped)``.

    ``measurement`` (:data:`MEASUREMENTS`): ``"any"`` is the step for every z. ``"valid"``
    assumes every ``|z_i| <= z_limit`` (finite) and ``"held"`` that some is not (the prediction-only
    cycle, per-element hold): for such a z each gives exactly the numbers of ``"any"``, with the
    measurement test and the other branch left out. The caller chooses by testing z, as the embedded
    API and the rollout loops do in C; ``"valid"`` given an invalid z computes with it.
    """
    model.validate()
    names = ("z", "xd", "xd_next", "mu", "xs", "Ps", "u_prev", "y_hold", "tuning")
    s = _symbols(model, names)
    tun = tuning_values(s["tuning"], model.n_modes)
    y, finite = _measurement(measurement, s["z"], s["y_hold"], tun["z_limit"][0])
    mu, xs, Ps = imm_cycle(model, s["mu"], s["xs"], s["Ps"], s["u_prev"], y, finite, tun)
    xhat = combined_estimate(mu, xs)
    u = imm_law(model, mu, y, xhat, s, tun)
    Ps_flat = [P[a][c] for P in Ps for a in range(3) for c in range(3)]
    # Output order puts the IMM state first: CasADi sorts the graph depth-first from the outputs, and
    # this order keeps fewer values alive across the three filters.
    outputs = [
        _flat([v for x in xs for v in x]),
        _flat(Ps_flat),
        _flat(mu),
        _flat(xhat),
        u,
        _flat(y),
        _flat([1 - finite]),
    ]
    return ca.Function(
        name,
        list(s.values()),
        outputs,
        list(names),
        ["xs_next", "Ps_next", "mu_next", "xhat", "u", "y_hold_next", "measurement_skipped"],
        FUNCTION_OPTIONS,
    )


def smc_imm_step_by_mode_function(
    model: ControllerConstants, measurement: str = "any", name: str | None = None
) -> ca.Function:
    """:func:`smc_imm_step_function` with each mode's filter as its own outputs (the embedded API's steps,
    ``smc_imm_step_valid`` and ``smc_imm_step_held``; ``name`` defaults to ``smc_imm_step_<measurement>``).

    ``(same inputs) -> (x0_next, P0_next, ..., x{r-1}_next, P{r-1}_next, mu_next, xhat, u, y_hold_next,
    measurement_skipped)``. The same graph, so the same arithmetic (bit-identical outputs, tested); only
    the order differs: CasADi emits the code depth-first by output, and with a mode's estimate and
    covariance adjacent each filter is finished (its gain consumed) before the next one starts, which
    keeps fewer values alive.
    """
    step = smc_imm_step_function(model, measurement=measurement)
    name = name or f"smc_imm_step_{measurement}"
    inputs = step.sx_in()
    named = dict(zip(step.name_out(), step.call(inputs)))
    outputs, names = [], []
    for j in range(model.n_modes):
        outputs += [named["xs_next"][3 * j : 3 * j + 3], named["Ps_next"][9 * j : 9 * j + 9]]
        names += [f"x{j}_next", f"P{j}_next"]
    rest = ["mu_next", "xhat", "u", "y_hold_next", "measurement_skipped"]
    return ca.Function(
        name, inputs, outputs + [named[n] for n in rest], step.name_in(), names + rest, FUNCTION_OPTIONS
    )


def smc_imm_first_function(model: ControllerConstants, name: str = "smc_imm_first") -> ca.Function:
    """SMC-IMM step k = 0: no IMM cycle (``mu_0`` is used as given), the law on ``y_0`` or ``xhat_0``.

    ``(z, xd, xd_next, mu, xs, y_hold, tuning) -> (u, y_hold_next, xhat)``; ``xhat`` is the combined
    estimate (3.9) of the initial IMM state.
    """
    model.validate()
    names = ("z", "xd", "xd_next", "mu", "xs", "y_hold", "tuning")
    s = _symbols(model, names)
    r = model.n_modes
    tun = tuning_values(s["tuning"], r)
    y, _ = hold_measurement(s["z"], s["y_hold"], tun["z_limit"][0])
    mu = [s["mu"][j] for j in range(r)]
    xhat = combined_estimate(mu, [[s["xs"][3 * j + a] for a in range(3)] for j in range(r)])
    u = imm_law(model, mu, y, xhat, s, tun)
    return ca.Function(
        name,
        list(s.values()),
        [u, _flat(y), _flat(xhat)],
        list(names),
        ["u", "y_hold_next", "xhat"],
        FUNCTION_OPTIONS,
    )


def imm_law(
    model: ControllerConstants,
    mu: Sequence[Any],
    y: Sequence[Any],
    xhat: Sequence[Any],
    s: dict[str, Any],
    tun: dict[str, list[Any]],
) -> Any:
    """SMC-IMM law (4.1)-(4.2) on ``y`` or, if ``use_estimate``, on ``xhat``; ``s`` holds xd, xd_next."""
    use_est = tun["use_estimate"][0] > 0.5
    target = [ca.if_else(use_est, xhat[a], y[a]) for a in range(3)]
    c_f, cg = _imm_model(model, mu)
    return smc_law(model, c_f, cg, target, s["xd"], s["xd_next"], tun)
