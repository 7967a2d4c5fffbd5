"""The IMM reference sized from the plant: n states, m measurements through H, r modes.

Hypothesis draws plants (1 <= n <= 8, 1 <= m <= n, 1 <= r <= 8, F stable or not, H of full row rank,
SPD Q and R shared or per mode) and compares one cycle with a textbook IMM written here mode by mode
(explicit inverses, slogdet, the (I - K H) Pp covariance). For n = 3 and H = I the sized code must
compute exactly what the 3-state code computed: it is compared bit for bit with the frozen copy in
:mod:`tests.control.legacy_reference`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smcimm.control import IMMConfig, IMMState, imm_combine, imm_cycle, imm_init
from smcimm.control import imm as imm_module
from smcimm.control.imm import _update_general
from smcimm.control.imm_degenerate import update_whitened_general
from smcimm.io.matrices import load_matrices
from tests.control.legacy_reference import LegacyIMM, legacy_imm_combine, legacy_imm_cycle, legacy_mix

EPS = np.finfo(float).eps


def spd(rng, d: int, smallest: float = 1e-3, largest: float = 1.0) -> np.ndarray:
    """A random SPD d x d matrix with eigenvalues in [smallest, largest]."""
    V = np.linalg.qr(rng.standard_normal((d, d)))[0]
    lam = np.exp(rng.uniform(np.log(smallest), np.log(largest), d))
    M = (V * lam) @ V.T
    return 0.5 * (M + M.T)


def random_F(rng, n: int, stable: bool) -> np.ndarray:
    """A random n x n matrix with spectral radius 0.95 (stable) or 1.1 (unstable)."""
    A = rng.standard_normal((n, n))
    return A * ((0.95 if stable else 1.1) / max(np.abs(np.linalg.eigvals(A)).max(), 1e-12))


def random_H(rng, m: int, n: int) -> np.ndarray:
    """A random m x n matrix of full row rank (rows well apart from dependent)."""
    while True:
        H = rng.standard_normal((m, n))
        if np.linalg.svd(H, compute_uv=False).min() > 0.1:
            return H


@st.composite
def plants(draw, full_state: bool | None = None):
    """(config, state, u, z) of a random plant, with a measurement near the modes' predictions."""
    n = draw(st.integers(1, 8))
    m = n if full_state else draw(st.integers(1, n))
    r = draw(st.integers(1, 8))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    F = np.stack([random_F(rng, n, draw(st.booleans())) for _ in range(r)])
    G = rng.standard_normal((r, n))
    H = None if full_state else random_H(rng, m, n)
    per_mode_Q, per_mode_R = draw(st.booleans()), draw(st.booleans())
    Q = np.stack([spd(rng, n) for _ in range(r)]) if per_mode_Q else spd(rng, n)
    R = np.stack([spd(rng, m) for _ in range(r)]) if per_mode_R else spd(rng, m)
    Pi = rng.uniform(0.01, 1.0, (r, r)) + np.eye(r) * rng.uniform(0.0, 20.0)
    Pi /= Pi.sum(axis=1, keepdims=True)
    config = IMMConfig(F, G, Q, R, Pi, mu_floor=1e-6 / r, H=H)
    mu = rng.uniform(0.05, 1.0, r)
    A = rng.standard_normal((r, n, n)) * 0.3
    state = IMMState(mu / mu.sum(), rng.standard_normal((r, n)), A @ A.transpose(0, 2, 1) + 1e-2 * np.eye(n))
    z = config.H @ rng.standard_normal(n) + rng.standard_normal(m) * 0.1
    return config, state, float(rng.uniform(-1.0, 1.0)), z


