"""Interacting multiple model (IMM) estimator of Section 3, one Kalman filter per mode.

Plain-numpy reference of the IMM cycle (3.1)-(3.10) of the paper, sized from the plant: n states
(1..8), m measurements z = H x + v through an m x n measurement matrix H of full row rank (1 <= m
<= n; the paper's EHA measures every state, H = I), r modes (1..8), one input. Everything is
vectorised over the r modes (stacks of shape (r, n, n) and batched LAPACK calls), because the
closed-loop experiment runs ~80,000 cycles: at these sizes the cost is the number of numpy
calls, not the flops, so the cycle is written with as few calls as stays readable.

Modelling / numerical choices
-----------------------------
* Transition matrix rows are the FROM mode: ``Pi[i, j] = P(mode j at k+1 | mode i at k)``.
* Noise: Q (n x n) and R (m x m) shared by the modes, or one per mode (stacks (r, n, n) and
  (r, m, m)) when the plant's fault modes change them.
* Likelihoods (3.5)-(3.6) are evaluated only as logarithms (``nu^T S^-1 nu`` from a linear solve,
  ``log det S`` from an LU factorisation, never ``exp`` or ``det``), and (3.7)-(3.8) are normalised
  with log-sum-exp. An innovation 1e6 standard deviations away gives ``logL ~ -5e11``: harmless
  in the log domain, but ``exp`` underflows to 0 for every mode (0/0 = NaN in (3.7)).
* ``mu_floor``: after the update every probability is raised to at least ``mu_floor`` and the vector
  renormalised. Without it a mode that has been absent for long underflows to exactly 0 and, with
  a sparse transition matrix, can never come back (``log 0 = -inf`` in (3.7)).
* Covariance update, H = I: ``P = K R`` followed by ``(P + P^T)/2``. For H = I this is ``(I - K) Pp``
  (``Pp S^-1 R = Pp S^-1 (S - Pp)``) and ``(Pp^-1 + R^-1)^-1``; unlike ``(I - K) Pp`` it has no
  cancellation when ``K -> I`` (``Pp >> R``), and it costs half the Joseph form's flops in the
  generated C (docs/implementation.md, "covariance update"). The H = I path is kept as its own
  branch, operation for operation, so that the EHA's results do not depend on the generalisation.
* Covariance update, any other H: the Joseph form ``(I - K H) Pp (I - K H)^T + K R K^T``, then
  ``(P + P^T)/2``. ``K R`` has no analogue when H is not square; of the textbook forms, Joseph's is
  positive semi-definite whatever the rounding in K, where ``(I - K H) Pp`` is not.
* A measurement with any non-finite component, or any component with ``|z_i| > z_limit`` (the
  measurement validity bound, default 1e6, see :mod:`smcimm.control.smc`), is skipped entirely:
  prediction only, the mode probabilities follow the Markov chain prediction ``cbar = Pi^T mu``
  (then the floor). The bound keeps a finite sensor glitch (``z ~ 1e300``) from overflowing the
  covariances: an update with it would leave NaN estimates for good (or raise LinAlgError in eigh).
* Degenerate regime: after gross outliers (``z ~ 1e8``) the mixing spread (3.4) can make ``Pp``
  1e20 times ``R``; float64 then keeps no correct digit in the directions ``R`` constrains (``S``
  singular or indefinite, ``Pp`` not PSD). Above ``max Pp / lambda_min(R, Q) = 1e10`` (or if
  LAPACK reports a singular S) the same equations are evaluated in whitened eigen-coordinates,
  where everything is well defined (:mod:`smcimm.control.imm_degenerate`: an eigen-form for H = I,
  an SVD form for any H). The default scenario peaks at 3e5.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from smcimm.control.imm_degenerate import (
    LOG_2PI,
    LOG_2PI_3,
    MAX_DYNAMIC_RANGE,
    Whitening,
    matvec,
    reimpose_noise_floor,
    update_whitened,
    update_whitened_general,
    whitening,
)
from smcimm.control.smc import (
    DEFAULT_Z_LIMIT,
    MAX_STATES,
    frozen_array,  # shared shape/finiteness validation
    measurement_valid,
    z_limit_value,
)

__all__ = [
    "MAX_MODES",
    "IMMConfig",
    "IMMState",
    "imm_combine",
    "imm_cycle",
    "imm_init",
    "mode_matched_filters",
]

#: Largest number of modes r accepted: 1 to 8 (the nominal mode and up to 7 fault modes).
MAX_MODES = 8


def _spd(value, name: str, shape: tuple[int, int]) -> np.ndarray:
    """A symmetric positive definite matrix of ``shape`` (returned exactly symmetrised) or ValueError."""
    M = np.array(frozen_array(value, name, shape))
    if not np.allclose(M, M.T, rtol=1e-12, atol=1e-300):
        raise ValueError(f"{name}: must be symmetric")
    M = 0.5 * (M + M.T)
    try:
        np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name}: must be positive definite") from None
    M.setflags(write=False)
    return M


def _noise(value, name: str, d: int, r: int) -> np.ndarray:
    """A noise covariance shared by the modes, (d, d), or one per mode, (r, d, d); each SPD."""
    if np.ndim(value) == 3:
        stack = frozen_array(value, name, (r, d, d))
        M = np.stack([_spd(M_j, f"{name}[{j}]", (d, d)) for j, M_j in enumerate(stack)])
        M.setflags(write=False)
        return M
    if np.ndim(value) != 2:
        raise ValueError(f"{name}: expected shape ({d}, {d}) or ({r}, {d}, {d}), got {np.shape(value)}")
    return _spd(value, name, (d, d))


def _measurement_matrix(value, n: int) -> np.ndarray:
    """H (m, n), 1 <= m <= n, finite and of full row rank; ``None`` is the identity (every state)."""
    if value is None:
        H = np.eye(n)
        H.setflags(write=False)
        return H
    shape = np.shape(value)
    if len(shape) != 2 or not (1 <= shape[0] <= n) or shape[1] != n:
        raise ValueError(f"H: expected shape (m, {n}) with 1 <= m <= {n}, got {shape}")
    H = frozen_array(value, "H", shape)
    if np.linalg.matrix_rank(H) < shape[0]:
        raise ValueError(f"H: must have full row rank {shape[0]} (no measurement a combination of others)")
    return H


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
    F : ndarray, shape (r, n, n)
        Mode system matrices F_1..F_r (discrete, sample time T); 1 <= n <= 8, 1 <= r <= 8.
    G : ndarray, shape (r, n)
        Mode input matrices [state units per input unit].
    Q : ndarray, shape (n, n) or (r, n, n)
        Process noise covariance of the filters, shared or one per mode, symmetric positive definite.
    R : ndarray, shape (m, m) or (r, m, m)
        Measurement noise covariance of ``z = H x + v``, shared or one per mode, symmetric positive
        definite [measurement units squared].
    transition : ndarray, shape (r, r)
        Markov matrix, ``transition[i, j] = P(mode j at k+1 | mode i at k)``; rows sum to 1,
        every column has a positive entry.
    mu_floor : float, default 1e-6
        Lower bound applied to the mode probabilities after each cycle, ``0 <= mu_floor < 1/r``.
        0 disables it (then a mode can die out for good; see the module notes).
    z_limit : float, default 1e6
        Measurement validity bound: a cycle whose ``z`` has a component with ``|z_i| > z_limit``
        is prediction-only (as for a non-finite one); ``0 < z_limit <= MAX_Z_LIMIT`` (1e10).
    H : ndarray, shape (m, n), optional
        Measurement matrix, full row rank, 1 <= m <= n. Default (None): the identity, every state
        measured (the paper's EHA). An H exactly equal to the identity takes the same path.

    Attributes
    ----------
    F_T : ndarray, shape (r, n, n)
        F_j^T, for the prediction ``F P F^T``.
    H_T : ndarray, shape (n, m)
        H^T.
    full_state : bool
        H is the identity: the update runs the H = I form (module notes).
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
    H: np.ndarray | None = None
    F_T: np.ndarray = field(init=False, repr=False)  # F_j^T stack, for F P F^T
    H_T: np.ndarray = field(init=False, repr=False)  # H^T, for z - H x and H P H^T
    full_state: bool = field(init=False, repr=False)  # H = I: the update's H = I form
    transition_T: np.ndarray = field(init=False, repr=False)  # Pi^T, rows = TO mode j
    dense: bool = field(init=False, repr=False)  # all p_ij > 0, so cbar > 0 always
    R_whitening: Whitening = field(init=False, repr=False)  # for the degenerate-regime update
    Q_whitening: Whitening = field(init=False, repr=False)  # for the degenerate-regime prediction
    degenerate_limit: float = field(init=False, repr=False)  # max(Pp) that switches regime

    def __post_init__(self) -> None:
        F = np.asarray(self.F)
        if F.ndim != 3 or not (1 <= F.shape[0] <= MAX_MODES) or not (1 <= F.shape[1] <= MAX_STATES):
            raise ValueError(
                f"F: expected shape (r, n, n) with 1 <= r <= {MAX_MODES}, 1 <= n <= {MAX_STATES}, "
                f"got {F.shape}"
            )
        r, n = F.shape[0], F.shape[1]
        H = _measurement_matrix(self.H, n)
        m = H.shape[0]
        values = {
            "F": frozen_array(F, "F", (r, n, n)),
            "G": frozen_array(self.G, "G", (r, n)),
            "Q": _noise(self.Q, "Q", n, r),
            "R": _noise(self.R, "R", m, r),
            "transition": _transition(self.transition, r),
            "H": H,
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
        H_T = np.ascontiguousarray(H.T)
        for array in (F_T, Pi_T, H_T):
            array.setflags(write=False)
        full_state = m == n and bool(np.array_equal(H, np.eye(n)))
        Q, R = values["Q"], values["R"]
        # The floor of H Pp H^T implied by Pp >= Q (for H = I: Q itself, as the H = I form uses).
        measured_Q = Q if full_state else H @ Q @ H_T
        smallest_noise = min(np.linalg.eigvalsh(values[name]).min() for name in ("R", "Q"))
        values.update(
            F_T=F_T,
            H_T=H_T,
            full_state=full_state,
            transition_T=Pi_T,
            dense=bool(np.all(values["transition"] > 0.0)),
            R_whitening=whitening(R, measured_Q),
            Q_whitening=whitening(Q, Q),
            degenerate_limit=MAX_DYNAMIC_RANGE * float(smallest_noise),
        )
        for name, value in values.items():
            object.__setattr__(self, name, value)

    @property
    def n_modes(self) -> int:
        """Number of modes r."""
        return self.F.shape[0]

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return self.F.shape[1]

    @property
    def n_measurements(self) -> int:
        """Number of measurements m (rows of H)."""
        return self.H.shape[0]


@dataclass
class IMMState:
    """Mode-conditioned estimates of the IMM after a cycle (time k|k).

    Attributes
    ----------
    mode_probabilities : ndarray, shape (r,)
        mu_{j,k} of (3.7), >= 0, summing to 1.
    estimates : ndarray, shape (r, n)
        x_{j,k|k} [state units; for the EHA m, m/s, m/s^2].
    covariances : ndarray, shape (r, n, n)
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
    x0 : array_like, shape (n,) or (r, n)
        Initial estimate (shared by the modes, or one per mode) [state units].
    P0 : array_like, shape (n, n) or (r, n, n)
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
    r, n = config.n_modes, config.n_states
    x = _per_mode(x0, "x0", (n,), r)
    P = np.stack([_spd(P_j, "P0", (n, n)) for P_j in _per_mode(P0, "P0", (n, n), r)])
    mu = np.array(frozen_array(mu0, "mu0", (r,)))
    if np.any(mu < 0.0) or not math.isclose(mu.sum(), 1.0, abs_tol=1e-9):
        raise ValueError("mu0: mode probabilities must be >= 0 and sum to 1")
    return IMMState(mode_probabilities=mu / mu.sum(), estimates=x, covariances=P)


