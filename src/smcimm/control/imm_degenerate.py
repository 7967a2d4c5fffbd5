"""The IMM's degenerate regime: the same update in whitened eigen-coordinates (module notes of
:mod:`smcimm.control.imm`, "Degenerate regime"). Used only after gross outliers, where max Pp exceeds
1e10 lambda_min(R, Q) and the covariance-form update keeps no reliable digit, or when LAPACK reports
the innovation covariance S singular.

Two forms of the one update (3.5)-(3.6):

* H = I (:func:`update_whitened`): an eigen-decomposition of the R-whitened ``Pp``, the form the
  generated C mirrors for the paper's full-state measurement.
* any full-row-rank m x n H (:func:`update_whitened_general`): ``Pp`` is factored as ``A A^T`` in
  Q-whitened eigen-coordinates and the R-whitened measurement matrix ``W = L_R^-1 H A`` (m x n) is
  decomposed by an SVD; every factor of the update is then bounded (``s / (1 + s^2) <= 1/2``,
  ``1 / (1 + s^2) <= 1``), so the result is finite and positive semi-definite whatever the dynamic
  range of Pp. For H = I it is the same update as :func:`update_whitened` (to rounding), only
  computed another way, so the paper's case keeps the first form.

The noise factors may be shared by the modes (2-D) or one per mode (3-D stacks, when the plant gives
Q or R per fault mode); every function below accepts both.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = [
    "LOG_2PI",
    "LOG_2PI_3",
    "MAX_DYNAMIC_RANGE",
    "Whitening",
    "whitening",
    "matvec",
    "update_whitened",
    "update_whitened_general",
    "reimpose_noise_floor",
]  # what smcimm.control.imm uses

LOG_2PI = math.log(2.0 * math.pi)  # times m: the m log(2 pi) term of the m-dimensional Gaussian
LOG_2PI_3 = 3.0 * LOG_2PI  # m = 3; written as 3.0 * log(2 pi), the value the H = I path always used
# Above this max(Pp) / lambda_min(noise) the covariance-form update keeps < ~6 digits (eps * 1e10).
MAX_DYNAMIC_RANGE = 1e10


class Whitening(NamedTuple):
    """Precomputed factors of an SPD noise matrix N = L L^T (R or Q), for the degenerate regime.

    Shared by the modes: L, L_inv, L_inv_T of shape (d, d), log_det and floor floats. One per mode:
    shapes (r, d, d), log_det (r,) and floor (r, 1) (so that it broadcasts over the eigenvalues).
    """

    L: np.ndarray  # Cholesky factor of N
    L_inv: np.ndarray  # L^-1 (a constant triangular factor, inverted once)
    log_det: float | np.ndarray  # log det N
    floor: float | np.ndarray  # lower bound on the eigenvalues of L^-1 M L^-T (M >= the floor matrix)
    L_inv_T: np.ndarray  # (L^-1)^T, for the whitening L^-1 M L^-T


def _transposed(A: np.ndarray) -> np.ndarray:
    """The transpose of a matrix or of every matrix of a stack (a view)."""
    return A.T if A.ndim == 2 else A.transpose(0, 2, 1)


def whitening(N: np.ndarray, floor_matrix: np.ndarray) -> Whitening:
    """:class:`Whitening` of the SPD matrix N, with the eigenvalue floor implied by ``M >= floor_matrix``.

    Parameters
    ----------
    N : ndarray, shape (d, d) or (r, d, d)
        SPD noise covariance (R or Q), shared or per mode.
    floor_matrix : ndarray, shape (d, d) or (r, d, d)
        A lower bound of the matrices that will be whitened: Q for Pp (``Pp = F P0 F^T + Q >= Q``),
        H Q H^T for H Pp H^T (for H = I: Q).

    Returns
    -------
    Whitening
    """
    L = np.linalg.cholesky(N)
    d = N.shape[-1]
    L_inv = np.linalg.solve(L, np.eye(d))
    L_inv_T = _transposed(L_inv)
    if N.ndim == 2 and floor_matrix.ndim == 2:
        floor = float(np.linalg.eigvalsh(L_inv @ floor_matrix @ L_inv_T).min())
        log_det = 2.0 * float(np.log(np.diag(L)).sum())
    else:
        if L.ndim == 2:  # shared R or Q against per-mode floor matrices: one factor per mode
            r = floor_matrix.shape[0]
            L, L_inv = np.repeat(L[None], r, axis=0), np.repeat(L_inv[None], r, axis=0)
            L_inv_T = _transposed(L_inv)
        floor = np.linalg.eigvalsh(L_inv @ floor_matrix @ L_inv_T).min(axis=1)[:, None]
        log_det = 2.0 * np.log(np.diagonal(L, axis1=1, axis2=2)).sum(axis=1)
        log_det.setflags(write=False)
        floor.setflags(write=False)
    for array in (L, L_inv):
        array.setflags(write=False)
    return Whitening(L, L_inv, log_det, floor, L_inv_T)


def matvec(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Batched matrix-vector product ``A[j] @ v[j]``: (r, a, b), (r, b) -> (r, a)."""
    return (A @ v[:, :, None])[:, :, 0]


