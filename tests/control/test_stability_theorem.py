"""The sliding-condition theorem of docs/stability.md as a property of one step of the law, both backends.

For a drawn measurement y_k, desired states, mode probabilities and an uncertainty with |C w_k| <= gamma_k,
one step of the law u_k (reference numpy or compiled C) and y_{k+1} = F_hat y_k + G_hat u_k + w_k give
s_{k+1} = s_k - K_c sat(s_k / psi_k) - C w_k; the theorem says
  reaching:   |s_k| > psi_k  =>  |s_{k+1}| <= max(|s_k| - 2 epsilon, psi_k),
  invariance: |s_k| <= psi_k =>  |s_{k+1}| <= psi_k.
Just outside the bound (|C w_k| = (1 + 1e-3) gamma_k) both fail for the worst-case sign.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from smcimm.control import SMCConfig, smc_control, smc_imm_control
from smcimm.io.matrices import load_matrices
from smcimm.study.sliding_audit import law_quantities

MATRICES = load_matrices()
R = len(MATRICES.mode_names)
EPSILON, U_MAX, V_MAX = 0.01, 1.0e5, np.full(3, 3e-3)  # u_max large: the theorem assumes no saturation
EPS = np.finfo(float).eps
CONFIG = SMCConfig(
    MATRICES.sliding_surface, MATRICES.F_tilde_max, MATRICES.G_tilde_max, U_MAX, V_MAX, EPSILON
)


def _reference_law(controller, y, xd, xd_next, mu):
    if controller == "smc":
        return smc_control(y, xd, xd_next, MATRICES.F[0], MATRICES.G[0], CONFIG)
    return smc_imm_control(y, xd, xd_next, mu, MATRICES.F, MATRICES.G, CONFIG)


@pytest.fixture(scope="module")
def compiled_law():
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    from codegen.design.controller_graph import tuning_layout, tuning_size
    from smcimm.sim.compiled import library_for, load_function

    library = str(library_for())
    smc, first = load_function(library, "smc_step"), load_function(library, "smc_imm_first")
    tuning = np.zeros(tuning_size(R))
    values = {
        "epsilon": EPSILON,
        "u_max": U_MAX,
        "v_max": V_MAX,
        "mu_floor": 1e-6,
        "use_estimate": 0.0,
        "z_limit": 1e6,
        "transition": np.full((R, R), 1.0 / R),
        "Q": np.eye(3) * 1e-6,
        "R": np.eye(3) * 1e-6,
    }
    for name, part in tuning_layout(R).items():
        tuning[part] = np.ravel(values[name])

    def law(controller, y, xd, xd_next, mu):
        if controller == "smc":
            return float(smc(y, xd, xd_next, y, tuning)[0])
        return float(first(y, xd, xd_next, mu, np.tile(y, R), y, tuning)[0])

    return law


def _model(controller, mu):
    if controller == "smc":
        return MATRICES.F[0], MATRICES.G[0]
    return np.einsum("i,ijk->jk", mu, MATRICES.F), mu @ MATRICES.G


def _one_step(law, controller, y, xd, xd_next, mu, uncertainty_direction, uncertainty_fraction):
    """(s_k, psi_k, gamma_k, s_{k+1}, rounding bound) for C w_k = fraction * gamma_k along the direction."""
    C = MATRICES.sliding_surface
    u = law(controller, y, xd, xd_next, mu)
    F_hat, G_hat = _model(controller, mu)
    q = law_quantities(
        y[None],
        xd[None],
        xd_next[None],
        F_hat,
        G_hat,
        C,
        MATRICES.F_tilde_max,
        MATRICES.G_tilde_max,
        U_MAX,
        V_MAX,
        EPSILON,
    )
    s, psi, gamma, K_c = (float(q[k][0]) for k in ("s", "psi", "gamma", "K_c"))
    direction = np.asarray(uncertainty_direction, dtype=float)
    w = uncertainty_fraction * gamma * direction / float(C @ direction)
    y_next = F_hat @ y + G_hat * u + w
    s_next = float(C @ (xd_next - y_next))
    # Rounding: the law and s_{k+1} are sums of products with partial sums up to abs(C) @ (abs(xd_next) +
    # abs(F_hat y) + abs(G_hat u) + abs(w)) (and K_c); 1e3 eps of that covers the ~60 roundings involved.
    scale = np.abs(C) @ (np.abs(xd_next) + np.abs(F_hat) @ np.abs(y) + np.abs(G_hat * u) + np.abs(w)) + K_c
    return s, psi, gamma, s_next, 1e3 * EPS * scale, u


_floats = st.floats(-1.0, 1.0, allow_nan=False)
_vec3 = st.tuples(_floats, _floats, _floats)


@st.composite
def _cases(draw):
    y = np.array([draw(st.floats(0.0, 0.14335)), draw(st.floats(-0.1, 0.1)), draw(st.floats(-2.0, 2.0))])
    scale = 10.0 ** draw(st.floats(-7.0, -1.0))  # inside and far outside the layer
    xd = y + scale * np.array(draw(_vec3)) * np.array([1.0, 10.0, 100.0])
    xd_next = xd + np.array(draw(_vec3)) * np.array([1e-5, 1e-4, 1e-2])  # one step of a smooth trajectory
    weights = np.array([draw(st.floats(0.0, 1.0)) for _ in range(R)]) + 1e-3
    direction = np.array(draw(_vec3))
    assume(abs(float(MATRICES.sliding_surface @ direction)) > 1e-3)
    return y, xd, xd_next, weights / weights.sum(), direction, draw(st.floats(-1.0, 1.0))


def _check_theorem(law, controller, case):
    y, xd, xd_next, mu, direction, fraction = case
    s, psi, gamma, s_next, tol, u = _one_step(law, controller, y, xd, xd_next, mu, direction, fraction)
    assume(abs(u) < U_MAX)
    event("outside the layer" if abs(s) > psi else "inside the layer")
    if abs(s) > psi:
        assert abs(s_next) <= max(abs(s) - 2 * EPSILON, psi) + tol, (s, psi, s_next)
        assert np.sign(s) * (s_next - s) <= -2 * EPSILON + tol
    else:
        assert abs(s_next) <= psi + tol, (s, psi, s_next)


@pytest.mark.parametrize("controller", ["smc", "smc_imm"])
@settings(max_examples=300, deadline=None)
@given(case=_cases())
def test_reference_law_satisfies_reaching_and_invariance(controller, case):
    _check_theorem(_reference_law, controller, case)


@pytest.mark.parametrize("controller", ["smc", "smc_imm"])
@settings(max_examples=150, deadline=None)
@given(case=_cases())
def test_compiled_law_satisfies_reaching_and_invariance(compiled_law, controller, case):
    _check_theorem(compiled_law, controller, case)


def _on_the_layer(multiple: float):
    """y, xd with s_k = multiple * psi_k (e along the position, where C F_tilde_max is 0, so psi does not
    move with e_1)."""
    assert (MATRICES.sliding_surface @ MATRICES.F_tilde_max)[0] == 0.0
    y = np.array([0.07, 0.05, 0.3])
    xd_next = y + np.array([5e-6, 3e-5, 1e-3])
    psi = law_quantities(
        y[None],
        y[None],
        xd_next[None],
        MATRICES.F[0],
        MATRICES.G[0],
        MATRICES.sliding_surface,
        MATRICES.F_tilde_max,
        MATRICES.G_tilde_max,
        U_MAX,
        V_MAX,
        EPSILON,
    )["psi"][0]
    xd = y + np.array([multiple * psi / MATRICES.sliding_surface[0], 0.0, 0.0])
    return y, xd, xd_next


@pytest.mark.parametrize("backend", ["reference", "compiled"])
@pytest.mark.parametrize("controller", ["smc", "smc_imm"])
def test_just_outside_the_bound_the_inequalities_fail(backend, controller, request):
    law = _reference_law if backend == "reference" else request.getfixturevalue("compiled_law")
    weights = np.array([0.2, 0.3, 0.5, 0.7, 1.1, 1.3, 1.7, 1.9])[:R]  # any of 1 to 8 modes
    mu = weights / weights.sum()
    direction = np.array([0.0, 0.0, 1.0])
    # Invariance: s_k on the layer's edge, C w_k = +fraction gamma_k pushes s_{k+1} = -eps - C w_k outwards.
    y, xd, xd_next = _on_the_layer(1.0 - 1e-9)
    inside = _one_step(law, controller, y, xd, xd_next, mu, direction, 1.0)
    outside = _one_step(law, controller, y, xd, xd_next, mu, direction, 1.0 + 1e-3)
    assert abs(inside[0]) <= inside[1] and abs(inside[3]) <= inside[1] + inside[4]
    assert abs(outside[3]) > outside[1] + outside[4] + 1e-4 * outside[2]
    # Reaching: s_k = 3 psi_k, C w_k = -fraction gamma_k: |s| falls by less than 2 epsilon, outside the layer.
    y, xd, xd_next = _on_the_layer(3.0)
    s, psi, gamma, s_next, tol, _ = _one_step(law, controller, y, xd, xd_next, mu, direction, -(1.0 + 1e-3))
    assert abs(s_next) > max(abs(s) - 2 * EPSILON, psi) + tol
    s, psi, gamma, s_next, tol, _ = _one_step(law, controller, y, xd, xd_next, mu, direction, -1.0)
    assert abs(s_next) <= max(abs(s) - 2 * EPSILON, psi) + tol