def _mix(mu: np.ndarray, x: np.ndarray, P: np.ndarray, config: IMMConfig):
    """Interaction step (3.1)-(3.4): predicted mode probabilities and mixed initial conditions.

    Returns ``cbar`` (r,) of (3.2), ``x0`` (r, n) of (3.3) and ``P0`` (r, n, n) of (3.4), index j.
    """
    r, n = x.shape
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
    P0 = (weights @ P.reshape(r, n * n)).reshape(r, n, n) + spread  # (3.4)
    return cbar, x0, P0


def _update(xp: np.ndarray, Pp: np.ndarray, z: np.ndarray, config: IMMConfig):
    """Mode-matched KF update with H = I and the log-likelihood (3.5)-(3.6), batched over j.

    Returns the updated estimates (r, n), covariances ``K R`` (r, n, n) and logL (r,).
    """
    n = xp.shape[1]
    nu = z - xp  # innovation
    S = Pp + config.R  # innovation covariance (H = I), SPD
    try:
        # One LU solve gives both K^T = S^-1 Pp (Pp symmetric) and S^-1 nu: no explicit inverse.
        X = np.linalg.solve(S, np.concatenate((Pp, nu[:, :, None]), axis=2))
    except np.linalg.LinAlgError:  # numerically singular S
        return update_whitened(xp, Pp, z, config.R_whitening)
    K_T = X[:, :, :n]
    K = K_T.transpose(0, 2, 1)
    x = xp + matvec(K, nu)
    P = K @ config.R  # = (I - K) Pp for H = I
    # log det S from a (batched) LU factorisation, measured cheaper here than a Cholesky factor
    # plus three reductions; never det() itself. The sign is +1: below the dynamic-range limit
    # (checked by the caller) rounding cannot move an eigenvalue of S = Pp + R below zero.
    log_det = np.linalg.slogdet(S)[1]
    mahalanobis = (nu * X[:, :, n]).sum(axis=1)  # nu^T S^-1 nu >= 0
    log_2pi_m = LOG_2PI_3 if n == 3 else n * LOG_2PI  # the m log(2 pi) of the Gaussian, m = n
    log_lik = -0.5 * (mahalanobis + log_det + log_2pi_m)  # (3.5)-(3.6)
    return x, P, log_lik


