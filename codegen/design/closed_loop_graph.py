"""The plant step (5.1)-(5.3) and the closed-loop steps as CasADi Functions, plus a VM rollout.

Plant: ``model.coefficient_step`` on symbols, with one row of the per-mode coefficient table
(``model.step_coefficients``, layout ``model.COEFFICIENT_NAMES``) a runtime input, so modelling-error
variants need no recompilation. The numpy reference evaluates the same function on floats
(``smcimm.sim.plant.plant_step``), so the operation order is one; the tests check this graph against
``model.eha_step`` with the ``casadi`` backend.

Closed-loop conventions: ``z[k] = x[k] + v[k]``; ``u[k]`` is applied at
step k; ``mu[k]`` is what SMC-IMM used at step k (``mu[0] = mu0``: :func:`closed_loop_first_function`
runs no IMM cycle; for k >= 1 the cycle runs with ``(u[k-1], z[k])``); ``skipped[0] = 0``;
``x[k+1] = plant(x[k], u[k], row(mode[k])) + W[k]`` with ``W`` already scaled.

Layouts (column vectors):

* state, SMC-IMM (:func:`imm_state_slices`): per mode j the upper triangle of ``P_j`` (6, row-major:
  00, 01, 02, 11, 12, 22) then ``x_j`` (3); ``mu(r), u_prev, y_hold(3), started`` and the plant state
  ``x(3)`` last. CasADi emits ``state_next`` depth-first in this order, so each mode's filter is
  finished (its gain consumed) before the next one starts and the plant comes after the law, which keeps fewer
  values alive than the order ``x, mu, xs, Ps, ...``.
  SMC: ``x(3), y_hold(3)``.
* per-step inputs ``xd_k, xd_{k+1}, W_k, V_k`` (3 each) and the plant row, chosen by the caller (the
  generated C loop indexes the table with the mode sequence); the rollouts take ``xd`` (3 x N+1),
  ``W``, ``V`` (3 x N), i.e. numpy (N, 3) arrays without copying.
* per-step outputs ``x_k(3), u_k`` and, for SMC-IMM, ``mu_k(r), skipped_k``.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from codegen.design import controller_graph as ctl
from model import COEFFICIENT_NAMES, coefficient_step

__all__ = [
    "CONTROLLERS",
    "N_COEFFICIENTS",
    "UPPER",
    "state_size",
    "smc_state_slices",
    "imm_state_slices",
    "initial_state",
    "output_names",
    "output_rows",
    "plant_step_function",
    "closed_loop_step_function",
    "closed_loop_first_function",
    "vm_rollout_function",
]

CONTROLLERS = ("smc", "smc_imm")
#: Length of one plant-table row (``model.COEFFICIENT_NAMES``).
N_COEFFICIENTS = len(COEFFICIENT_NAMES)


#: Row-major upper-triangle entries of a symmetric 3 x 3 matrix, the order the state stores them in.
UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def state_size(controller: str, n_modes: int) -> int:
    """Length of the closed-loop state vector."""
    _check(controller)
    return 6 if controller == "smc" else 10 * n_modes + 8


def smc_state_slices() -> dict[str, slice]:
    """Fields of the SMC closed-loop state: ``x`` (plant), ``y_hold``."""
    return {"x": slice(0, 3), "y_hold": slice(3, 6)}


def imm_state_slices(n_modes: int) -> dict[str, slice]:
    """Fields of the SMC-IMM closed-loop state: ``P0, x0, P1, x1, ..., mu, u_prev, y_hold, started, x``."""
    sizes = [item for j in range(n_modes) for item in ((f"P{j}", 6), (f"x{j}", 3))]
    sizes += [("mu", n_modes), ("u_prev", 1), ("y_hold", 3), ("started", 1), ("x", 3)]
    slices, start = {}, 0
    for name, size in sizes:
        slices[name] = slice(start, start + size)
        start += size
    return slices


def initial_state(controller: str, x0: Any, x0_est: Any, mu0: Any = None, P0: Any = None) -> np.ndarray:
    """Closed-loop state at k = 0 (numpy, float): plant at ``x0``; SMC holds ``x0_est``; SMC-IMM has every
    mode filter at ``(x0_est, P0)`` (P0 (3, 3) symmetric), probabilities ``mu0`` (r,), ``started = 0``."""
    _check(controller)
    x0, x0_est = np.asarray(x0, float).reshape(3), np.asarray(x0_est, float).reshape(3)
    if controller == "smc":
        return np.concatenate([x0, x0_est])
    if mu0 is None or P0 is None:
        raise ValueError("initial_state: SMC-IMM needs mu0 and P0")
    mu0 = np.asarray(mu0, float).ravel()
    P0 = np.asarray(P0, float).reshape(3, 3)
    layout = imm_state_slices(len(mu0))
    state = np.zeros(state_size(controller, len(mu0)))
    for j in range(len(mu0)):
        state[layout[f"P{j}"]] = [P0[a, c] for a, c in UPPER]
        state[layout[f"x{j}"]] = x0_est
    state[layout["mu"]], state[layout["y_hold"]], state[layout["x"]] = mu0, x0_est, x0
    return state


def output_rows(controller: str, n_modes: int) -> tuple[int, ...]:
    """Rows of each per-step output (:func:`output_names`)."""
    _check(controller)
    return (3, 1) if controller == "smc" else (3, 1, n_modes, 1)


def _check(controller: str) -> None:
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")


def _plant(x: list[Any], u: Any, c: Any) -> list[Any]:
    """``model.coefficient_step`` on symbols."""
    return coefficient_step(c, x[0], x[1], x[2], u, ca)


def plant_step_function(name: str = "eha_plant_step") -> ca.Function:
    """Noise-free plant step ``(x, u, coefficients[15]) -> x_next``, (5.1)-(5.3)."""
    x, u, c = ca.SX.sym("x", 3), ca.SX.sym("u"), ca.SX.sym("coefficients", N_COEFFICIENTS)
    return ca.Function(
        name,
        [x, u, c],
        [ca.vertcat(*_plant([x[i] for i in range(3)], u, c))],
        ["x", "u", "coefficients"],
        ["x_next"],
    )


def _split(v: Any, sizes: tuple[int, ...]) -> list[Any]:
    out, start = [], 0
    for n in sizes:
        out.append(v[start : start + n])
        start += n
    return out


def output_names(controller: str) -> tuple[str, ...]:
    """Per-step outputs of the closed-loop steps and the rollouts (after ``state_next``)."""
    _check(controller)
    return ("x", "u") if controller == "smc" else ("x", "u", "mu", "skipped")


def _symbols(controller: str, model: ctl.ControllerConstants) -> list[Any]:
    r = model.n_modes
    return [
        ca.SX.sym("state", state_size(controller, r)),
        ca.SX.sym("xd", 3),
        ca.SX.sym("xd_next", 3),
        ca.SX.sym("w", 3),
        ca.SX.sym("v", 3),
        ca.SX.sym("tuning", ctl.tuning_size(r)),
        ca.SX.sym("coefficients", N_COEFFICIENTS),
    ]


def _imm_split(state: Any, r: int) -> tuple[Any, ...]:
    """``(x, mu, xs (3r), Ps (9r, full row-major, mirrored), u_prev, y_hold)`` of an SMC-IMM state."""
    layout = imm_state_slices(r)
    xs = ca.vertcat(*[state[layout[f"x{j}"]] for j in range(r)])
    Ps = []
    for j in range(r):
        upper = state[layout[f"P{j}"]]
        Ps += [upper[UPPER.index((min(a, c), max(a, c)))] for a in range(3) for c in range(3)]
    return (
        state[layout["x"]],
        state[layout["mu"]],
        xs,
        ca.vertcat(*Ps),
        state[layout["u_prev"]],
        state[layout["y_hold"]],
    )


def _imm_join(r: int, mu: Any, xs: Any, Ps: Any, u: Any, y_hold: Any) -> list[Any]:
    """The SMC-IMM state without the plant state (``started`` = 1), in layout order."""
    parts = []
    for j in range(r):
        parts += [ca.vertcat(*[Ps[9 * j + 3 * a + c] for a, c in UPPER]), xs[3 * j : 3 * j + 3]]
    return parts + [mu, u, y_hold, 1.0]


def _finish(name, controller, args, x, u, state_next, out) -> ca.Function:
    x_next = ca.vertcat(*_plant([x[i] for i in range(3)], u, args[6])) + args[3]
    parts = [x_next, *state_next] if controller == "smc" else [*state_next, x_next]
    return ca.Function(
        name,
        args,
        [ca.vertcat(*parts), x, u, *out],
        ["state", "xd", "xd_next", "w", "v", "tuning", "coefficients"],
        ["state_next", *output_names(controller)],
        ctl.FUNCTION_OPTIONS,
    )


def closed_loop_step_function(
    model: ctl.ControllerConstants, controller: str, name: str | None = None, measurement: str = "any"
) -> ca.Function:
    """Closed-loop step k (k >= 1 for SMC-IMM).

    ``(state, xd_k, xd_{k+1}, W_k, V_k, tuning, coefficients) -> (state_next, x_k, u_k[, mu_k, skipped_k])``;
    the controller is the SX step of :mod:`codegen.design.controller_graph`, inlined. SMC-IMM: ``measurement``
    as in :func:`codegen.design.controller_graph.smc_imm_step_function`; the generated rollout loops test ``z
    = x + V`` in C and call ``smc_imm_cl_step_valid`` or ``smc_imm_cl_step_held`` (default names).
    """
    _check(controller)
    r = model.n_modes
    args = _symbols(controller, model)
    state, xd, xd_next, _, v, tuning, _ = args
    if controller == "smc":
        x, y_hold = _split(state, (3, 3))
        u, y = ctl.smc_step_function(model)(x + v, xd, xd_next, y_hold, tuning)
        return _finish(name or "smc_cl_step", controller, args, x, u, [y], [])
    x, mu, xs, Ps, u_prev, y_hold = _imm_split(state, r)
    xs, Ps, mu, _, u, y, skipped = ctl.smc_imm_step_function(model, measurement=measurement)(
        x + v, xd, xd_next, mu, xs, Ps, u_prev, y_hold, tuning
    )
    default = "smc_imm_cl_step" + ("" if measurement == "any" else f"_{measurement}")
    return _finish(name or default, controller, args, x, u, _imm_join(r, mu, xs, Ps, u, y), [mu, skipped])


def closed_loop_first_function(model: ctl.ControllerConstants, name: str = "smc_imm_cl_first") -> ca.Function:
    """SMC-IMM closed-loop step k = 0 (no IMM cycle, ``skipped = 0``; sets ``started``)."""
    r = model.n_modes
    args = _symbols("smc_imm", model)
    state, xd, xd_next, _, v, tuning, _ = args
    x, mu, xs, Ps, _, y_hold = _imm_split(state, r)
    u, y, _ = ctl.smc_imm_first_function(model)(x + v, xd, xd_next, mu, xs, y_hold, tuning)
    return _finish(name, "smc_imm", args, x, u, _imm_join(r, mu, xs, Ps, u, y), [mu, 0.0])


def vm_rollout_function(
    model: ctl.ControllerConstants, controller: str, n_steps: int, n_plant_modes: int | None = None
) -> ca.Function:
    """The N-step closed loop as one CasADi Function (for the VM; the compiled one is a C loop).

    ``(state, tuning, table[15 r_p], xd[3 x N+1], W[3 x N], V[3 x N], mode[1 x N]) ->
    (x[3 x N], u[1 x N][, mu[r x N], skipped[1 x N]], state_final)``, the signature of the generated
    C rollouts. ``mapaccum`` over the step (plant row chosen by an exact one-hot product with the
    table), after a separate first step for SMC-IMM.
    """
    _check(controller)
    n_plant = model.n_modes if n_plant_modes is None else n_plant_modes
    step = closed_loop_step_function(model, controller)
    inputs = [
        ca.MX.sym("state", step.size1_in(0)),
        ca.MX.sym("tuning", step.size1_in(5)),
        ca.MX.sym("table", N_COEFFICIENTS * n_plant),
        ca.MX.sym("xd", 3, n_steps + 1),
        ca.MX.sym("W", 3, n_steps),
        ca.MX.sym("V", 3, n_steps),
        ca.MX.sym("mode", 1, n_steps),
    ]
    state, tuning, table, xd, W, V, mode = inputs
    onehot = ca.vertcat(*[mode == m for m in range(n_plant)])
    coeffs = ca.mtimes(ca.reshape(table, N_COEFFICIENTS, n_plant), onehot)  # exact: one term is 1 * c
    outs, first = [], 0
    if controller == "smc_imm":
        state, *out_0 = closed_loop_first_function(model)(
            state, xd[:, 0], xd[:, 1], W[:, 0], V[:, 0], tuning, coeffs[:, 0]
        )
        outs.append(out_0)
        first = 1
    if n_steps > first:
        n = n_steps - first
        acc = step.mapaccum("acc", n, [0], [0], {"base": 10})
        states, *out = acc(
            state,
            xd[:, first:n_steps],
            xd[:, first + 1 :],
            W[:, first:],
            V[:, first:],
            ca.repmat(tuning, 1, n),
            coeffs[:, first:],
        )
        outs.append(out)
        state = states[:, -1]
    results = [ca.horzcat(*[o[i] for o in outs]) for i in range(len(output_names(controller)))]
    return ca.Function(
        f"{controller}_vm_rollout_{n_steps}",
        inputs,
        [*results, state],
        ["state", "tuning", "table", "xd", "W", "V", "mode"],
        [*output_names(controller), "state_final"],
    )
