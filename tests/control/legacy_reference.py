"""The reference controllers as they were when they were fixed at 3 states with H = I: a frozen copy.

The sized controllers of :mod:`smcimm.control` must compute exactly what this copy computes for
n = 3, H = I (same operations in the same order), because the EHA's results are compared with the
CasADi graph and the compiled C at tight tolerances. Comparing with this copy, rather than with
recorded numbers, keeps the check independent of the machine's BLAS/LAPACK kernels: both sides run
on the same machine. Validation is left out (the sized config validates); only the arithmetic is
copied, verbatim.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = ["LegacyIMM", "legacy_imm_cycle", "legacy_imm_combine", "legacy_mix", "legacy_smc_law"]

LOG_2PI_3 = 3.0 * math.log(2.0 * math.pi)
MAX_DYNAMIC_RANGE = 1e10


class Whitening(NamedTuple):
    L: np.ndarray
    L_inv: np.ndarray
    log_det: float
    floor: float


def whitening(N: np.ndarray, Q: np.ndarray) -> Whitening:
    L = np.linalg.cholesky(N)
    L_inv = np.linalg.solve(L, np.eye(3))
    floor = float(np.linalg.eigvalsh(L_inv @ Q @ L_inv.T).min())
    return Whitening(L, L_inv, 2.0 * float(np.log(np.diag(L)).sum()), floor)


def matvec(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    return (A @ v[:, :, None])[:, :, 0]


def _whitened_eig(P: np.ndarray, white: Whitening):
    M = white.L_inv @ P @ white.L_inv.T
    lam, V = np.linalg.eigh(0.5 * (M + M.transpose(0, 2, 1)))
    return np.maximum(lam, white.floor), V, white.L @ V


def update_whitened(xp, Pp, z, white: Whitening):
    lam, V, B = _whitened_eig(Pp, white)
    c = matvec(V.transpose(0, 2, 1), (z - xp) @ white.L_inv.T)
    g = lam / (1.0 + lam)
    x = xp + matvec(B, g * c)
    P = (B * g[:, None, :]) @ B.transpose(0, 2, 1)
    log_det = white.log_det + np.log1p(lam).sum(axis=1)
    log_lik = -0.5 * ((c * c / (1.0 + lam)).sum(axis=1) + log_det + LOG_2PI_3)
    return x, P, log_lik


def reimpose_noise_floor(Pp, white: Whitening):
    lam, _, B = _whitened_eig(Pp, white)
    lam = np.maximum(lam, lam.max(axis=1, keepdims=True) / MAX_DYNAMIC_RANGE)
    return (B * lam[:, None, :]) @ B.transpose(0, 2, 1)


class LegacyIMM:
    """The derived quantities the old ``IMMConfig`` computed at construction (Q, R shared, 3 x 3)."""

    def __init__(self, F, G, Q, R, transition, mu_floor=1e-6, z_limit=1e6):
        self.F = np.array(F, dtype=float)
        self.G = np.array(G, dtype=float)
        self.Q = np.array(Q, dtype=float)
        self.R = np.array(R, dtype=float)
        self.Q, self.R = 0.5 * (self.Q + self.Q.T), 0.5 * (self.R + self.R.T)
        self.transition = np.array(transition, dtype=float)
        self.mu_floor, self.z_limit = float(mu_floor), float(z_limit)
        self.F_T = np.ascontiguousarray(self.F.transpose(0, 2, 1))
        self.transition_T = np.ascontiguousarray(self.transition.T)
        self.dense = bool(np.all(self.transition > 0.0))
        self.R_whitening = whitening(self.R, self.Q)
        self.Q_whitening = whitening(self.Q, self.Q)
        smallest = min(np.linalg.eigvalsh(M).min() for M in (self.R, self.Q))
        self.degenerate_limit = MAX_DYNAMIC_RANGE * float(smallest)


def _mix(mu, x, P, config: LegacyIMM):
    r = mu.shape[0]
    cbar = config.transition_T @ mu
    if config.dense or cbar.min() > 0.0:
        weights = config.transition_T * mu / cbar[:, None]
    else:
        joint = config.transition_T * mu
        joint[cbar <= 0.0] = mu
        weights = joint / joint.sum(axis=1, keepdims=True)
    x0 = weights @ x
    D = x - x0[:, None, :]
    spread = (weights[:, :, None] * D).transpose(0, 2, 1) @ D
    P0 = (weights @ P.reshape(r, 9)).reshape(r, 3, 3) + spread
    return cbar, x0, P0


def _update(xp, Pp, z, config: LegacyIMM):
    nu = z - xp
    S = Pp + config.R
    try:
        X = np.linalg.solve(S, np.concatenate((Pp, nu[:, :, None]), axis=2))
    except np.linalg.LinAlgError:
        return update_whitened(xp, Pp, z, config.R_whitening)
    K_T = X[:, :, :3]
    K = K_T.transpose(0, 2, 1)
    x = xp + matvec(K, nu)
    P = K @ config.R
    log_det = np.linalg.slogdet(S)[1]
    mahalanobis = (nu * X[:, :, 3]).sum(axis=1)
    log_lik = -0.5 * (mahalanobis + log_det + LOG_2PI_3)
    return x, P, log_lik


def _mode_probabilities(cbar, log_lik, mu_floor):
    p = cbar
    if log_lik is not None:
        a = [math.log(c) + ll if c > 0.0 else -math.inf for c, ll in zip(cbar, log_lik)]
        a_max = max(a)
        if math.isfinite(a_max):
            p = [math.exp(v - a_max) for v in a]
    threshold = mu_floor * sum(p)
    floored = [v if v > threshold else threshold for v in p]
    return np.array(floored) / sum(floored)


def legacy_imm_cycle(mu, x, P, u_prev: float, z, config: LegacyIMM):
    """One old IMM cycle; returns (mu, x, P, skipped)."""
    u_prev = float(u_prev)
    z = np.asarray(z, dtype=float)
    cbar, x0, P0 = _mix(mu, x, P, config)
    xp = matvec(config.F, x0) + config.G * u_prev
    Pp = config.F @ P0 @ config.F_T + config.Q
    degenerate = Pp.max() > config.degenerate_limit
    if degenerate:
        Pp = reimpose_noise_floor(Pp, config.Q_whitening)
    z_limit = config.z_limit
    skipped = not all(math.isfinite(z_i) and abs(z_i) <= z_limit for z_i in z.tolist())
    if skipped:
        x, P, log_lik = xp, Pp, None
    else:
        if degenerate:
            x, P, log_lik = update_whitened(xp, Pp, z, config.R_whitening)
        else:
            x, P, log_lik = _update(xp, Pp, z, config)
        log_lik = log_lik.tolist()
    mu = _mode_probabilities(cbar.tolist(), log_lik, config.mu_floor)
    P = 0.5 * (P + P.transpose(0, 2, 1))
    return mu, x, P, skipped


legacy_mix = _mix


def legacy_imm_combine(mu, x, P):
    x_hat = mu @ x
    d = x - x_hat
    P_hat = (mu @ P.reshape(-1, 9)).reshape(3, 3) + (d.T * mu) @ d
    return x_hat, 0.5 * (P_hat + P_hat.T)


def legacy_smc_law(y, xd_k, xd_next, F_hat, G_hat, C, Ft, Gt, u_max, v_max, epsilon, gain_offset=0.0):
    """The old law (2.5)-(2.10) on 3-vectors, with the old config's precomputation inlined."""
    C, Ft, Gt, v_max = (np.asarray(a, dtype=float) for a in (C, Ft, Gt, v_max))
    C_Ft = C @ Ft
    C_Gt, C_v = float(C @ Gt), float(C @ v_max)
    psi_const = C_Gt * u_max + C_v + float(gain_offset) + epsilon
    k1, k2, k3 = C_Ft.tolist()
    c1, c2, c3 = C.tolist()
    y = np.asarray(y, dtype=float).tolist()
    xd_k = np.asarray(xd_k, dtype=float).tolist()
    xd_next = np.asarray(xd_next, dtype=float).tolist()
    e = [xd_k[0] - y[0], xd_k[1] - y[1], xd_k[2] - y[2]]
    s = c1 * e[0] + c2 * e[1] + c3 * e[2]
    (f11, f12, f13), (f21, f22, f23), (f31, f32, f33) = np.asarray(F_hat, dtype=float).tolist()
    g1, g2, g3 = np.asarray(G_hat, dtype=float).tolist()
    CG = c1 * g1 + c2 * g2 + c3 * g3
    y1, y2, y3 = y
    CFy = (
        c1 * (f11 * y1 + f12 * y2 + f13 * y3)
        + c2 * (f21 * y1 + f22 * y2 + f23 * y3)
        + c3 * (f31 * y1 + f32 * y2 + f33 * y3)
    )
    u_eq = ((c1 * xd_next[0] + c2 * xd_next[1] + c3 * xd_next[2]) - CFy) / CG
    psi = (
        (k1 * abs(e[0]) + k2 * abs(e[1]) + k3 * abs(e[2]))
        + (k1 * abs(xd_k[0]) + k2 * abs(xd_k[1]) + k3 * abs(xd_k[2]))
        + psi_const
    )
    K_c = psi + epsilon
    sat = min(max(s / psi, -1.0), 1.0)
    u = u_eq - s / CG + K_c * sat / CG
    if u != u:
        u = 0.0
    return min(max(u, -u_max), u_max)
