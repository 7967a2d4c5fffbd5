"""The IMM's degenerate regime: the same update in R-whitened eigen-coordinates (module notes of
:mod:`smcimm.control.imm`, "Degenerate regime"). Used only after gross outliers, where max Pp exceeds
1e10 lambda_min(R, Q) and the covariance-form update keeps no reliable digit."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = [
    "LOG_2PI_3",
    "MAX_DYNAMIC_RANGE",
    "Whitening",
    "whitening",
    "matvec",
    "update_whitened",
    "reimpose_noise_floor",
]  # what smcimm.control.imm uses

LOG_2PI_3 = 3.0 * math.log(2.0 * math.pi)  # the n log(2 pi) term of the Gaussian, n = 3
# Above this max(Pp) / lambda_min(noise) the covariance-form update keeps < ~6 digits (eps * 1e10).
MAX_DYNAMIC_RANGE = 1e10


class Whitening(NamedTuple):
    """Precomputed factors of an SPD noise matrix N = L L^T (R or Q), for the degenerate regime."""

    L: np.ndarray  # Cholesky factor of N
    L_inv: np.ndarray  # L^-1 (a constant 3x3 triangular factor, inverted once)
    log_det: float  # log det N
    floor: float  # lower bound on the eigenvalues of L^-1 Pp L^-T (Pp >= Q exactly)


def whitening(N: np.ndarray, Q: np.ndarray) -> Whitening:
    """:class:`Whitening` of the SPD matrix N, with the eigenvalue floor implied by Pp >= Q."""
    L = np.linalg.cholesky(N)
    L_inv = np.linalg.solve(L, np.eye(3))
    floor = float(np.linalg.eigvalsh(L_inv @ Q @ L_inv.T).min())  # Pp = F P0 F^T + Q >= Q
    for array in (L, L_inv):
        array.setflags(write=False)
    return Whitening(L, L_inv, 2.0 * float(np.log(np.diag(L)).sum()), floor)


def matvec(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched matrix-vector product ``A[j] @ v[j]``: (r, 3, 3), (r, 3) -> (r, 3)."""
    return (A @ v[:, :, None])[:, :, 0]


def _whitened_eig(P: np.ndarray, white: Whitening):
    """Eigen-decomposition of the whitened stack ``L^-1 P L^-T = V diag(lam) V^T``.

    The eigenvalues are clipped to ``white.floor``, a bound that holds exactly for Pp (Pp >= Q) and
    is only violated by rounding. Returns ``lam`` (r, 3), ``V`` and ``B = L V`` (r, 3, 3), so that
    ``P = B diag(lam) B^T`` and ``N = B B^T``.
    """
    M = white.L_inv @ P @ white.L_inv.T
    lam, V = np.linalg.eigh(0.5 * (M + M.transpose(0, 2, 1)))
    return np.maximum(lam, white.floor), V, white.L @ V


def update_whitened(xp: np.ndarray, Pp: np.ndarray, z: np.ndarray, white: Whitening):
    """The IMM's mode-matched update (3.5)-(3.6), evaluated in R-whitened eigen-coordinates.

    With ``R = L L^T`` and ``L^-1 Pp L^-T = V diag(lam) V^T``: ``S = B diag(1 + lam) B^T``,
    ``K = B diag(g) B^-1`` with ``g = lam / (1 + lam)``, and ``K R = B diag(g) B^T`` (``R = N``,
    ``B^-1 N = B^T``). Every factor is bounded (``0 <= g < 1``), so this stays
    finite and positive definite whatever the dynamic range of Pp. Used only in the degenerate
    regime (module notes); in normal operation it agrees with
    :func:`smcimm.control.imm`'s covariance-form update to rounding. ``white`` is the
    :class:`Whitening` of R (``IMMConfig.R_whitening``); returns the estimates (r, 3), covariances
    ``K R`` (r, 3, 3) and logL (r,).
    """
    lam, V, B = _whitened_eig(Pp, white)
    c = matvec(V.transpose(0, 2, 1), (z - xp) @ white.L_inv.T)  # c = V^T L^-1 nu
    g = lam / (1.0 + lam)  # eigenvalues of the whitened gain
    x = xp + matvec(B, g * c)  # xp + K nu
    P = (B * g[:, None, :]) @ B.transpose(0, 2, 1)  # K R
    log_det = white.log_det + np.log1p(lam).sum(axis=1)  # log det S = log det R + sum log(1+lam)
    log_lik = -0.5 * ((c * c / (1.0 + lam)).sum(axis=1) + log_det + LOG_2PI_3)  # (3.5)-(3.6)
    return x, P, log_lik


def reimpose_noise_floor(Pp: np.ndarray, white: Whitening) -> np.ndarray:
    """Degenerate regime: rebuild Pp with ``Pp >= Q`` (exact in theory, lost to rounding), and
    with eigenvalues >= max / MAX_DYNAMIC_RANGE, beyond which a float64 matrix is not reliably
    positive definite. This only adds uncertainty (conservative), and only after gross outliers.
    ``white`` is the :class:`Whitening` of Q (``IMMConfig.Q_whitening``)."""
    lam, _, B = _whitened_eig(Pp, white)  # floor 1: L_Q^-1 Pp L_Q^-T >= I
    lam = np.maximum(lam, lam.max(axis=1, keepdims=True) / MAX_DYNAMIC_RANGE)
    return (B * lam[:, None, :]) @ B.transpose(0, 2, 1)