def textbook_cycle(state: IMMState, u: float, z: np.ndarray, config: IMMConfig):
    """One IMM cycle (3.1)-(3.8) written mode by mode from the textbook (Bar-Shalom, Li and
    Kirubarajan, Section 11.6), for comparison. Returns (mu, x, P, details) with the conditioning of
    every S and the log-likelihoods (for the tolerances)."""
    mu, xs, Ps = state.mode_probabilities, state.estimates, state.covariances
    r, n = xs.shape
    H, m = config.H, config.H.shape[0]
    Pi = config.transition
    Q = config.Q if config.Q.ndim == 3 else [config.Q] * r
    R = config.R if config.R.ndim == 3 else [config.R] * r
    cbar = np.array([sum(Pi[i, j] * mu[i] for i in range(r)) for j in range(r)])
    x_new, P_new, log_lik, cond, mahalanobis, P_scale = [], [], [], [], [], []
    for j in range(r):
        w = [Pi[i, j] * mu[i] / cbar[j] for i in range(r)]
        x0 = sum(w[i] * xs[i] for i in range(r))
        P0 = sum(w[i] * (Ps[i] + np.outer(xs[i] - x0, xs[i] - x0)) for i in range(r))
        xp = config.F[j] @ x0 + config.G[j] * u
        Pp = config.F[j] @ P0 @ config.F[j].T + Q[j]
        S = H @ Pp @ H.T + R[j]
        S_inv = np.linalg.inv(S)
        K = Pp @ H.T @ S_inv
        nu = z - H @ xp
        x_new.append(xp + K @ nu)
        P = (np.eye(n) - K @ H) @ Pp
        P_new.append(0.5 * (P + P.T))
        sign, log_det = np.linalg.slogdet(S)
        assert sign > 0
        mahalanobis.append(float(nu @ S_inv @ nu))
        log_lik.append(-0.5 * (mahalanobis[-1] + log_det + m * math.log(2 * math.pi)))
        cond.append(np.linalg.cond(S))
        P_scale.append(np.abs(Pp).max() * (1.0 + np.abs(K @ H).max()))
    a = np.log(cbar) + np.array(log_lik)
    p = np.exp(a - a.max())
    mu_new = p / p.sum()
    mu_new = np.maximum(mu_new, config.mu_floor)
    mu_new /= mu_new.sum()
    details = {
        "cond": np.array(cond),
        "mahalanobis": np.array(mahalanobis),
        "log_lik": np.array(log_lik),
        "P_scale": max(P_scale),
    }
    return mu_new, np.array(x_new), np.array(P_new), details


@settings(max_examples=200, deadline=None)
@given(case=plants())
def test_cycle_matches_the_textbook_imm_on_random_plants(case):
    """One cycle of the reference against the textbook IMM, on random plants.

    Tolerance: both compute K, S^-1 nu and log det S by backward-stable factorisations of the same S,
    so they differ by about eps cond(S) relative (Higham, Accuracy and Stability, ch. 7); the
    covariance forms (Joseph's against (I - K H) Pp) differ by the same order relative to
    |Pp| (1 + |K H|), the size of the terms that cancel in (I - K H) Pp when K H -> I. The
    constant 64 n covers the dimension factors of those bounds for n <= 8. The log-likelihood error
    scales with nu^T S^-1 nu + m, and mu_j moves by at most twice the largest log-likelihood error.
    """
    config, state, u, z = case
    new, skipped = imm_cycle(state, u, z, config)
    assert not skipped
    mu, x, P, details = textbook_cycle(state, u, z, config)
    n = config.n_states
    tol = 64 * n * EPS * details["cond"].max()
    np.testing.assert_allclose(new.estimates, x, rtol=0, atol=tol * max(1.0, np.abs(x).max()))
    np.testing.assert_allclose(new.covariances, P, rtol=0, atol=tol * details["P_scale"])
    log_lik_error = tol * (details["mahalanobis"].max() + config.n_measurements + 1.0)
    np.testing.assert_allclose(new.mode_probabilities, mu, rtol=0, atol=2 * log_lik_error + 1e-15)