def _whitened_eig(P: np.ndarray, white: Whitening):
    """Eigen-decomposition of the whitened stack ``L^-1 P L^-T = V diag(lam) V^T``.

    The eigenvalues are clipped to ``white.floor``, a bound that holds exactly for Pp (Pp >= Q) and
    is only violated by rounding. Returns ``lam`` (r, d), ``V`` and ``B = L V`` (r, d, d), so that
    ``P = B diag(lam) B^T`` and ``N = B B^T``.
    """
    M = white.L_inv @ P @ white.L_inv_T
    lam, V = np.linalg.eigh(0.5 * (M + M.transpose(0, 2, 1)))
    return np.maximum(lam, white.floor), V, white.L @ V


def _whiten_vectors(v: np.ndarray, white: Whitening) -> np.ndarray:
    """``L^-1 v[j]`` for every mode j: (r, d) -> (r, d)."""
    if white.L_inv.ndim == 2:
        return v @ white.L_inv_T
    return matvec(white.L_inv, v)


def update_whitened(xp: np.ndarray, Pp: np.ndarray, z: np.ndarray, white: Whitening):
    """The IMM's mode-matched update (3.5)-(3.6) for H = I, evaluated in R-whitened eigen-coordinates.

    With ``R = L L^T`` and ``L^-1 Pp L^-T = V diag(lam) V^T``: ``S = B diag(1 + lam) B^T``,
    ``K = B diag(g) B^-1`` with ``g = lam / (1 + lam)``, and ``K R = B diag(g) B^T`` (``R = N``,
    ``B^-1 N = B^T``). Every factor is bounded (``0 <= g < 1``), so this stays
    finite and positive definite whatever the dynamic range of Pp. Used only in the degenerate
    regime (module notes); in normal operation it agrees with
    :func:`smcimm.control.imm`'s covariance-form update to rounding.

    Parameters
    ----------
    xp : ndarray, shape (r, n)
        Predicted estimates.
    Pp : ndarray, shape (r, n, n)
        Predicted covariances.
    z : ndarray, shape (n,)
        Measurement (H = I, m = n).
    white : Whitening
        Of R (``IMMConfig.R_whitening``), shared or per mode.

    Returns
    -------
    x : ndarray, shape (r, n)
    P : ndarray, shape (r, n, n)
        ``K R``, symmetric positive definite up to rounding.
    log_lik : ndarray, shape (r,)
        log of (3.5)-(3.6).
    """
    lam, V, B = _whitened_eig(Pp, white)
    c = matvec(V.transpose(0, 2, 1), _whiten_vectors(z - xp, white))  # c = V^T L^-1 nu
    g = lam / (1.0 + lam)  # eigenvalues of the whitened gain
    x = xp + matvec(B, g * c)  # xp + K nu
    P = (B * g[:, None, :]) @ B.transpose(0, 2, 1)  # K R
    log_det = white.log_det + np.log1p(lam).sum(axis=1)  # log det S = log det R + sum log(1+lam)
    m = z.shape[0]
    log_2pi_m = LOG_2PI_3 if m == 3 else m * LOG_2PI
    log_lik = -0.5 * ((c * c / (1.0 + lam)).sum(axis=1) + log_det + log_2pi_m)  # (3.5)-(3.6)
    return x, P, log_lik


