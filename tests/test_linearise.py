"""Per-mode linearisation against the paper's printed matrices (5.4)-(5.9), and the equations' backends."""

from __future__ import annotations

import casadi
import numpy as np
import pytest
import sympy

from codegen.linearise import linearise, linearise_mode, symbolic_step
from conftest import set_parameter
from model import eha_step, load_parameters

# Printed values of (5.4)-(5.6) and (5.9), 4 decimals: compare to half a unit of the last place.
PAPER_F = {
    "normal": [[1, 0.0001, 0], [0, 1, 0.0001], [0, -41.0258, 0.6099]],
    "friction": [[1, 0.0001, 0], [0, 1, 0.0001], [0, -51.8627, 0.2226]],
    "leakage": [[1, 0.0001, 0], [0, 1, 0.0001], [0, -73.5364, 0.6015]],
}
PAPER_F_TILDE_MAX = [[0, 0, 0], [0, 0, 0], [0, 8.6695, 0.3099]]
PRINTED_HALF_UNIT = 0.5e-4


@pytest.fixture(scope="module")
def models():
    return linearise(load_parameters())


@pytest.mark.parametrize("index,name", list(enumerate(PAPER_F)))
def test_F_matches_paper_to_printed_precision(models, index, name):
    assert models.mode_names[index] == name
    np.testing.assert_allclose(models.F[index], PAPER_F[name], rtol=0, atol=PRINTED_HALF_UNIT)


def test_F_tilde_max_matches_paper(models):
    np.testing.assert_allclose(models.F_tilde_max, PAPER_F_TILDE_MAX, rtol=0, atol=PRINTED_HALF_UNIT)
    np.testing.assert_array_equal(models.G_tilde_max, np.zeros(3))


def test_G_differs_from_print_as_documented(models):
    """Table 1 gives G = 0.0136565; the paper prints 0.0135, which Dp = 6.8e-7 would give (0.01351)."""
    for g in models.G:
        np.testing.assert_array_equal(g[:2], [0, 0])
        assert g[2] == pytest.approx(0.0136565, abs=5e-8)
        assert abs(round(g[2], 4) - 0.0135) > 1e-4  # the print is NOT reproduced from Table 1
    _, g_low_dp = linearise_mode(load_parameters(), "normal", {"Dp": 6.8e-7 / 6.876e-7})
    assert g_low_dp[2] == pytest.approx(0.01351, abs=5e-6)


def test_tripled_friction_does_not_give_printed_F2():
    """The text says "increased 3 times"; tripling B gives -62.6995 and -0.1648, not (5.5)."""
    F, _ = linearise_mode(load_parameters(), "normal", {"B": 3.0})
    assert F[2, 1] == pytest.approx(-62.6995, abs=PRINTED_HALF_UNIT)
    assert F[2, 2] == pytest.approx(-0.1648, abs=PRINTED_HALF_UNIT)


def test_coulomb_bound(models):
    p = load_parameters().mode_parameters("normal")
    expected = p["T"] * p["beta_e"] * p["L"] * p["B0"] / (p["M"] * p["V0"])
    assert models.coulomb_bounds[0] == pytest.approx(expected, rel=1e-14)
    assert models.coulomb_bounds[0] == pytest.approx(0.00948, abs=5e-6)


def _casadi_step(p):
    x, u = casadi.SX.sym("x", 3), casadi.SX.sym("u")
    f = casadi.vertcat(*eha_step([x[0], x[1], x[2]], u, p, casadi))
    return casadi.Function("f", [x, u], [f, casadi.jacobian(f, x), casadi.jacobian(f, u)])


@pytest.mark.parametrize("mode", ["normal", "friction", "leakage"])
def test_sympy_and_casadi_instantiations_agree(mode):
    parameters = load_parameters()
    p = parameters.mode_parameters(mode) | {"B2": 3.0}  # exercise the B2 terms too
    f_sym, x_sym, u_sym, p_sym = symbolic_step()
    f_num = sympy.lambdify([list(x_sym), u_sym], f_sym.subs({p_sym[k]: v for k, v in p.items()}), "numpy")
    step = _casadi_step(p)
    rng = np.random.default_rng(0)
    for _ in range(50):
        x = rng.normal(0, [0.05, 0.1, 1.0])
        x[1] = np.copysign(max(abs(x[1]), 1e-4), x[1])  # both signs of velocity, away from 0
        u = rng.normal(0, 100)
        expected = np.asarray(f_num(x, u), dtype=float).ravel()
        np.testing.assert_allclose(np.asarray(step(x, u)[0]).ravel(), expected, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("mode_index", [0, 1, 2])
def test_jacobian_at_operating_points_equals_emitted_F(models, mode_index):
    p = load_parameters().mode_parameters(models.mode_names[mode_index])
    step = _casadi_step(p)
    for x in ([0.0, 0.05, 0.1], [0.1, -0.08, -0.3], [0.07, 1e-6, 5.0], [0.01, -1e-6, 0.0]):
        _, jac_x, jac_u = step(x, 123.0)
        np.testing.assert_allclose(np.asarray(jac_x), models.F[mode_index], rtol=1e-14, atol=0)
        np.testing.assert_allclose(np.asarray(jac_u).ravel(), models.G[mode_index], rtol=1e-14, atol=0)


def test_changed_parameter_changes_matrices_as_equations_predict(default_params_text, write_params):
    """Doubling the mass halves F32 and G3 of (5.3); F33 loses half its B/M part, not the leakage part."""
    p = load_parameters().mode_parameters("normal")
    base = linearise(load_parameters())
    changed = linearise(load_parameters(write_params(set_parameter(default_params_text, "M", "14.752"))))
    np.testing.assert_allclose(changed.F[:, 2, 1], base.F[:, 2, 1] / 2, rtol=1e-12)
    np.testing.assert_allclose(changed.G[:, 2], base.G[:, 2] / 2, rtol=1e-12)
    expected_f33 = 1 - p["T"] * (p["B"] / (2 * p["M"]) + p["beta_e"] * p["L"] / p["V0"])
    assert changed.F[0, 2, 2] == pytest.approx(expected_f33, rel=1e-13)
    assert changed.F[0, 2, 2] != pytest.approx(base.F[0, 2, 2], rel=1e-3)
    np.testing.assert_array_equal(changed.F[:, :2], base.F[:, :2])
