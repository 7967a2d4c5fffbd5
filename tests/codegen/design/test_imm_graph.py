"""The IMM cycle graph's rewrites against the textbook formulas (numpy; numbers through the same code:
floats, or CasADi DM values where the graph selects with ``if_else``)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from codegen.design.imm_graph import _mix, _update


def _spd(rng, n=3):
    A = rng.standard_normal((n, n))
    return A @ A.T + 0.1 * np.eye(n)


def test_mixing_about_mode_0_is_the_mixing_of_the_paper():
    """(3.1)-(3.4) with the spread about mode 0 and the covariances as M_0 + sum_{i>0} mu_ij (M_i - M_0)
    agree with the direct sum_i mu_ij (P_i + (x_i - x0_j)(x_i - x0_j)^T), including a zero column of the
    transition matrix with mu_floor = 0 (cbar_j = 0: mixing with the unconditional mu)."""
    rng = np.random.default_rng(3)
    for trial in range(50):
        r = 3
        mu = rng.dirichlet(np.ones(r))
        Pi = rng.dirichlet(np.ones(r), size=r)
        if trial % 10 == 0:
            Pi[:, 2] = 0.0
            Pi /= Pi.sum(axis=1, keepdims=True)
        xs = rng.standard_normal((r, 3)) * 1e-2
        Ps = np.stack([_spd(rng) * 1e-4 for _ in range(r)])
        as_dm = np.vectorize(ca.DM, otypes=[object])
        cbar, x0, P0 = _mix(list(as_dm(mu)), as_dm(xs).tolist(), as_dm(Ps).tolist(), as_dm(Pi).tolist())
        cbar = [float(c) for c in cbar]
        x0 = [[float(v) for v in x] for x in x0]
        P0 = [[[float(v) for v in row] for row in P] for P in P0]
        for j in range(r):
            c = Pi[:, j] @ mu
            w = Pi[:, j] * mu / c if c > 0 else mu
            x_mixed = w @ xs
            P_mixed = sum(w[i] * (Ps[i] + np.outer(xs[i] - x_mixed, xs[i] - x_mixed)) for i in range(r))
            assert np.isclose(cbar[j], c, rtol=1e-15, atol=0)
            assert np.allclose(x0[j], x_mixed, rtol=1e-13, atol=1e-16)
            assert np.allclose(np.array(P0[j], dtype=float), P_mixed, rtol=1e-11, atol=1e-16)


def test_update_is_the_kalman_update_with_H_identity():
    """x = xp + K nu, P = K R (= (I - K) Pp), q = nu^T S^-1 nu, det S, against numpy's solve."""
    rng = np.random.default_rng(4)
    for _ in range(50):
        Pp, R = _spd(rng) * 1e-4, _spd(rng) * 1e-6
        xp, y = rng.standard_normal(3), rng.standard_normal(3)
        x, P, q, det = _update(xp.tolist(), Pp.tolist(), y.tolist(), R.tolist())
        S = Pp + R
        K = np.linalg.solve(S, Pp).T
        nu = y - xp
        # Tolerances: cofactor inverse vs LU solve differ by about cond(S) eps (cond up to ~1e4 here),
        # relative to the size of the terms, not of a result that cancels; (I - K) Pp cancels more.
        scale = np.abs(xp).max() + np.abs(K @ nu).max()
        assert np.allclose(x, xp + K @ nu, rtol=0, atol=1e-11 * scale)
        assert np.allclose(
            np.array(P, dtype=float), (np.eye(3) - K) @ Pp, rtol=0, atol=1e-9 * np.abs(Pp).max()
        )
        assert np.isclose(q, nu @ np.linalg.solve(S, nu), rtol=1e-9, atol=0)
        assert np.isclose(det, np.linalg.det(S), rtol=1e-9, atol=0)  # det ~ 1e-12: no absolute floor
