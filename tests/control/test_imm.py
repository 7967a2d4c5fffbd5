"""IMM estimator of Section 3 (reference implementation): validation, agreement with a plain
per-mode loop, invariants under extreme and non-finite measurements, and the role of mu_floor."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smcimm.control import IMMConfig, IMMState, imm_combine, imm_cycle, imm_init
from smcimm.io.matrices import load_matrices

# Two clearly different, stable synthetic modes plus a third in between (r = 3).
F_SYN = np.array(
    [
        [[0.95, 0.10, 0.0], [0.0, 0.90, 0.10], [0.0, 0.0, 0.80]],
        [[0.95, 0.10, 0.0], [0.0, 0.90, 0.10], [0.0, -0.30, 0.50]],
        [[0.95, 0.10, 0.0], [0.0, 0.90, 0.10], [0.0, -0.15, 0.65]],
    ]
)
G_SYN = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.8]])
NOISE = 1e-4


def markov(r: int, stay: float = 0.98) -> np.ndarray:
    """``stay`` on the diagonal, the rest spread evenly (the scenario format's ``{ stay = p }``)."""
    if r == 1:
        return np.ones((1, 1))
    Pi = np.full((r, r), (1.0 - stay) / (r - 1))
    np.fill_diagonal(Pi, stay)
    return Pi


def mode_vector(kind: str, r: int) -> np.ndarray:
    """mu0 for r modes: "first" [1, 0, ...], "uniform" 1/r, "mixed" 0.2 on the first, 0.8 on the last."""
    if kind == "first" or (kind == "mixed" and r == 1):
        return np.eye(1, r)[0]
    if kind == "uniform":
        return np.full(r, 1.0 / r)
    return 0.2 * np.eye(1, r)[0] + 0.8 * np.eye(1, r, r - 1)[0]


def synthetic_config(**changes) -> IMMConfig:
    values = dict(
        F=F_SYN, G=G_SYN, Q=NOISE * np.eye(3), R=NOISE * np.eye(3), transition=markov(3), mu_floor=1e-6
    )
    values.update(changes)
    return IMMConfig(**values)


def eha_config() -> IMMConfig:
    """The paper's default scenario values (spec): EHA matrices, Q = R = 1e-6 I, Pi 0.999."""
    m = load_matrices()
    return IMMConfig(m.F, m.G, 1e-6 * np.eye(3), 1e-6 * np.eye(3), markov(m.n_modes, 0.999), 1e-6)


def floor_normalise(p: np.ndarray, floor: float) -> np.ndarray:
    mu = np.maximum(p / p.sum(), floor)
    return mu / mu.sum()


def loop_reference(state: IMMState, u, z, config: IMMConfig):
    """(3.1)-(3.8) mode by mode with textbook formulas (explicit S^-1, plain KF), for comparison.

    Returns (mu, x, P, cbar, x_predicted, P_predicted)."""
    mu, xs, Ps = state.mode_probabilities, state.estimates, state.covariances
    r, Pi = len(mu), config.transition
    cbar = np.array([sum(Pi[i, j] * mu[i] for i in range(r)) for j in range(r)])
    xp, Pp, x_new, P_new, lik = [], [], [], [], []
    for j in range(r):
        w = [Pi[i, j] * mu[i] / cbar[j] for i in range(r)]
        x0 = sum(w[i] * xs[i] for i in range(r))
        P0 = sum(w[i] * (Ps[i] + np.outer(xs[i] - x0, xs[i] - x0)) for i in range(r))
        xp.append(config.F[j] @ x0 + config.G[j] * u)
        Pp.append(config.F[j] @ P0 @ config.F[j].T + config.Q)
        S = Pp[j] + config.R
        K = Pp[j] @ np.linalg.inv(S)
        nu = z - xp[j]
        x_new.append(xp[j] + K @ nu)
        A = np.eye(3) - K  # Joseph form: the standard form
        P_new.append(A @ Pp[j] @ A.T + K @ config.R @ K.T)  # (I-K)Pp loses digits here
        lik.append(math.exp(-0.5 * nu @ np.linalg.inv(S) @ nu) / math.sqrt(np.linalg.det(2 * np.pi * S)))
    mu_new = floor_normalise(np.array(lik) * cbar, config.mu_floor)
    sym = lambda A: 0.5 * (A + A.T)  # noqa: E731
    return (
        mu_new,
        np.array(x_new),
        np.array([sym(P) for P in P_new]),
        cbar,
        np.array(xp),
        np.array([sym(P) for P in Pp]),
    )


def some_state(config: IMMConfig, seed: int = 0) -> IMMState:
    """A non-trivial state: distinct estimates and covariances per mode."""
    rng = np.random.default_rng(seed)
    r = config.n_modes
    A = rng.standard_normal((r, 3, 3)) * 1e-2
    mu = rng.random(r) + 0.1
    return IMMState(
        mu / mu.sum(), rng.standard_normal((r, 3)) * 0.1, A @ A.transpose(0, 2, 1) + 1e-4 * np.eye(3)
    )


def assert_invariants(state: IMMState, config: IMMConfig):
    mu, r = state.mode_probabilities, config.n_modes
    assert mu.shape == (r,) and np.all(np.isfinite(mu))
    assert np.all(mu >= 0.0) and abs(mu.sum() - 1.0) <= 1e-12
    assert np.all(mu >= config.mu_floor / (1.0 + r * config.mu_floor) * (1.0 - 1e-12))
    assert np.all(np.isfinite(state.estimates)) and np.all(np.isfinite(state.covariances))
    P = state.covariances
    assert np.array_equal(P, P.transpose(0, 2, 1))  # exactly symmetric
    np.linalg.cholesky(P)  # positive definite (raises)


# --- configuration ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"F": np.eye(3)}, "F: expected shape"),
        ({"G": np.zeros((2, 3))}, "G: expected shape"),
        ({"Q": np.diag([1.0, -1.0, 1.0])}, "Q: must be positive definite"),
        ({"R": [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "R: must be symmetric"),
        ({"R": np.full((3, 3), np.nan)}, "R: all entries must be finite"),
        ({"transition": np.full((3, 3), 0.3)}, "transition: every row"),
        ({"transition": [[1.2, -0.2, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "transition: entries"),
        ({"transition": [[0.5, 0.5, 0.0], [0.5, 0.5, 0.0], [0.5, 0.5, 0.0]]}, "reachable"),
        ({"mu_floor": 0.5}, "mu_floor: must satisfy"),
        ({"mu_floor": -1e-9}, "mu_floor: must satisfy"),
        ({"mu_floor": None}, "mu_floor: expected a real number"),
    ],
)
def test_config_validation(changes, message):
    with pytest.raises(ValueError, match=message):
        synthetic_config(**changes)


def test_config_frozen_read_only_copies():
    F = F_SYN.copy()
    config = synthetic_config(F=F)
    F[0, 0, 0] = 99.0
    assert config.F[0, 0, 0] == 0.95
    with pytest.raises(ValueError):
        config.F[0, 0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.mu_floor = 0.0


def test_init_broadcasts_and_validates():
    config = synthetic_config()
    state = imm_init(config, [1.0, 2.0, 3.0], 2.0 * np.eye(3), [1.0, 0.0, 0.0])
    assert state.estimates.shape == (3, 3) and np.all(state.estimates == [1.0, 2.0, 3.0])
    assert state.covariances.shape == (3, 3, 3) and np.all(state.covariances == 2.0 * np.eye(3))
    assert state.mode_probabilities.tolist() == [1.0, 0.0, 0.0]  # mu0 as given, no floor
    state.estimates[0, 0] = 5.0  # the state is writable
    with pytest.raises(ValueError, match="mu0"):
        imm_init(config, [0, 0, 0], np.eye(3), [0.5, 0.6, 0.0])
    with pytest.raises(ValueError, match="P0: must be positive definite"):
        imm_init(config, [0, 0, 0], np.zeros((3, 3)), [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="x0: expected shape"):
        imm_init(config, [0, 0], np.eye(3), [1.0, 0.0, 0.0])


def test_non_finite_input_is_rejected():
    config = synthetic_config()
    with pytest.raises(ValueError, match="u_prev"):
        imm_cycle(some_state(config), np.nan, [0.0, 0.0, 0.0], config)


# --- agreement with the textbook per-mode loop -----------------------------------------------


@pytest.mark.parametrize("config_factory", [synthetic_config, eha_config])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cycle_matches_per_mode_loop(config_factory, seed):
    config = config_factory()
    state = some_state(config, seed)
    # Near mode 0's prediction, so the linear-domain likelihoods of the loop do not all underflow.
    xp = loop_reference(state, 0.7, np.zeros(3), config)[4]
    z = xp[0] + 1e-3 * np.random.default_rng(seed).standard_normal(3)
    new, skipped = imm_cycle(state, 0.7, z, config)
    mu, x, P, *_ = loop_reference(state, 0.7, z, config)
    assert not skipped
    np.testing.assert_allclose(new.mode_probabilities, mu, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(new.estimates, x, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(new.covariances, P, rtol=1e-8, atol=1e-9 * np.abs(P).max())
    assert state.mode_probabilities.sum() == pytest.approx(1.0)  # input state not modified


def test_combine_matches_3_9_and_3_10():
    state = some_state(synthetic_config(), 3)
    mu, xs, Ps = state.mode_probabilities, state.estimates, state.covariances
    x_hat = sum(mu[j] * xs[j] for j in range(3))
    P_hat = sum(mu[j] * (Ps[j] + np.outer(xs[j] - x_hat, xs[j] - x_hat)) for j in range(3))
    x, P = imm_combine(state)
    np.testing.assert_allclose(x, x_hat, rtol=1e-14, atol=1e-14 * np.abs(xs).max())  # a sum can cancel
    np.testing.assert_allclose(P, P_hat, rtol=1e-13, atol=1e-13 * np.abs(P_hat).max())
    assert np.array_equal(P, P.T)


# --- non-finite measurements ----------------------------------------------------------------


@pytest.mark.parametrize("index", [0, 1, 2])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_measurement_skips_update(index, bad):
    config = synthetic_config()
    state = some_state(config, 4)
    z = np.array([0.1, 0.2, 0.3])
    z[index] = bad
    new, skipped = imm_cycle(state, -0.4, z, config)
    *_, cbar, xp, Pp = loop_reference(state, -0.4, np.zeros(3), config)
    assert skipped
    np.testing.assert_allclose(new.estimates, xp, rtol=1e-12, atol=1e-16)  # KF prediction
    np.testing.assert_allclose(new.covariances, Pp, rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(new.mode_probabilities, floor_normalise(cbar, 1e-6), rtol=1e-12)
    assert_invariants(new, config)


# --- invariants (property tests) ---------------------------------------------------------------

SIGMA = math.sqrt(2 * NOISE)  # innovation standard deviation scale of the synthetic models
measurement_kinds = st.sampled_from(["near", "far", "huge", "non-finite"])


@st.composite
def measurement_sequences(draw):
    """Per step: (kind, offset vector, u); 'far' is ~1e6 sigma away, 'huge' is +-1e8."""
    steps = draw(st.integers(1, 12))
    out = []
    for _ in range(steps):
        kind = draw(measurement_kinds)
        signs = draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=3, max_size=3))
        noise = draw(st.lists(st.floats(-3, 3), min_size=3, max_size=3))
        if kind == "non-finite":
            value = draw(
                st.lists(st.sampled_from([np.nan, np.inf, -np.inf, 0.0]), min_size=3, max_size=3).filter(
                    lambda v: not all(np.isfinite(v))
                )
            )
        elif kind == "huge":
            value = [s * 1e8 for s in signs]
        else:
            scale = 1e6 * SIGMA if kind == "far" else SIGMA
            value = [s * scale + n * SIGMA for s, n in zip(signs, noise)]
        out.append((kind, np.array(value, dtype=float), draw(st.floats(-10, 10))))
    return out


# z_limit = 1e10 (the maximum; default 1e6): the 'huge' 1e8 measurements must still reach the update,
# to exercise the degenerate-regime (whitened) formulation rather than the validity bound's skip.
CONFIGS = {
    "synthetic": synthetic_config(z_limit=1e10),
    "eha": dataclasses.replace(eha_config(), z_limit=1e10),
    "synthetic-sparse": synthetic_config(transition=np.eye(3), z_limit=1e10),
}


@settings(max_examples=150, deadline=None)
@given(
    sequence=measurement_sequences(),
    which=st.sampled_from(sorted(CONFIGS)),
    mu0=st.sampled_from(["first", "uniform", "mixed"]),
)
def test_invariants_hold_for_extreme_and_missing_measurements(sequence, which, mu0):
    config = CONFIGS[which]
    state = imm_init(config, [0.1, 0.0, 0.0], config.R, mode_vector(mu0, config.n_modes))
    for kind, value, u in sequence:
        z = value if kind in ("huge", "non-finite") else state.estimates[0] + value
        state, skipped = imm_cycle(state, u, z, config)
        # 'near' is near the mode-0 estimate, which predictions after a 'huge' outlier can carry
        # beyond z_limit: such a measurement is skipped too, as the validity bound prescribes.
        assert skipped == (kind == "non-finite" or bool(np.any(np.abs(z) > config.z_limit)))
        assert_invariants(state, config)


@pytest.mark.parametrize("z", [[1e8, 1e8, 1e8], [-1e8, 1e8, -1e8], [1e6 * 1.4e-3] * 3, [1e150] * 3])
def test_extreme_measurement_then_recovery(z):
    """An outlier, then normal data again: never NaN, and the filter is usable afterwards."""
    config = eha_config()
    state = imm_init(config, np.zeros(3), config.R, mode_vector("first", config.n_modes))
    state, _ = imm_cycle(state, 0.0, z, config)
    assert_invariants(state, config)
    for _ in range(50):
        state, _ = imm_cycle(state, 0.0, np.zeros(3), config)
        assert_invariants(state, config)
    assert np.all(np.abs(imm_combine(state)[0]) < 1.0)


# --- Markov chain behaviour ------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), stay=st.floats(0.5, 0.999))
def test_identical_models_follow_the_markov_chain(seed, stay):
    """With the same model in every mode the likelihoods are equal, so (3.7) reduces to the
    Markov prediction mu_{k+1} = Pi^T mu_k (then the floor)."""
    rng = np.random.default_rng(seed)
    Pi = rng.random((3, 3)) + np.diag([stay * 10] * 3)
    Pi /= Pi.sum(axis=1, keepdims=True)
    config = synthetic_config(
        F=np.repeat(F_SYN[:1], 3, axis=0), G=np.repeat(G_SYN[:1], 3, axis=0), transition=Pi
    )
    state = imm_init(config, [0.1, 0.0, 0.0], config.R, [1.0, 0.0, 0.0])
    for _ in range(20):
        expected = floor_normalise(Pi.T @ state.mode_probabilities, config.mu_floor)
        # Plausible data (innovations of a few sigma): otherwise logL ~ -1e2 and rounding
        # differences of 1e-17 between the (identical) mode estimates show up at 1e-12 in mu.
        u = rng.normal()
        z = F_SYN[0] @ state.estimates[0] + G_SYN[0] * u + math.sqrt(NOISE) * rng.normal(size=3)
        state, _ = imm_cycle(state, u, z, config)
        np.testing.assert_allclose(state.mode_probabilities, expected, rtol=0, atol=1e-12)


# --- why mu_floor exists -----------------------------------------------------------------------


def simulate_switch(config: IMMConfig, first: int, then: int, rng) -> list[np.ndarray]:
    """Data from synthetic mode 0 for `first` steps, then mode 1; returns mu after each cycle."""
    x = np.array([0.5, 0.0, 0.0])
    state = imm_init(config, x, config.R, [0.5, 0.5, 0.0])
    history, u = [], 0.0
    for k in range(first + then):
        mode = 0 if k < first else 1
        x = F_SYN[mode] @ x + G_SYN[mode] * u + math.sqrt(NOISE) * rng.standard_normal(3)
        z = x + math.sqrt(NOISE) * rng.standard_normal(3)
        state, _ = imm_cycle(state, u, z, config)
        history.append(state.mode_probabilities)
        u = math.sin(k / 20.0)  # the input of the next step (u_{k-1} convention)
    return history


@pytest.mark.parametrize("mu_floor", [1e-6, 0.0])
def test_long_absent_mode_returns_only_with_the_floor(mu_floor):
    """transition = I (no switching in the model): after 10,000 steps of mode 0 data the
    probability of mode 1 has underflowed. With the floor it stays >= ~1e-6 and mode 1 is
    recognised within a few steps of its return; without it, mu_1 is exactly 0 forever."""
    config = synthetic_config(transition=np.eye(3), mu_floor=mu_floor)
    history = simulate_switch(config, 10_000, 200, np.random.default_rng(7))
    before, after = np.array(history[:10_000]), np.array(history[10_000:])
    assert np.all(np.argmax(before[100:], axis=1) == 0)
    if mu_floor > 0:
        assert before[-1][1] >= mu_floor / (1 + 3 * mu_floor) * (1 - 1e-12)
        first = int(np.argmax(np.argmax(after, axis=1) == 1))
        assert np.argmax(after[first]) == 1 and first <= 30
        assert np.all(np.argmax(after[first + 5 :], axis=1) == 1)
    else:
        assert np.all(after[:, 1] == 0.0)  # the absent mode can never come back
        assert np.all(np.argmax(after, axis=1) != 1)


def test_degenerate_regime_formulation_agrees_in_normal_operation():
    """The whitened eigen-form used after gross outliers is the same update: on ordinary data it
    reproduces the covariance-form (spec) update to rounding."""
    from smcimm.control.imm import _update
    from smcimm.control.imm_degenerate import update_whitened

    for config in (synthetic_config(), eha_config()):
        state = some_state(config, 5)
        *_, xp, Pp = loop_reference(state, 0.2, np.zeros(3), config)
        z = xp[min(1, config.n_modes - 1)] + 1e-3
        for a, b in zip(_update(xp, Pp, z, config), update_whitened(xp, Pp, z, config.R_whitening)):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(a).max())