def _update_general(xp: np.ndarray, Pp: np.ndarray, z: np.ndarray, config: IMMConfig):
    """Mode-matched KF update with any full-row-rank H and the log-likelihood (3.5)-(3.6), batched.

    ``nu = z - H xp``, ``S = H Pp H^T + R``, ``K = Pp H^T S^-1``, ``x = xp + K nu``, P in Joseph form
    (module notes). Returns the updated estimates (r, n), covariances (r, n, n) and logL (r,).
    """
    H, H_T = config.H, config.H_T
    m, n = H.shape
    nu = z - xp @ H_T  # innovation (r, m)
    HP = H @ Pp  # H Pp (r, m, n)
    S = HP @ H_T + config.R  # innovation covariance (r, m, m), SPD
    try:
        # One LU solve gives K^T = S^-1 H Pp (Pp symmetric) and S^-1 nu.
        X = np.linalg.solve(S, np.concatenate((HP, nu[:, :, None]), axis=2))
    except np.linalg.LinAlgError:  # numerically singular S
        return update_whitened_general(xp, Pp, z, H, config.R_whitening, config.Q_whitening)
    sign, log_det = np.linalg.slogdet(S)
    if np.any(sign <= 0.0):  # rounding made S indefinite: only the whitened form is meaningful
        return update_whitened_general(xp, Pp, z, H, config.R_whitening, config.Q_whitening)
    K = X[:, :, :n].transpose(0, 2, 1)  # (r, n, m)
    x = xp + matvec(K, nu)
    A = np.eye(n) - K @ H  # I - K H
    P = A @ Pp @ A.transpose(0, 2, 1) + K @ config.R @ K.transpose(0, 2, 1)  # Joseph form
    mahalanobis = (nu * X[:, :, n]).sum(axis=1)  # nu^T S^-1 nu >= 0
    log_lik = -0.5 * (mahalanobis + log_det + m * LOG_2PI)  # (3.5)-(3.6)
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


