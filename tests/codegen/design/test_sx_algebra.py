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