@settings(max_examples=100, deadline=None)
@given(case=plants())
def test_probabilities_sum_to_one_and_combined_estimate_is_the_weighted_sum(case):
    """mu >= floor / (1 + r floor) sums to 1 (to rounding); (3.9)-(3.10) are the mu-weighted sums;
    covariances stay exactly symmetric and positive definite, over a few cycles."""
    config, state, u, z = case
    r = config.n_modes
    for _ in range(3):
        state, _ = imm_cycle(state, u, z, config)
        mu = state.mode_probabilities
        assert abs(mu.sum() - 1.0) <= 4 * r * EPS
        assert np.all(mu >= config.mu_floor / (1.0 + r * config.mu_floor) * (1.0 - 1e-12))
        P = state.covariances
        assert np.array_equal(P, P.transpose(0, 2, 1))
        np.linalg.cholesky(P)
        x_hat, P_hat = imm_combine(state)
        expected_x = sum(mu[j] * state.estimates[j] for j in range(r))
        D = [state.estimates[j] - expected_x for j in range(r)]
        expected_P = sum(mu[j] * (P[j] + np.outer(D[j], D[j])) for j in range(r))
        scale = np.abs(state.estimates).max() + 1.0
        np.testing.assert_allclose(x_hat, expected_x, rtol=0, atol=8 * r * EPS * scale)
        np.testing.assert_allclose(P_hat, expected_P, rtol=0, atol=16 * r * EPS * np.abs(expected_P).max())


@settings(max_examples=100, deadline=None)
@given(case=plants(full_state=False))
def test_whitened_general_update_agrees_in_normal_operation(case):
    """The SVD form used in the degenerate regime is the same update: on ordinary data it agrees with
    the covariance form to about eps cond(S) (both are backward stable; 64 n as above)."""
    config, state, u, z = case
    rng = np.random.default_rng(0)
    r, n = config.n_modes, config.n_states
    A = rng.standard_normal((r, n, n)) * 0.5
    Pp = A @ A.transpose(0, 2, 1) + (config.Q if config.Q.ndim == 3 else config.Q[None])
    xp = rng.standard_normal((r, n))
    a = _update_general(xp, Pp, z, config)
    b = update_whitened_general(xp, Pp, z, config.H, config.R_whitening, config.Q_whitening)
    R = config.R if config.R.ndim == 3 else config.R[None]
    cond = max(
        np.linalg.cond(config.H @ P @ config.H.T + Rj)
        for P, Rj in zip(Pp, np.broadcast_to(R, (r, *R.shape[1:])))
    )
    cond = max(cond, max(np.linalg.cond(P) for P in Pp))
    tol = 64 * n * EPS * cond
    for got, want in zip(b, a):
        np.testing.assert_allclose(got, want, rtol=0, atol=tol * max(1.0, np.abs(want).max()))


def test_whitened_general_update_stays_finite_and_positive_semidefinite_at_huge_range():
    """Where the covariance form keeps no digit (Pp 1e18 times R along a measured direction), the SVD
    form returns finite estimates and log-likelihoods and a positive semi-definite covariance."""
    rng = np.random.default_rng(4)
    n, m, r = 5, 2, 3
    F = np.stack([random_F(rng, n, True) for _ in range(r)])
    config = IMMConfig(
        F, np.ones((r, n)), 1e-6 * np.eye(n), 1e-6 * np.eye(m), np.full((r, r), 1 / r), H=random_H(rng, m, n)
    )
    V = np.linalg.qr(rng.standard_normal((n, n)))[0]
    Pp = np.stack([(V * np.array([1e12, 1e-3, 1e-4, 1e-5, 1e-6])) @ V.T] * r)
    x, P, log_lik = update_whitened_general(
        np.zeros((r, n)), Pp, np.array([1.0, -2.0]), config.H, config.R_whitening, config.Q_whitening
    )
    assert np.isfinite(x).all() and np.isfinite(log_lik).all() and np.isfinite(P).all()
    for Pj in P:
        assert np.linalg.eigvalsh(0.5 * (Pj + Pj.T)).min() >= -1e-9 * np.abs(Pj).max()