def measurement_array(z, config: IMMConfig) -> np.ndarray:
    """``z`` as a float array of shape (m,) or ValueError (a wrong size would broadcast silently)."""
    z = np.asarray(z, dtype=float)
    if z.shape != (config.H.shape[0],):
        raise ValueError(f"z: expected shape ({config.H.shape[0]},), got {z.shape}")
    return z


def mode_matched_filters(x0: np.ndarray, P0: np.ndarray, u_prev: float, z: np.ndarray, config: IMMConfig):
    """Predict and update the r mode-matched Kalman filters from their mixed initial conditions.

    The filter part of the IMM cycle, shared with the single Kalman filter of
    :mod:`smcimm.control.kalman` (r = 1).

    Parameters
    ----------
    x0 : ndarray, shape (r, n)
        Mixed estimates x_{0j} of (3.3).
    P0 : ndarray, shape (r, n, n)
        Mixed covariances P_{0j} of (3.4).
    u_prev : float
        u_{k-1}, finite (checked by the caller).
    z : ndarray, shape (m,)
        z_k (shape checked by the caller).
    config : IMMConfig

    Returns
    -------
    x : ndarray, shape (r, n)
        x_{j,k|k} (the prediction if the measurement is skipped).
    P : ndarray, shape (r, n, n)
        P_{j,k|k}, exactly symmetric.
    log_lik : list of float or None
        log Lambda_j of (3.5)-(3.6); None if the measurement is skipped.
    skipped : bool
        ``z`` had a non-finite or out-of-bound component.
    """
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
        if config.full_state:
            if degenerate:
                x, P, log_lik = update_whitened(xp, Pp, z, config.R_whitening)
            else:
                x, P, log_lik = _update(xp, Pp, z, config)
        elif degenerate:
            x, P, log_lik = update_whitened_general(
                xp, Pp, z, config.H, config.R_whitening, config.Q_whitening
            )
        else:
            x, P, log_lik = _update_general(xp, Pp, z, config)
        log_lik = log_lik.tolist()
    P = 0.5 * (P + P.transpose(0, 2, 1))
    return x, P, log_lik, skipped


