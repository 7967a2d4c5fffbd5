"""Per-mode linearisation against the paper's printed matrices (5.4)-(5.9), and the equations' backends."""

from __future__ import annotations

import casadi
import numpy as np
import pytest
import sympy

from codegen.design.linearise import linearise, linearise_mode, symbolic_step
from model import eha_step, load_parameters
from tests.conftest import mode_names, set_parameter
from tests.paper_values import PAPER_F, PAPER_F_TILDE_MAX, PRINTED_HALF_UNIT

MODE_NAMES = mode_names()
EPS = float(np.finfo(float).eps)


@pytest.fixture(scope="module")
def models():
    return linearise(load_parameters())


@pytest.mark.paper
@pytest.mark.parametrize("index,name", list(enumerate(PAPER_F)))
def test_F_matches_paper_to_printed_precision(models, index, name):
    assert models.mode_names[index] == name
    np.testing.assert_allclose(models.F[index], PAPER_F[name], rtol=0, atol=PRINTED_HALF_UNIT)


@pytest.mark.paper
def test_F_tilde_max_matches_paper(models):
    np.testing.assert_allclose(models.F_tilde_max, PAPER_F_TILDE_MAX, rtol=0, atol=PRINTED_HALF_UNIT)
    np.testing.assert_array_equal(models.G_tilde_max, np.zeros(3))


@pytest.mark.paper
def test_G_differs_from_print_as_documented(models):
    """Table 1 gives G = 0.0136565; the paper prints 0.0135, which Dp = 6.8e-7 would give (0.01351)."""
    for g in models.G:
        np.testing.assert_array_equal(g[:2], [0, 0])
        assert g[2] == pytest.approx(0.0136565, abs=5e-8)
        assert abs(round(g[2], 4) - 0.0135) > 1e-4  # the print is NOT reproduced from Table 1
    _, g_low_dp = linearise_mode(load_parameters(), "normal", {"Dp": 6.8e-7 / 6.876e-7})
    assert g_low_dp[2] == pytest.approx(0.01351, abs=5e-6)


@pytest.mark.paper
def test_tripled_friction_does_not_give_printed_F2():
    """The text says "increased 3 times"; tripling B gives -62.6995 and -0.1648, not (5.5)."""
    F, _ = linearise_mode(load_parameters(), "normal", {"B": 3.0})
    assert F[2, 1] == pytest.approx(-62.6995, abs=PRINTED_HALF_UNIT)
    assert F[2, 2] == pytest.approx(-0.1648, abs=PRINTED_HALF_UNIT)


def test_coulomb_bound(models):
    for name, bound in zip(models.mode_names, models.coulomb_bounds):
        p = load_parameters().mode_parameters(name)
        expected = p["T"] * p["beta_e"] * p["L"] * p["B0"] / (p["M"] * p["V0"])
        assert bound == pytest.approx(expected, rel=1e-14, abs=1e-300)


def test_coulomb_bound_is_computed_in_one_place(models):
    """The generator's bounds are model.coulomb_bound's, which the certified gain of the simulation uses."""
    import model

    parameters = load_parameters()
    assert list(models.coulomb_bounds) == [
        model.coulomb_bound(parameters.mode_parameters(name)) for name in models.mode_names
    ]


@pytest.mark.paper
def test_coulomb_bound_is_the_papers(models):
    assert models.coulomb_bounds[0] == pytest.approx(0.00948, abs=5e-6)


def _casadi_step(p):
    x, u = casadi.SX.sym("x", 3), casadi.SX.sym("u")
    f = casadi.vertcat(*eha_step([x[0], x[1], x[2]], u, p, casadi))
    return casadi.Function("f", [x, u], [f, casadi.jacobian(f, x), casadi.jacobian(f, u)])


@pytest.mark.parametrize("mode", MODE_NAMES)
def test_sympy_and_casadi_instantiations_agree(mode):
    """Both backends evaluate (5.1)-(5.3) with the same operations in possibly different orders: each
    component agrees to a few eps relative to the largest of its terms (x3's terms reach ~1e3 m/s^2
    while their sum can be near 0, so an atol of eps x that scale, not an rtol alone)."""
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
        _, jac_x, jac_u = step(x, u)
        scale = np.abs(np.asarray(jac_x)) @ np.abs(x) + np.abs(np.asarray(jac_u)).ravel() * abs(u) + np.abs(x)
        np.testing.assert_allclose(
            np.asarray(step(x, u)[0]).ravel(), expected, rtol=1e-13, atol=16 * EPS * scale.max()
        )


@pytest.mark.parametrize("mode_index", range(len(MODE_NAMES)))
def test_jacobian_at_operating_points_equals_emitted_F(models, mode_index):
    p = load_parameters().mode_parameters(models.mode_names[mode_index])
    step = _casadi_step(p)
    for x in ([0.0, 0.05, 0.1], [0.1, -0.08, -0.3], [0.07, 1e-6, 5.0], [0.01, -1e-6, 0.0]):
        _, jac_x, jac_u = step(x, 123.0)
        # F = I + T A: the diagonal's 1 is the largest term that can cancel, hence atol = 8 eps.
        np.testing.assert_allclose(np.asarray(jac_x), models.F[mode_index], rtol=1e-14, atol=8 * EPS)
        np.testing.assert_allclose(np.asarray(jac_u).ravel(), models.G[mode_index], rtol=1e-14, atol=0)


def test_changed_parameter_changes_matrices_as_equations_predict(default_params_text, write_params):
    """Doubling the mass halves F32 and G3 of (5.3); F33 loses half its B/M part, not the leakage part."""
    p = load_parameters().mode_parameters(MODE_NAMES[0])
    base = linearise(load_parameters())
    doubled = set_parameter(default_params_text, "M", repr(2 * load_parameters().physical["M"]))
    changed = linearise(load_parameters(write_params(doubled)))
    np.testing.assert_allclose(changed.F[:, 2, 1], base.F[:, 2, 1] / 2, rtol=1e-12)
    np.testing.assert_allclose(changed.G[:, 2], base.G[:, 2] / 2, rtol=1e-12)
    expected_f33 = 1 - p["T"] * (p["B"] / (2 * p["M"]) + p["beta_e"] * p["L"] / p["V0"])
    assert changed.F[0, 2, 2] == pytest.approx(expected_f33, rel=1e-13, abs=8 * EPS)
    assert changed.F[0, 2, 2] != pytest.approx(base.F[0, 2, 2], rel=1e-3)
    np.testing.assert_array_equal(changed.F[:, :2], base.F[:, :2])