def update_whitened_general(
    xp: np.ndarray,
    Pp: np.ndarray,
    z: np.ndarray,
    H: np.ndarray,
    R_white: Whitening,
    Q_white: Whitening,
):
    """The IMM's mode-matched update (3.5)-(3.6) for any full-row-rank H, in whitened coordinates.

    ``Pp = A A^T`` with ``A = B diag(sqrt(lam))`` from the Q-whitened eigen-decomposition of Pp
    (eigenvalues clipped to the floor implied by ``Pp >= Q``); ``W = L_R^-1 H A = U diag(s) V^T``
    (SVD, m <= n singular values). Then, exactly:

    * ``S = H Pp H^T + R = L_R U diag(1 + s^2) U^T L_R^T``, so with ``c = U^T L_R^-1 nu``:
      ``nu^T S^-1 nu = sum c_i^2 / (1 + s_i^2)`` and ``log det S = log det R + sum log(1 + s_i^2)``;
    * ``K nu = Pp H^T S^-1 nu = A V_m diag(s / (1 + s^2)) c`` (V_m: the first m columns of V);
    * ``P = (Pp^-1 + H^T R^-1 H)^-1 = M diag(d) M^T`` with ``M = A V``, ``d_i = 1 / (1 + s_i^2)``
      for i < m and 1 for the n - m directions the measurement does not see.

    Parameters
    ----------
    xp : ndarray, shape (r, n)
    Pp : ndarray, shape (r, n, n)
    z : ndarray, shape (m,)
    H : ndarray, shape (m, n)
        Measurement matrix, full row rank.
    R_white : Whitening
        Of R (m x m), shared or per mode.
    Q_white : Whitening
        Of Q (n x n), shared or per mode (its floor: Pp >= Q).

    Returns
    -------
    x : ndarray, shape (r, n)
    P : ndarray, shape (r, n, n)
        Symmetric positive semi-definite by construction (the caller symmetrises).
    log_lik : ndarray, shape (r,)
    """
    lam, _, B = _whitened_eig(Pp, Q_white)
    A = B * np.sqrt(lam)[:, None, :]  # Pp = A A^T
    W = R_white.L_inv @ (H @ A)  # (r, m, n)
    U, s, Vh = np.linalg.svd(W, full_matrices=True)  # s: (r, m), descending
    m, n = H.shape
    c = matvec(U.transpose(0, 2, 1), _whiten_vectors(z - xp @ H.T, R_white))  # U^T L^-1 nu
    s2 = s * s
    M = A @ Vh.transpose(0, 2, 1)  # A V, (r, n, n)
    x = xp + matvec(M[:, :, :m], s / (1.0 + s2) * c)  # xp + K nu
    d = np.concatenate((1.0 / (1.0 + s2), np.ones((s.shape[0], n - m))), axis=1)
    P = (M * d[:, None, :]) @ M.transpose(0, 2, 1)
    log_det = R_white.log_det + np.log1p(s2).sum(axis=1)
    log_lik = -0.5 * ((c * c / (1.0 + s2)).sum(axis=1) + log_det + m * LOG_2PI)  # (3.5)-(3.6)
    return x, P, log_lik


def reimpose_noise_floor(Pp: np.ndarray, white: Whitening) -> np.ndarray:
    """Degenerate regime: rebuild Pp with ``Pp >= Q`` (exact in theory, lost to rounding), and
    with eigenvalues >= max / MAX_DYNAMIC_RANGE, beyond which a float64 matrix is not reliably
    positive definite. This only adds uncertainty (conservative), and only after gross outliers.
    ``Pp`` (r, n, n); ``white`` is the :class:`Whitening` of Q (``IMMConfig.Q_whitening``)."""
    lam, _, B = _whitened_eig(Pp, white)  # floor 1: L_Q^-1 Pp L_Q^-T >= I
    lam = np.maximum(lam, lam.max(axis=1, keepdims=True) / MAX_DYNAMIC_RANGE)
    return (B * lam[:, None, :]) @ B.transpose(0, 2, 1)
