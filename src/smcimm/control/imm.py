"""Interacting multiple model (IMM) estimator of Section 3, one Kalman filter per mode, H = I.

Plain-numpy reference of the IMM cycle (3.1)-(3.10) of the paper. Everything is
vectorised over the r modes (stacks of shape (r, 3, 3) and batched LAPACK calls), because the
closed-loop experiment runs ~80,000 cycles: at these sizes the cost is the number of numpy
calls, not the flops, so the cycle is written with as few calls as stays readable.

Modelling / numerical choices
-----------------------------
* Transition matrix rows are the FROM mode: ``Pi[i, j] = P(mode j at k+1 | mode i at k)``.
* Likelihoods (3.5)-(3.6) are evaluated only as logarithms (``nu^T S^-1 nu`` from a linear solve,
  ``log det S`` from an LU factorisation, never ``exp`` or ``det``), and (3.7)-(3.8) are normalised
  with log-sum-exp. An innovation 1e6 standard deviations away gives ``logL ~ -5e11``: harmless
  in the log domain, but ``exp`` underflows to 0 for every mode (0/0 = NaN in (3.7)).
* ``mu_floor``: after the update every probability is raised to at least ``mu_floor`` and the vector
  renormalised. Without it a mode that has been absent for long underflows to exactly 0 and, with
  a sparse transition matrix, can never come back (``log 0 = -inf`` in (3.7)).
* Covariance update ``P = K R`` followed by ``(P + P^T)/2``. For H = I this is ``(I - K) Pp``
  (``Pp S^-1 R = Pp S^-1 (S - Pp)``) and ``(Pp^-1 + R^-1)^-1``; unlike ``(I - K) Pp`` it has no
  cancellation when ``K -> I`` (``Pp >> R``), and it costs half the Joseph form's flops in the
  generated C (docs/implementation.md, "covariance update").
* A measurement with any non-finite component, or any component with ``|z_i| > z_limit`` (the
  measurement validity bound, default 1e6, see :mod:`smcimm.control.smc`), is skipped entirely:
  prediction only, the mode probabilities follow the Markov chain prediction ``cbar = Pi^T mu``
  (then the floor). The bound keeps a finite sensor glitch (``z ~ 1e300``) from overflowing the
  covariances: an update with it would leave NaN estimates for good (or raise LinAlgError in eigh).
* Degenerate regime: after gross outliers (``z ~ 1e8``) the mixing spread (3.4) can make ``Pp``
  1e20 times ``R``; float64 then keeps no correct digit in the directions ``R`` constrains (``S``
  singular or indefinite, ``Pp`` not PSD). Above ``max Pp / lambda_min(R, Q) = 1e10`` (or if
  LAPACK reports a singular S) the same equations are evaluated in whitened eigen-coordinates,
  where everything is well defined (:func:`update_whitened`). The default scenario peaks at 3e5.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from smcimm.control.imm_degenerate import (
    LOG_2PI_3,
    MAX_DYNAMIC_RANGE,
    Whitening,
    matvec,
    reimpose_noise_floor,
    update_whitened,
    whitening,
)
from smcimm.control.smc import (
    DEFAULT_Z_LIMIT,
    frozen_array,  # shared shape/finiteness validation
    measurement_valid,
    z_limit_value,
)

__all__ = ["IMMConfig", "IMMState", "imm_combine", "imm_cycle", "imm_init"]


def _spd(value, name: str) -> np.ndarray:
    """A symmetric positive definite (3, 3) matrix (returned exactly symmetrised) or ValueError."""
    M = np.array(frozen_array(value, name, (3, 3)))
    if not np.allclose(M, M.T, rtol=1e-12, atol=1e-300):
        raise ValueError(f"{name}: must be symmetric")
    M = 0.5 * (M + M.T)
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name}: must be positive definite") from None
    M.setflags(write=False)
    return M


def _transition(value, r: int) -> np.ndarray:
    """Validate the Markov transition matrix Pi (r, r), rows = FROM mode."""
    Pi = frozen_array(value, "transition", (r, r))
    if np.any(Pi < 0.0):
        raise ValueError("transition: entries must be >= 0")
    if not np.allclose(Pi.sum(axis=1), 1.0, rtol=0.0, atol=1e-12):
        raise ValueError("transition: every row (from-mode) must sum to 1")
    # cbar_j = sum_i Pi[i, j] mu_i > 0 for every j as soon as all mu_i > 0 (the floor).
    if np.any(Pi.max(axis=0) <= 0.0):
        raise ValueError("transition: every mode must be reachable (each column needs an entry > 0)")
    return Pi


# eq=False: array fields make the generated __eq__/__hash__ ambiguous; compare configs by identity.
@dataclass(frozen=True, eq=False)
class IMMConfig:
    """Models and noise of the IMM (3.1)-(3.10); validated and preprocessed once, at construction.

    Parameters
    ----------
    F : ndarray, shape (r, 3, 3)
        Mode system matrices F_1..F_r (discrete, sample time T).
    G : ndarray, shape (r, 3)
        Mode input matrices [state units per rad/s].
    Q : ndarray, shape (3, 3)
        Process noise covariance of the filters, symmetric positive definite.
    R : ndarray, shape (3, 3)
        Measurement noise covariance (H = I), symmetric positive definite [m^2, ...].
    transition : ndarray, shape (r, r)
        Markov matrix, ``transition[i, j] = P(mode j at k+1 | mode i at k)``; rows sum to 1,
        every column has a positive entry.
    mu_floor : float, default 1e-6
        Lower bound applied to the mode probabilities after each cycle, ``0 <= mu_floor < 1/r``.
        0 disables it (then a mode can die out for good; see the module notes).
    z_limit : float, default 1e6
        Measurement validity bound: a cycle whose ``z`` has a component with ``|z_i| > z_limit``
        is prediction-only (as for a non-finite one); ``0 < z_limit <= MAX_Z_LIMIT`` (1e10).

    Attributes
    ----------
    F_T : ndarray, shape (r, 3, 3)
        F_j^T, for the prediction ``F P F^T``.
    transition_T : ndarray, shape (r, r)
        Pi^T, rows = TO mode j (the interaction step (3.1)-(3.2)).
    dense : bool
        Every p_ij > 0, so that cbar of (3.2) is > 0 whatever mu.
    R_whitening, Q_whitening : smcimm.control.imm_degenerate.Whitening
        Factors of R (the degenerate-regime update) and of Q (its prediction floor).
    degenerate_limit : float
        max(Pp) above which the cycle runs in the degenerate regime (module notes).

    Raises
    ------
    ValueError
        With a one-line message on any violated condition.
    """

    F: np.ndarray
    G: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    transition: np.ndarray
    mu_floor: float = 1e-6
    z_limit: float = DEFAULT_Z_LIMIT
    F_T: np.ndarray = field(init=False, repr=False)  # F_j^T stack, for F P F^T
    transition_T: np.ndarray = field(init=False, repr=False)  # Pi^T, rows = TO mode j
    dense: bool = field(init=False, repr=False)  # all p_ij > 0, so cbar > 0 always
    R_whitening: Whitening = field(init=False, repr=False)  # for the degenerate-regime update
    Q_whitening: Whitening = field(init=False, repr=False)  # for the degenerate-regime prediction
    degenerate_limit: float = field(init=False, repr=False)  # max(Pp) that switches regime

    def __post_init__(self) -> None:
        F = np.asarray(self.F)
        if F.ndim != 3 or F.shape[0] < 1:
            raise ValueError(f"F: expected shape (r, 3, 3) with r >= 1, got {F.shape}")
        r = F.shape[0]
        values = {
            "F": frozen_array(F, "F", (r, 3, 3)),
            "G": frozen_array(self.G, "G", (r, 3)),
            "Q": _spd(self.Q, "Q"),
            "R": _spd(self.R, "R"),
            "transition": _transition(self.transition, r),
        }
        try:
            floor = float(self.mu_floor)
        except (TypeError, ValueError):
            raise ValueError(f"mu_floor: expected a real number, got {self.mu_floor!r}") from None
        if not (0.0 <= floor < 1.0 / r):
            raise ValueError(f"mu_floor: must satisfy 0 <= mu_floor < 1/r = {1.0 / r:g}, got {floor!r}")
        values["mu_floor"] = floor
        values["z_limit"] = z_limit_value(self.z_limit)
        F_T = np.ascontiguousarray(values["F"].transpose(0, 2, 1))
        Pi_T = np.ascontiguousarray(values["transition"].T)
        for array in (F_T, Pi_T):
            array.setflags(write=False)
        smallest_noise = min(np.linalg.eigvalsh(values[name]).min() for name in ("R", "Q"))
        values.update(
            F_T=F_T,
            transition_T=Pi_T,
            dense=bool(np.all(values["transition"] > 0.0)),
            R_whitening=whitening(values["R"], values["Q"]),
            Q_whitening=whitening(values["Q"], values["Q"]),
            degenerate_limit=MAX_DYNAMIC_RANGE * float(smallest_noise),
        )
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def n_modes(self) -> int:
        """Number of modes r."""
        return self.F.shape[0]


@dataclass
class IMMState:
    """Mode-conditioned estimates of the IMM after a cycle (time k|k).

    Attributes
    ----------
    mode_probabilities : ndarray, shape (r,)
        mu_{j,k} of (3.7), >= 0, summing to 1.
    estimates : ndarray, shape (r, 3)
        x_{j,k|k} [m, m/s, m/s^2].
    covariances : ndarray, shape (r, 3, 3)
        P_{j,k|k}, symmetric positive definite.
    """

    mode_probabilities: np.ndarray
    estimates: np.ndarray
    covariances: np.ndarray


def _per_mode(value, name: str, shape: tuple[int, ...], r: int) -> np.ndarray:
    """``value`` of ``shape`` (shared by the modes, repeated) or ``(r, *shape)``: a new array."""
    array = frozen_array(value, name, np.shape(value)) if np.ndim(value) else None
    if array is not None and array.shape == shape:
        return np.repeat(array[None], r, axis=0)
    return np.array(frozen_array(value, name, (r, *shape)))


def imm_init(config: IMMConfig, x0, P0, mu0) -> IMMState:
    """Initial IMM state: every mode filter starts from (x0, P0), probabilities mu0.

    Parameters
    ----------
    config : IMMConfig
    x0 : array_like, shape (3,) or (r, 3)
        Initial estimate (shared by the modes, or one per mode) [m, m/s, m/s^2].
    P0 : array_like, shape (3, 3) or (r, 3, 3)
        Initial covariance (shared or per mode), symmetric positive definite.
    mu0 : array_like, shape (r,)
        Initial mode probabilities, >= 0, summing to 1 (renormalised exactly). The floor is not
        applied here: mu[0] = mu0 is what the controller uses at step 0 (closed-loop ordering,
        :mod:`smcimm.sim.simulate`).

    Returns
    -------
    IMMState

    Raises
    ------
    ValueError
        On a wrong shape, non-finite entry, non-SPD P0 or invalid mu0.
    """
    r = config.n_modes
    x = _per_mode(x0, "x0", (3,), r)
    P = np.stack([_spd(P_j, "P0") for P_j in _per_mode(P0, "P0", (3, 3), r)])
    mu = np.array(frozen_array(mu0, "mu0", (r,)))
    if np.any(mu < 0.0) or not math.isclose(mu.sum(), 1.0, abs_tol=1e-9):
        raise ValueError("mu0: mode probabilities must be >= 0 and sum to 1")
    return IMMState(mode_probabilities=mu / mu.sum(), estimates=x, covariances=P)


def _mix(mu: np.ndarray, x: np.ndarray, P: np.ndarray, config: IMMConfig):
    """Interaction step (3.1)-(3.4): predicted mode probabilities and mixed initial conditions.

    Returns ``cbar`` (r,) of (3.2), ``x0`` (r, 3) of (3.3) and ``P0`` (r, 3, 3) of (3.4), index j.
    """
    r = mu.shape[0]
    cbar = config.transition_T @ mu  # (3.2): cbar_j = sum_i p_ij mu_i
    if config.dense or cbar.min() > 0.0:
        weights = config.transition_T * mu / cbar[:, None]  # (3.1): weights[j, i] = mu_{i|j}
    else:
        # Only with mu_floor = 0: mode j has zero prior probability and (3.1) is 0/0. Its filter
        # mixes with the unconditional probabilities instead (its weight in (3.7) is 0 anyway).
        joint = config.transition_T * mu
        joint[cbar <= 0.0] = mu
        weights = joint / joint.sum(axis=1, keepdims=True)
    x0 = weights @ x  # (3.3)
    D = x - x0[:, None, :]  # D[j, i] = x_i - x0_j
    spread = (weights[:, :, None] * D).transpose(0, 2, 1) @ D  # sum_i mu_{i|j} D D^T
    P0 = (weights @ P.reshape(r, 9)).reshape(r, 3, 3) + spread  # (3.4)
    return cbar, x0, P0


def _update(xp: np.ndarray, Pp: np.ndarray, z: np.ndarray, config: IMMConfig):
    """Mode-matched KF update with H = I and the log-likelihood (3.5)-(3.6), batched over j.

    Returns the updated estimates (r, 3), covariances ``K R`` (r, 3, 3) and logL (r,).
    """
    nu = z - xp  # innovation
    S = Pp + config.R  # innovation covariance (H = I), SPD
    try:
        # One LU solve gives both K^T = S^-1 Pp (Pp symmetric) and S^-1 nu: no explicit inverse.
        X = np.linalg.solve(S, np.concatenate((Pp, nu[:, :, None]), axis=2))
    except np.linalg.LinAlgError:  # numerically singular S
        return update_whitened(xp, Pp, z, config)
    K_T = X[:, :, :3]
    K = K_T.transpose(0, 2, 1)
    x = xp + matvec(K, nu)
    P = K @ config.R  # = (I - K) Pp for H = I
    # log det S from a (batched) LU factorisation, measured cheaper here than a Cholesky factor
    # plus three reductions; never det() itself. The sign is +1: below the dynamic-range limit
    # (checked by the caller) rounding cannot move an eigenvalue of S = Pp + R below zero.
    log_det = np.linalg.slogdet(S)[1]
    mahalanobis = (nu * X[:, :, 3]).sum(axis=1)  # nu^T S^-1 nu >= 0
    log_lik = -0.5 * (mahalanobis + log_det + LOG_2PI_3)  # (3.5)-(3.6)
    return x, P, log_lik


def _mode_probabilities(cbar: list[float], log_lik: list[float] | None, mu_floor: float):
    """(3.7)-(3.8) in the log domain (log-sum-exp), then the floor; ``log_lik=None``: skip.

    Plain floats: for r ~ 3 entries Python arithmetic is cheaper than numpy calls.
    Returns an ndarray (r,) summing to 1 with every entry >= mu_floor / (1 + r mu_floor).
    """
    p = cbar  # skipped update: Markov prediction
    if log_lik is not None:
        a = [math.log(c) + ll if c > 0.0 else -math.inf for c, ll in zip(cbar, log_lik)]
        a_max = max(a)
        # a_max = -inf only if every likelihood underflowed even in the log domain (|nu| ~ 1e150):
        # no usable information, keep the Markov prediction rather than produce 0/0 = NaN.
        if math.isfinite(a_max):
            p = [math.exp(v - a_max) for v in a]  # the largest term is exactly 1
    # Spec: mu = p / sum p; mu_j = max(mu_j, floor); mu /= sum mu. The floor is applied here to
    # p against floor * sum(p), which is the same up to rounding and saves one pass.
    threshold = mu_floor * sum(p)
    floored = [v if v > threshold else threshold for v in p]
    return np.array(floored) / sum(floored)


def imm_cycle(state: IMMState, u_prev: float, z, config: IMMConfig) -> tuple[IMMState, bool]:
    """One IMM cycle (3.1)-(3.8): mixing, mode-matched KF predict/update, probability update.

    Called at step k >= 1 with u_{k-1} and z_k (closed-loop ordering, :mod:`smcimm.sim.simulate`).

    Parameters
    ----------
    state : IMMState
        Mode-conditioned estimates at k-1|k-1 (not modified).
    u_prev : float
        u_{k-1} [rad/s], finite.
    z : array_like, shape (3,)
        Measurement z_k = x_k + v_k (H = I) [m, m/s, m/s^2]; any non-finite component, or one with
        ``|z_i| > config.z_limit``, makes the cycle prediction-only.
    config : IMMConfig

    Returns
    -------
    new_state : IMMState
        Estimates at k|k; probabilities floored at ``mu_floor`` and renormalised.
    measurement_skipped : bool
        True if ``z`` had a non-finite or out-of-bound component (no measurement update, no
        likelihood).

    Raises
    ------
    ValueError
        If ``u_prev`` is not finite (it would silently turn every estimate into NaN).
    """
    u_prev = float(u_prev)
    if not math.isfinite(u_prev):
        raise ValueError(f"u_prev: must be finite, got {u_prev!r}")
    z = np.asarray(z, dtype=float)
    cbar, x0, P0 = _mix(state.mode_probabilities, state.estimates, state.covariances, config)
    xp = matvec(config.F, x0) + config.G * u_prev  # KF predict
    Pp = config.F @ P0 @ config.F_T + config.Q
    degenerate = Pp.max() > config.degenerate_limit  # see the module notes
    if degenerate:
        Pp = reimpose_noise_floor(Pp, config.Q_whitening)
    z_limit = config.z_limit
    skipped = not all(measurement_valid(z_i, z_limit) for z_i in z.tolist())
    if skipped:
        x, P, log_lik = xp, Pp, None  # prediction only
    else:
        if degenerate:
            x, P, log_lik = update_whitened(xp, Pp, z, config.R_whitening)
        else:
            x, P, log_lik = _update(xp, Pp, z, config)
        log_lik = log_lik.tolist()
    mu = _mode_probabilities(cbar.tolist(), log_lik, config.mu_floor)
    P = 0.5 * (P + P.transpose(0, 2, 1))
    return IMMState(mode_probabilities=mu, estimates=x, covariances=P), skipped


def imm_combine(state: IMMState) -> tuple[np.ndarray, np.ndarray]:
    """Combined estimate (3.9) and covariance (3.10) (outputs only, not part of the recursion).

    Parameters
    ----------
    state : IMMState

    Returns
    -------
    x_hat : ndarray, shape (3,)
        sum_j mu_j x_j [m, m/s, m/s^2].
    P_hat : ndarray, shape (3, 3)
        sum_j mu_j (P_j + (x_j - x_hat)(x_j - x_hat)^T), symmetric.
    """
    mu, x, P = state.mode_probabilities, state.estimates, state.covariances
    x_hat = mu @ x  # (3.9)
    d = x - x_hat
    P_hat = (mu @ P.reshape(-1, 9)).reshape(3, 3) + (d.T * mu) @ d  # (3.10)
    return x_hat, 0.5 * (P_hat + P_hat.T)
