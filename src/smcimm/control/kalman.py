"""Kalman filter of the nominal mode: the standard SMC's state estimate under partial measurement.

The SMC law (2.5)-(2.10) acts on the n states. With every state measured (H = I, the paper's EHA)
it acts on the held measurement, as in the paper. With partial measurement (any other m x n H) the
standard SMC baseline acts on the estimate of a Kalman filter of the nominal mode (mode 0: F_1,
G_1, its Q and R), the filter a designer of the baseline would run without knowledge of the faults;
the SMC-IMM acts on the IMM's combined estimate (3.9). The filter is exactly one mode-matched
filter of the IMM (:func:`smcimm.control.imm.mode_matched_filters`, r = 1), so it shares the IMM's
numerical safeguards: the same held-measurement rule (a ``z`` with any non-finite component, or one
with ``|z_i| > z_limit``, gives a prediction-only step), the Joseph-form covariance update, and the
whitened update in the degenerate regime.

How the closed-loop simulation uses it (ordering of :mod:`smcimm.sim.simulate`), for the SMC
baseline only::

    kf = KalmanConfig.nominal_mode(imm_config)          # or KalmanConfig(F_1, G_1, Q, R, H, z_limit)
    if kf.passthrough:                                  # H = I: no filter, exactly as before
        y[k] = hold_measurement(z[k], y_hold);  y_hold = y[k]
    else:
        k = 0:   state = kalman_init(kf, x0_est, P0);  y[0] = state.estimate
        k >= 1:  state, skipped[k] = kalman_step(state, u[k-1], z[k], kf);  y[k] = state.estimate
    u[k] = smc_control(y[k], xd[k], xd[k+1], F_1, G_1, smc_config)

and metrics.json records ``kf.estimator`` for the SMC ("held_measurement" or
"kalman_nominal_mode"), so that a reader knows which state the baseline acted on. With partial
measurement ``SMCConfig.v_max`` must bound this filter's estimation error, not the sensor noise
(:mod:`smcimm.control.smc`, module notes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from smcimm.control.imm import IMMConfig, imm_init, measurement_array, mode_matched_filters
from smcimm.control.smc import DEFAULT_Z_LIMIT

__all__ = ["KalmanConfig", "KalmanState", "kalman_init", "kalman_step"]


@dataclass(frozen=True, eq=False)
class KalmanConfig:
    """Model and noise of the nominal mode's Kalman filter; validated once, at construction.

    Parameters
    ----------
    F : array_like, shape (n, n)
        System matrix of the nominal mode (discrete, sample time T); 1 <= n <= 8.
    G : array_like, shape (n,)
        Input matrix of the nominal mode [state units per input unit].
    Q : array_like, shape (n, n)
        Process noise covariance, symmetric positive definite.
    R : array_like, shape (m, m)
        Measurement noise covariance of ``z = H x + v``, symmetric positive definite.
    H : array_like, shape (m, n), optional
        Measurement matrix, full row rank, 1 <= m <= n; default (None) the identity.
    z_limit : float, default :data:`smcimm.control.smc.DEFAULT_Z_LIMIT`
        Measurement validity bound, as for the IMM.

    Attributes
    ----------
    filter : IMMConfig
        The same model as a one-mode IMM (transition [[1]], no floor): the filter's arithmetic.
    passthrough : bool
        H is the identity: the SMC acts on the held measurement and this filter is not run.
    estimator : str
        What the standard SMC acts on, for metrics.json: ``"held_measurement"`` (H = I) or
        ``"kalman_nominal_mode"``.

    Raises
    ------
    ValueError
        With a one-line message on a wrong shape, a non-finite entry, a non-SPD Q or R, an H not of
        full row rank or an invalid ``z_limit``.
    """

    F: np.ndarray
    G: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    H: np.ndarray | None = None
    z_limit: float = DEFAULT_Z_LIMIT
    filter: IMMConfig = field(init=False, repr=False)

    def __post_init__(self) -> None:
        F = np.asarray(self.F, dtype=float) if np.ndim(self.F) == 2 else None
        if F is None:
            raise ValueError(f"F: expected shape (n, n), got {np.shape(self.F)}")
        G = np.asarray(self.G, dtype=float) if np.ndim(self.G) == 1 else None
        if G is None:
            raise ValueError(f"G: expected shape ({F.shape[0]},), got {np.shape(self.G)}")
        for name in ("Q", "R"):
            if np.ndim(getattr(self, name)) != 2:
                raise ValueError(f"{name}: expected a matrix, got shape {np.shape(getattr(self, name))}")
        imm = IMMConfig(F[None], G[None], self.Q, self.R, np.ones((1, 1)), 0.0, self.z_limit, self.H)
        for name in ("F", "G"):
            object.__setattr__(self, name, getattr(imm, name)[0])
        for name in ("Q", "R", "H", "z_limit"):
            object.__setattr__(self, name, getattr(imm, name))
        object.__setattr__(self, "filter", imm)

    @classmethod
    def nominal_mode(cls, imm: IMMConfig) -> KalmanConfig:
        """The filter of the IMM's mode 0: its F, G, Q and R (mode 0's where given per mode), H, z_limit."""
        Q = imm.Q[0] if imm.Q.ndim == 3 else imm.Q
        R = imm.R[0] if imm.R.ndim == 3 else imm.R
        return cls(imm.F[0], imm.G[0], Q, R, imm.H, imm.z_limit)

    @property
    def passthrough(self) -> bool:
        """H = I: no filter, the SMC acts on the held measurement (module notes)."""
        return self.filter.full_state

    @property
    def estimator(self) -> str:
        """What the standard SMC acts on, as recorded in metrics.json."""
        return "held_measurement" if self.passthrough else "kalman_nominal_mode"

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return self.filter.n_states

    @property
    def n_measurements(self) -> int:
        """Number of measurements m."""
        return self.filter.n_measurements


@dataclass(frozen=True, eq=False)
class KalmanState:
    """Estimate of the nominal mode's Kalman filter at k|k.

    Attributes
    ----------
    estimate : ndarray, shape (n,)
        x_{k|k} [state units].
    covariance : ndarray, shape (n, n)
        P_{k|k}, symmetric positive definite.
    """

    estimate: np.ndarray
    covariance: np.ndarray


def kalman_init(config: KalmanConfig, x0, P0) -> KalmanState:
    """Initial filter state (x0, P0), used as the estimate at step 0.

    Parameters
    ----------
    config : KalmanConfig
    x0 : array_like, shape (n,)
        Initial estimate [state units].
    P0 : array_like, shape (n, n)
        Initial covariance, symmetric positive definite.

    Returns
    -------
    KalmanState

    Raises
    ------
    ValueError
        On a wrong shape, a non-finite entry or a P0 that is not SPD.
    """
    n = config.n_states
    if np.shape(x0) != (n,) or np.shape(P0) != (n, n):
        raise ValueError(
            f"x0, P0: expected shapes ({n},) and ({n}, {n}), got {np.shape(x0)} and {np.shape(P0)}"
        )
    state = imm_init(config.filter, x0, P0, [1.0])
    return KalmanState(state.estimates[0], state.covariances[0])


def kalman_step(state: KalmanState, u_prev: float, z, config: KalmanConfig) -> tuple[KalmanState, bool]:
    """One predict/update step of the nominal mode's Kalman filter, at step k >= 1 with u_{k-1}, z_k.

    Predict ``xp = F x + G u_prev``, ``Pp = F P F^T + Q``; update with ``nu = z - H xp``,
    ``S = H Pp H^T + R``, ``K = Pp H^T S^-1`` (the IMM's mode-matched filter (3.5)-(3.6) for one mode;
    its covariance forms and degenerate regime, :mod:`smcimm.control.imm`).

    Parameters
    ----------
    state : KalmanState
        Estimate at k-1|k-1 (not modified).
    u_prev : float
        u_{k-1} [input units], finite.
    z : array_like, shape (m,)
        Measurement z_k; any non-finite component, or one with ``|z_i| > z_limit``, makes the step
        prediction-only (the IMM's rule, so the estimate is held only in the sense that no
        measurement enters it).
    config : KalmanConfig

    Returns
    -------
    new_state : KalmanState
        Estimate at k|k.
    measurement_skipped : bool
        True if ``z`` was not used.

    Raises
    ------
    ValueError
        If ``u_prev`` is not finite or ``z`` is not of shape (m,).
    """
    u_prev = float(u_prev)
    if not math.isfinite(u_prev):
        raise ValueError(f"u_prev: must be finite, got {u_prev!r}")
    z = measurement_array(z, config.filter)
    x, P, _, skipped = mode_matched_filters(
        state.estimate[None], state.covariance[None], u_prev, z, config.filter
    )
    return KalmanState(x[0], P[0]), skipped