@pytest.mark.parametrize("bad", [np.nan, np.inf, 1e7])
def test_invalid_measurement_component_skips_the_update_for_any_h(bad):
    """A non-finite or out-of-bound component of z (length m) gives a prediction-only cycle."""
    rng = np.random.default_rng(7)
    n, m, r = 4, 2, 2
    config = IMMConfig(
        np.stack([random_F(rng, n, True)] * r),
        np.ones((r, n)),
        spd(rng, n),
        spd(rng, m),
        np.full((r, r), 0.5),
        H=random_H(rng, m, n),
    )
    state = imm_init(config, np.zeros(n), np.eye(n), [0.3, 0.7])
    new, skipped = imm_cycle(state, 0.5, np.array([0.1, bad]), config)
    assert skipped
    np.testing.assert_allclose(
        new.mode_probabilities, config.transition.T @ state.mode_probabilities, rtol=1e-12
    )
    np.testing.assert_allclose(
        new.estimates, np.stack([config.F[j] @ np.zeros(n) + config.G[j] * 0.5 for j in range(r)]), rtol=1e-12
    )


# --- validation -------------------------------------------------------------------------------


def _valid(**changes):
    n, m, r = 4, 2, 3
    values = dict(
        F=np.stack([0.9 * np.eye(n)] * r),
        G=np.ones((r, n)),
        Q=1e-3 * np.eye(n),
        R=1e-2 * np.eye(m),
        transition=np.full((r, r), 1 / r),
        H=np.eye(m, n),
    )
    values.update(changes)
    return IMMConfig(**values)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"H": np.ones((2, 4))}, "H: must have full row rank 2"),
        ({"H": np.eye(5, 4)}, r"H: expected shape \(m, 4\) with 1 <= m <= 4"),
        ({"H": np.eye(2, 3)}, r"H: expected shape \(m, 4\)"),
        ({"H": [[1.0, np.nan, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]]}, "H: all entries must be finite"),
        ({"R": 1e-2 * np.eye(4)}, r"R: expected shape \(2, 2\)"),
        ({"R": np.stack([1e-2 * np.eye(2)] * 2)}, r"R: expected shape \(3, 2, 2\)"),
        ({"Q": np.stack([1e-3 * np.eye(4), -np.eye(4), np.eye(4)])}, r"Q\[1\]: must be positive definite"),
        (
            {"F": np.stack([np.eye(9)] * 3), "G": np.ones((3, 9))},
            r"F: expected shape \(r, n, n\) with 1 <= r <= 8",
        ),
        ({"F": np.stack([np.eye(4)] * 9)}, "1 <= r <= 8"),
    ],
)
def test_sized_config_validation(changes, message):
    with pytest.raises(ValueError, match=message):
        _valid(**changes)


def test_measurement_of_the_wrong_size_is_rejected():
    config = _valid()
    state = imm_init(config, np.zeros(4), np.eye(4), np.full(3, 1 / 3))
    with pytest.raises(ValueError, match=r"z: expected shape \(2,\)"):
        imm_cycle(state, 0.0, np.zeros(4), config)


def test_per_mode_noise_is_used_mode_by_mode():
    """Q and R given per mode: each mode's filter uses its own (against the textbook cycle)."""
    rng = np.random.default_rng(11)
    n, m, r = 3, 2, 2
    config = _valid(
        F=np.stack([random_F(rng, n, True) for _ in range(r)]),
        G=np.ones((r, n)),
        Q=np.stack([1e-4 * np.eye(n), 1e-1 * np.eye(n)]),
        R=np.stack([1e-4 * np.eye(m), 1.0 * np.eye(m)]),
        transition=np.full((r, r), 0.5),
        H=random_H(rng, m, n),
    )
    state = imm_init(config, np.zeros(n), np.eye(n), [0.5, 0.5])
    new, _ = imm_cycle(state, 0.1, np.array([0.3, -0.2]), config)
    mu, x, P, details = textbook_cycle(state, 0.1, np.array([0.3, -0.2]), config)
    tol = 64 * n * EPS * details["cond"].max()
    np.testing.assert_allclose(new.estimates, x, rtol=0, atol=tol)
    np.testing.assert_allclose(new.covariances, P, rtol=0, atol=tol * details["P_scale"])
    assert not np.allclose(new.covariances[0], new.covariances[1])  # the modes' noise differ


