"""The reference IMM's degenerate-regime helpers (src/smcimm/control/imm_degenerate.py)."""

from __future__ import annotations

import numpy as np

from smcimm.control.imm import IMMConfig
from smcimm.control.imm_degenerate import MAX_DYNAMIC_RANGE, reimpose_noise_floor, update_whitened
from tests.controller_cases import default_constants


def _config(Q=None, R=None) -> IMMConfig:
    Q = 1e-6 * np.eye(3) if Q is None else Q
    R = 1e-6 * np.eye(3) if R is None else R
    model = default_constants()
    r = model.n_modes
    return IMMConfig(model.F, model.G, Q, R, np.full((r, r), 1 / r), 1e-6)


def test_noise_floor_restores_pp_above_q_and_bounds_the_dynamic_range():
    """After rounding damage (here an indefinite, 1e20-range stack) the rebuilt Pp is symmetric and, in
    Q-whitened coordinates (M = L^-1 Pp L^-T, Q = L L^T), has eigenvalues >= 1 (Pp >= Q) and a
    max/min ratio <= MAX_DYNAMIC_RANGE (both within rounding).

    Rounding: the eigenvalues of the whitened M (3 x 3, built and whitened by a few products) carry an
    absolute error of a few eps ||M|| = eps lam_max, so relative to lam_min an error of about
    eps kappa with kappa = lam_max / lam_min = 1e10 (2e-6; measured 1.1e-6 with OpenBLAS's SkylakeX
    kernels). The tolerance is 16 eps kappa (3.6e-5): far below the 1e20 range of the input."""
    config = _config(Q=np.diag([1e-6, 2e-6, 4e-6]))
    rng = np.random.default_rng(3)
    r = config.n_modes
    V = np.linalg.qr(rng.standard_normal((r, 3, 3)))[0]
    Pp = (V * np.array([1e14, 1e-6, -1e-9])[None, None, :]) @ V.transpose(0, 2, 1)
    rebuilt = reimpose_noise_floor(Pp, config.Q_whitening)
    assert np.allclose(rebuilt, rebuilt.transpose(0, 2, 1), rtol=1e-12, atol=0)
    L_inv = np.linalg.inv(np.linalg.cholesky(config.Q))
    tolerance = 16 * np.finfo(float).eps * MAX_DYNAMIC_RANGE
    for P in rebuilt:
        lam = np.linalg.eigvalsh(L_inv @ P @ L_inv.T)
        assert lam.min() >= 1 - tolerance and lam.max() / lam.min() <= MAX_DYNAMIC_RANGE * (1 + tolerance)


def test_whitened_update_stays_finite_and_positive_definite_at_huge_range():
    """Where the covariance form keeps no digit (Pp 1e18 x R), the whitened update still returns finite
    estimates, a symmetric positive definite K R and finite log-likelihoods."""
    config = _config()
    r = config.n_modes
    Pp = np.stack([np.diag([1e12, 1e-6, 1e-6])] * r)
    xp, z = np.zeros((r, 3)), np.array([1.0, 1e-3, -1e-3])
    x, P, log_lik = update_whitened(xp, Pp, z, config.R_whitening)
    assert np.isfinite(x).all() and np.isfinite(log_lik).all()
    for Pj in P:
        assert np.linalg.eigvalsh(0.5 * (Pj + Pj.T)).min() > 0
    assert np.allclose(x[:, 0], 1.0, rtol=1e-9)  # K -> I along the huge direction
