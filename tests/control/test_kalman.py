"""The nominal mode's Kalman filter (the standard SMC's estimate under partial measurement)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smcimm.control import IMMConfig, KalmanConfig, imm_cycle, imm_init, kalman_init, kalman_step
from tests.control.test_imm_sized import random_F, random_H, spd

EPS = np.finfo(float).eps


@st.composite
def filters(draw):
    """(config, x0, P0, inputs, measurements) of a random plant with 1 <= m <= n <= 8."""
    n = draw(st.integers(1, 8))
    m = draw(st.integers(1, n))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    H = np.eye(n) if draw(st.booleans()) and m == n else random_H(rng, m, n)
    config = KalmanConfig(
        random_F(rng, n, draw(st.booleans())), rng.standard_normal(n), spd(rng, n), spd(rng, m), H
    )
    steps = 20
    z = rng.standard_normal((steps, m))
    z[rng.random((steps, m)) < 0.05] = np.nan  # a few missing components
    A = rng.standard_normal((n, n))
    return config, rng.standard_normal(n), A @ A.T + 0.1 * np.eye(n), rng.uniform(-1, 1, steps), z


def textbook_step(x, P, u, z, config: KalmanConfig):
    """Predict, then update with the explicit inverse of S and (I - K H) Pp (skipped if z is invalid)."""
    F, G, Q, R, H = config.F, config.G, config.Q, config.R, config.H
    xp, Pp = F @ x + G * u, F @ P @ F.T + Q
    if not np.all(np.isfinite(z)) or np.any(np.abs(z) > config.z_limit):
        return xp, 0.5 * (Pp + Pp.T), np.linalg.cond(H @ Pp @ H.T + R), np.abs(Pp).max()
    S = H @ Pp @ H.T + R
    K = Pp @ H.T @ np.linalg.inv(S)
    P = (np.eye(len(x)) - K @ H) @ Pp
    return (
        xp + K @ (z - H @ xp),
        0.5 * (P + P.T),
        np.linalg.cond(S),
        np.abs(Pp).max() * (1 + np.abs(K @ H).max()),
    )


@settings(max_examples=150, deadline=None)
@given(case=filters())
def test_filter_is_the_imm_with_one_mode(case):
    """20 steps of the filter equal 20 cycles of a one-mode IMM of the same model (r = 1: the mixing is
    exact, 1 * x + 0), element for element."""
    config, x0, P0, u, z = case
    imm = IMMConfig(
        config.F[None], config.G[None], config.Q, config.R, [[1.0]], 0.0, config.z_limit, config.H
    )
    state, imm_state = kalman_init(config, x0, P0), imm_init(imm, x0, P0, [1.0])
    for k in range(len(u)):
        state, skipped = kalman_step(state, u[k], z[k], config)
        imm_state, imm_skipped = imm_cycle(imm_state, u[k], z[k], imm)
        assert skipped == imm_skipped == (not np.all(np.isfinite(z[k])))
        np.testing.assert_array_equal(state.estimate, imm_state.estimates[0])
        np.testing.assert_array_equal(state.covariance, imm_state.covariances[0])


@settings(max_examples=150, deadline=None)
@given(case=filters())
def test_filter_matches_the_textbook_kalman_filter(case):
    """Step by step against the textbook filter started from the same (x, P) (so that errors do not
    accumulate over unstable models): both factor the same S, so they differ by about eps cond(S),
    relative to |x| + |K nu| for the estimate and to |Pp| (1 + |K H|) for the covariance (the terms
    that cancel in (I - K H) Pp); 64 n covers the dimension factors for n <= 8."""
    config, x0, P0, u, z = case
    state = kalman_init(config, x0, P0)
    n = config.n_states
    for k in range(len(u)):
        x_ref, P_ref, cond, P_scale = textbook_step(state.estimate, state.covariance, u[k], z[k], config)
        state, _ = kalman_step(state, u[k], z[k], config)
        tol = 64 * n * EPS * cond
        np.testing.assert_allclose(state.estimate, x_ref, rtol=0, atol=tol * (1 + np.abs(x_ref).max()))
        np.testing.assert_allclose(state.covariance, P_ref, rtol=0, atol=tol * P_scale)
        assert np.array_equal(state.covariance, state.covariance.T)


def test_full_state_is_a_passthrough_and_partial_measurement_is_filtered():
    """H = I (default or explicit): the SMC acts on the held measurement; any other H: the filter."""
    n = 3
    args = (0.9 * np.eye(n), np.ones(n), 1e-4 * np.eye(n))
    assert KalmanConfig(*args, 1e-4 * np.eye(n)).passthrough
    assert KalmanConfig(*args, 1e-4 * np.eye(n), H=np.eye(n)).estimator == "held_measurement"
    partial = KalmanConfig(*args, 1e-4 * np.eye(2), H=np.eye(2, n))
    assert not partial.passthrough and partial.estimator == "kalman_nominal_mode"
    assert (partial.n_states, partial.n_measurements) == (3, 2)
    permuted = KalmanConfig(*args, 1e-4 * np.eye(n), H=np.eye(n)[[1, 0, 2]])  # m = n, but not I
    assert not permuted.passthrough


def test_nominal_mode_of_an_imm_takes_mode_0():
    rng = np.random.default_rng(2)
    n, m, r = 4, 2, 3
    F = np.stack([random_F(rng, n, True) for _ in range(r)])
    G = rng.standard_normal((r, n))
    Q = np.stack([spd(rng, n) for _ in range(r)])
    R = np.stack([spd(rng, m) for _ in range(r)])
    imm = IMMConfig(F, G, Q, R, np.full((r, r), 1 / r), H=random_H(rng, m, n), z_limit=10.0)
    kf = KalmanConfig.nominal_mode(imm)
    for name, expected in (("F", F[0]), ("G", G[0]), ("Q", Q[0]), ("R", R[0]), ("H", imm.H)):
        np.testing.assert_array_equal(getattr(kf, name), expected)
    assert kf.z_limit == 10.0
    shared = KalmanConfig.nominal_mode(dataclasses.replace(imm, Q=Q[1], R=R[2]))
    np.testing.assert_array_equal(shared.Q, Q[1])
    np.testing.assert_array_equal(shared.R, R[2])


@pytest.mark.parametrize("bad", [np.nan, np.inf, 2e6])
def test_invalid_component_gives_a_prediction_only_step(bad):
    config = KalmanConfig(0.9 * np.eye(3), np.ones(3), 1e-4 * np.eye(3), 1e-4 * np.eye(2), H=np.eye(2, 3))
    state = kalman_init(config, np.ones(3), np.eye(3))
    new, skipped = kalman_step(state, 0.5, [0.1, bad], config)
    assert skipped
    np.testing.assert_array_equal(new.estimate, 0.9 * np.ones(3) + 0.5)
    np.testing.assert_allclose(new.covariance, 0.81 * np.eye(3) + 1e-4 * np.eye(3), rtol=1e-15)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"F": np.ones((3, 3, 1))}, r"F: expected shape \(n, n\)"),
        ({"G": np.ones((1, 3))}, r"G: expected shape \(3,\)"),
        ({"R": np.stack([np.eye(2)] * 2)}, "R: expected a matrix"),
        ({"H": [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]}, "H: must have full row rank 2"),
        ({"R": np.eye(3)}, r"R: expected shape \(2, 2\)"),
        ({"Q": -np.eye(3)}, "Q: must be positive definite"),
        ({"z_limit": 0.0}, "z_limit: must be finite and > 0"),
    ],
)
def test_config_validation(changes, message):
    values = dict(F=0.9 * np.eye(3), G=np.ones(3), Q=1e-4 * np.eye(3), R=1e-4 * np.eye(2), H=np.eye(2, 3))
    values.update(changes)
    with pytest.raises(ValueError, match=message):
        KalmanConfig(**values)


def test_bad_step_inputs_are_rejected():
    config = KalmanConfig(0.9 * np.eye(3), np.ones(3), 1e-4 * np.eye(3), 1e-4 * np.eye(2), H=np.eye(2, 3))
    with pytest.raises(ValueError, match=r"x0, P0: expected shapes \(3,\) and \(3, 3\)"):
        kalman_init(config, np.ones(2), np.eye(3))
    state = kalman_init(config, np.ones(3), np.eye(3))
    with pytest.raises(ValueError, match=r"z: expected shape \(2,\)"):
        kalman_step(state, 0.0, np.zeros(3), config)
    with pytest.raises(ValueError, match="u_prev: must be finite"):
        kalman_step(state, np.nan, np.zeros(2), config)
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.estimate = np.zeros(3)