# --- n = 3, H = I: bit for bit what the 3-state code computed ------------------------------------


def _bits(a) -> bytes:
    return np.ascontiguousarray(a, dtype=float).tobytes()


def _eha_like():
    m = load_matrices()
    r = m.n_modes
    Pi = np.full((r, r), 0.001 / max(r - 1, 1)) + np.eye(r) * (0.999 - 0.001 / max(r - 1, 1))
    Pi = Pi / Pi.sum(axis=1, keepdims=True)
    return m.F, m.G, 1e-6 * np.eye(3), 1e-6 * np.eye(3), Pi


def _synthetic():
    F = np.array(
        [
            [[0.95, 0.10, 0.0], [0.0, 0.90, 0.10], [0.0, 0.0, 0.80]],
            [[0.95, 0.10, 0.0], [0.0, 0.90, 0.10], [0.0, -0.30, 0.50]],
            [[0.95, 0.10, 0.0], [0.0, 0.90, 0.10], [0.0, -0.15, 0.65]],
        ]
    )
    G = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.8]])
    Q = np.array([[2e-4, 1e-5, 0.0], [1e-5, 1e-4, 2e-6], [0.0, 2e-6, 3e-4]])
    return F, G, Q, 1e-4 * np.eye(3) + 1e-6, np.array([[0.9, 0.05, 0.05], [0.0, 0.98, 0.02], [0.1, 0.0, 0.9]])


@pytest.mark.parametrize("model", [_eha_like, _synthetic])
@pytest.mark.parametrize("explicit_identity", [False, True])
def test_full_state_cycles_are_bit_identical_to_the_3_state_code(model, explicit_identity):
    """200 cycles of the paper-sized IMM with ordinary, missing, out-of-bound and gross-outlier
    measurements (the last drive it into the degenerate regime and back): every mu, estimate,
    covariance, skip flag and combined estimate equal, byte for byte, to the frozen 3-state copy;
    the same with H = I passed explicitly."""
    F, G, Q, R, Pi = model()
    H = np.eye(3) if explicit_identity else None
    config = IMMConfig(F, G, Q, R, Pi, 1e-6, 1e9, H)
    legacy = LegacyIMM(F, G, Q, R, Pi, 1e-6, 1e9)
    r = config.n_modes
    rng = np.random.default_rng(5)
    x0, P0 = np.array([0.07, 0.0, 0.0]), np.diag([1e-4, 1e-3, 1e-2])
    state = imm_init(config, x0, P0, np.full(r, 1 / r))
    mu, x, P = state.mode_probabilities, state.estimates, state.covariances
    truth = x0.copy()
    degenerate_seen = False
    for k in range(200):
        truth = F[0] @ truth + G[0] * math.sin(0.05 * k)
        z = truth + 1e-3 * rng.standard_normal(3)
        if k % 37 == 5:
            z[k % 3] = np.nan
        if k % 53 == 7:
            z[(k + 1) % 3] = 5e9  # beyond z_limit
        if k in (60, 61, 120):
            z = np.array([1e8, -1e8, 1e8])  # gross outliers: the degenerate regime follows
        u = math.cos(0.03 * k)
        _, x_mixed, P_mixed = legacy_mix(mu, x, P, legacy)
        degenerate_seen |= bool((F @ P_mixed @ legacy.F_T + Q).max() > legacy.degenerate_limit)
        state, skipped = imm_cycle(state, u, z, config)
        mu, x, P, legacy_skipped = legacy_imm_cycle(mu, x, P, u, z, legacy)
        assert skipped == legacy_skipped
        for new, old in ((state.mode_probabilities, mu), (state.estimates, x), (state.covariances, P)):
            assert _bits(new) == _bits(old), f"cycle {k}"
        for new, old in zip(imm_combine(state), legacy_imm_combine(mu, x, P)):
            assert _bits(new) == _bits(old), f"combine, cycle {k}"
    assert degenerate_seen  # the outliers did reach the degenerate regime