def imm_cycle(state: IMMState, u_prev: float, z, config: IMMConfig) -> tuple[IMMState, bool]:
    """One IMM cycle (3.1)-(3.8): mixing, mode-matched KF predict/update, probability update.

    Called at step k >= 1 with u_{k-1} and z_k (closed-loop ordering, :mod:`smcimm.sim.simulate`).

    Parameters
    ----------
    state : IMMState
        Mode-conditioned estimates at k-1|k-1 (not modified).
    u_prev : float
        u_{k-1} [input units, rad/s for the EHA], finite.
    z : array_like, shape (m,)
        Measurement z_k = H x_k + v_k [measurement units]; any non-finite component, or one with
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
        If ``u_prev`` is not finite (it would silently turn every estimate into NaN), or ``z`` is not
        of shape (m,).
    """
    u_prev = float(u_prev)
    if not math.isfinite(u_prev):
        raise ValueError(f"u_prev: must be finite, got {u_prev!r}")
    z = measurement_array(z, config)
    cbar, x0, P0 = _mix(state.mode_probabilities, state.estimates, state.covariances, config)
    x, P, log_lik, skipped = mode_matched_filters(x0, P0, u_prev, z, config)
    mu = _mode_probabilities(cbar.tolist(), log_lik, config.mu_floor)
    return IMMState(mode_probabilities=mu, estimates=x, covariances=P), skipped


def imm_combine(state: IMMState) -> tuple[np.ndarray, np.ndarray]:
    """Combined estimate (3.9) and covariance (3.10) (outputs only, not part of the recursion).

    Parameters
    ----------
    state : IMMState

    Returns
    -------
    x_hat : ndarray, shape (n,)
        sum_j mu_j x_j [state units].
    P_hat : ndarray, shape (n, n)
        sum_j mu_j (P_j + (x_j - x_hat)(x_j - x_hat)^T), symmetric.
    """
    mu, x, P = state.mode_probabilities, state.estimates, state.covariances
    n = x.shape[1]
    x_hat = mu @ x  # (3.9)
    d = x - x_hat
    P_hat = (mu @ P.reshape(-1, n * n)).reshape(n, n) + (d.T * mu) @ d  # (3.10)
    return x_hat, 0.5 * (P_hat + P_hat.T)
