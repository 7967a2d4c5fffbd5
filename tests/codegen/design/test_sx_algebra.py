"""Scalar-level algebra of the controller graphs: constant folding, symmetry, evaluation order."""

from __future__ import annotations

import casadi as ca
import numpy as np

from codegen.design import sx_algebra as sa


def test_exact_zeros_and_ones_are_folded_before_casadi_sees_them():
    x = ca.SX.sym("x")
    assert sa.mul(0.0, x) == 0.0 and sa.mul(x, 0.0) == 0.0
    assert sa.mul(1.0, x) is x and sa.add(0.0, x) is x
    assert sa.dot([0.0, 1.0, 0.0], [x, x, x]) is x  # one entry survives, unmultiplied
    assert sa.mul(2.0, 3.0) == 6.0 and not sa.is_const(x)


def test_symmetric_products_mirror_their_upper_triangle():
    A = ca.SX.sym("A", 3, 3)
    rows = [[A[i, j] for j in range(3)] for i in range(3)]
    out = sa.sym_abt(rows, rows)  # A A^T
    for a in range(3):
        for c in range(a):
            assert ca.is_equal(out[a][c], out[c][a])  # the same node, not a recomputation
    value = np.random.default_rng(0).standard_normal((3, 3))
    f = ca.Function("f", [A], [ca.vertcat(*[v for row in out for v in row])])
    assert np.allclose(np.array(f(value)).reshape(3, 3), value @ value.T, rtol=1e-15, atol=0)


def test_dot_sums_left_to_right_and_views_read_the_upper_triangle():
    v = ca.SX.sym("v", 9)
    sym = sa.sym_from_flat(v)
    assert all(ca.is_equal(sym[a][c], v[3 * min(a, c) + max(a, c)]) for a in range(3) for c in range(3))
    a, b, c = (ca.SX.sym(n) for n in "abc")
    assert str(sa.dot([a, b, c], [1.5, 2.5, 3.5])) == str((1.5 * a + 2.5 * b) + 3.5 * c)
    assert sa.const(np.eye(2)) == [[1.0, 0.0], [0.0, 1.0]] and sa.elements(v)[4] is not None


def test_symmetric_quadratic_form_reads_the_upper_triangle_only():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((3, 3))
    upper = np.triu(A) + np.triu(A, 1).T  # the symmetric matrix of A's upper triangle
    lower_garbage = np.triu(A) + np.tril(rng.standard_normal((3, 3)), -1)
    v = rng.standard_normal(3)
    got = sa.sym_quad(lower_garbage.tolist(), v.tolist())
    assert abs(got - v @ upper @ v) <= 1e-14 * (np.abs(upper).sum() * np.abs(v).max() ** 2)
    x = ca.SX.sym("x", 3)
    identity = sa.sym_quad(sa.const(np.eye(3)), [x[0], x[1], x[2]])
    assert str(identity) == "((sq(x_0)+sq(x_1))+sq(x_2))"  # zero off-diagonal terms folded away


def _ldl_function(m: int, floor: bool = False):
    """``(S upper triangle as an m x m symbol, b[, floor]) -> (S^-1 b, b^T S^-1 b, det S, 1/pivots)``."""
    S = ca.SX.sym("S", m, m)
    b = ca.SX.sym("b", m)
    f = ca.SX.sym("f", m)
    rows = [[S[min(i, j), max(i, j)] for j in range(m)] for i in range(m)]
    factor = sa.ldl_factor(rows, [f[i] for i in range(m)] if floor else None)
    bs = [b[i] for i in range(m)]
    outputs = [
        ca.vertcat(*sa.ldl_solve(factor, bs)),
        sa.ldl_quad(factor, bs),
        factor.determinant,
        ca.vertcat(*factor.inverse_pivots),
    ]
    return ca.Function("ldl", [S, b, f], outputs, {"cse": True})


def _random_spd(rng, m: int, condition: float) -> np.ndarray:
    """Q diag Q^T with eigenvalues log-spaced over ``condition``, scaled to about 1e-6 (covariance-like)."""
    Q, _ = np.linalg.qr(rng.standard_normal((m, m)))
    return 1e-6 * (Q * np.logspace(0, -np.log10(condition), m)) @ Q.T


def test_ldl_solve_quad_and_determinant_against_numpy_for_every_size():
    """m = 1..8, 40 random SPD matrices each, condition numbers 1 to 1e6: S^-1 b, b^T S^-1 b and det S
    against numpy (LAPACK's LU solve, slogdet). Tolerance: LDL^T without pivoting of an SPD matrix is
    backward stable (Higham, Accuracy and Stability, Thm. 10.3 for Cholesky), so the solution's relative
    error is at most about c m eps cond(S); c = 4 covers LAPACK's own error of the same size. The
    determinant is a product of m pivots, each relatively accurate to about m eps cond(S)."""
    rng = np.random.default_rng(11)
    eps = np.finfo(float).eps
    for m in range(1, 9):
        f = _ldl_function(m)
        for trial in range(40):
            condition = 10.0 ** rng.uniform(0, 6)
            S = _random_spd(rng, m, condition)
            b = rng.standard_normal(m) * 1e-3
            x, q, det, _ = (np.array(v, dtype=float).ravel() for v in f(S, b, np.zeros(m)))
            cond = np.linalg.cond(S)
            bound = 4 * m * eps * cond
            expected = np.linalg.solve(S, b)
            assert np.linalg.norm(x - expected) <= bound * np.linalg.norm(expected), (m, trial)
            assert abs(q[0] - b @ expected) <= bound * abs(b @ expected), (m, trial)
            sign, logdet = np.linalg.slogdet(S)
            assert sign > 0 and abs(det[0] / np.exp(logdet) - 1.0) <= m * bound, (m, trial)


def test_ldl_has_one_division_per_pivot_and_none_in_the_solve():
    """The factorisation and both solves of size m emit exactly m division instructions (one reciprocal
    per pivot; CasADi would rewrite a product by a plain reciprocal node as a division per use)."""
    for m in range(1, 9):
        f = _ldl_function(m)
        divisions = sum(f.instruction_id(k) == ca.OP_DIV for k in range(f.n_instructions()))
        assert divisions == m, m


def test_pivot_floor_changes_nothing_where_s_is_well_conditioned_and_bounds_the_reciprocals():
    """S = P + R with P >= 0: R's pivots are lower bounds of S's, so flooring at them leaves every
    well-conditioned S's results bitwise; for P = 1e20 v v^T (cond beyond float64) the reciprocals stay
    finite and at most 1 / R's pivots (unfloored, rounding can leave a pivot 0 or negative)."""
    rng = np.random.default_rng(12)
    f_plain, f_floor = _ldl_function(3), _ldl_function(3, floor=True)
    pivots_of = _ldl_function(3)
    for trial in range(40):
        R = _random_spd(rng, 3, 10.0)
        P = _random_spd(rng, 3, 100.0)
        b = rng.standard_normal(3)
        floor = 1.0 / np.array(pivots_of(R, b, np.zeros(3))[3], dtype=float).ravel()
        plain = [np.array(v, dtype=float) for v in f_plain(P + R, b, floor)]
        floored = [np.array(v, dtype=float) for v in f_floor(P + R, b, floor)]
        assert all(np.array_equal(u, v) for u, v in zip(plain, floored)), trial
        v = rng.standard_normal(3)
        huge = 1e20 * np.outer(v, v) + R
        inverse = np.array(f_floor(huge, b, floor)[3], dtype=float).ravel()
        assert np.all(np.isfinite(inverse)) and np.all(inverse <= 1.0 / floor * (1 + 1e-15)), trial