@pytest.mark.parametrize("partial", [False, True])
def test_gross_outliers_with_per_mode_noise_stay_finite_and_recover(partial, monkeypatch):
    """Per-mode Q and R, full or partial measurement: gross outliers (1e8, inside a raised z_limit)
    drive the cycle into the degenerate regime; every cycle keeps mu a distribution and the
    covariances symmetric positive definite, and ordinary measurements bring the estimate back."""
    rng = np.random.default_rng(21)
    n, r = 4, 3
    m = 2 if partial else n
    F = np.stack([random_F(rng, n, True) for _ in range(r)])
    config = IMMConfig(
        F,
        rng.standard_normal((r, n)),
        np.stack([spd(rng, n, 1e-6, 1e-4) for _ in range(r)]),
        np.stack([spd(rng, m, 1e-6, 1e-4) for _ in range(r)]),
        np.full((r, r), 0.1) + 0.7 * np.eye(r),
        mu_floor=1e-6,
        z_limit=1e9,
        H=random_H(rng, m, n) if partial else None,
    )
    state = imm_init(config, np.zeros(n), 1e-2 * np.eye(n), np.full(r, 1 / r))
    calls = []
    name = "update_whitened_general" if partial else "update_whitened"
    whitened = getattr(imm_module, name)
    monkeypatch.setattr(imm_module, name, lambda *args: calls.append(1) or whitened(*args))
    for k in range(80):
        z = (-1.0) ** k * 1e8 * np.ones(m) if k in (10, 11, 12) else np.zeros(m)
        state, skipped = imm_cycle(state, 0.0, z, config)
        assert not skipped
        mu = state.mode_probabilities
        assert np.isfinite(mu).all() and abs(mu.sum() - 1.0) <= 1e-12
        assert np.isfinite(state.estimates).all()
        P = state.covariances
        assert np.array_equal(P, P.transpose(0, 2, 1))
        np.linalg.cholesky(P)
    assert calls  # the degenerate regime was reached
    assert np.abs(imm_combine(state)[0]).max() < 1e-3  # back near the (zero) measurements


@pytest.mark.parametrize("partial", [False, True])
def test_per_mode_whitened_updates_agree_with_the_covariance_form(partial):
    """With one R per mode the whitening factors are stacks; the whitened forms still agree with the
    covariance forms on ordinary data (to eps cond, as above)."""
    from smcimm.control.imm import _update
    from smcimm.control.imm_degenerate import update_whitened

    rng = np.random.default_rng(8)
    n, r = 3, 2
    m = 2 if partial else n
    config = IMMConfig(
        np.stack([random_F(rng, n, True) for _ in range(r)]),
        np.ones((r, n)),
        spd(rng, n),
        np.stack([spd(rng, m) for _ in range(r)]),
        np.full((r, r), 0.5),
        H=random_H(rng, m, n) if partial else None,
    )
    A = rng.standard_normal((r, n, n))
    Pp = A @ A.transpose(0, 2, 1) + config.Q
    xp, z = rng.standard_normal((r, n)), rng.standard_normal(m)
    if partial:
        a = _update_general(xp, Pp, z, config)
        b = update_whitened_general(xp, Pp, z, config.H, config.R_whitening, config.Q_whitening)
    else:
        a = _update(xp, Pp, z, config)
        b = update_whitened(xp, Pp, z, config.R_whitening)
    cond = max(np.linalg.cond(P) for P in Pp) * max(np.linalg.cond(R) for R in config.R)
    for got, want in zip(b, a):
        np.testing.assert_allclose(got, want, rtol=0, atol=64 * n * EPS * cond * max(1.0, np.abs(want).max()))
