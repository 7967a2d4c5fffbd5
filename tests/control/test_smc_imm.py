"""SMC-IMM of Section 4 (reference implementation): the probability-weighted model and its
identity with the standard SMC for a one-hot mu."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smcimm.control import SMCConfig, mixed_model, smc_control, smc_imm_control
from smcimm.io.matrices import load_matrices

MATRICES = load_matrices()
CONFIG = SMCConfig(
    MATRICES.sliding_surface,
    MATRICES.F_tilde_max,
    MATRICES.G_tilde_max,
    u_max=1000.0,
    v_max=np.full(3, 3e-3),
    epsilon=0.01,
)
R_MODES = MATRICES.n_modes

finite = st.floats(-1e3, 1e3, allow_nan=False)
vector3 = st.lists(finite, min_size=3, max_size=3).map(np.array)
probabilities = (
    st.lists(st.floats(0.0, 1.0), min_size=R_MODES, max_size=R_MODES)
    .filter(lambda p: sum(p) > 1e-3)
    .map(lambda p: np.array(p) / sum(p))
)


@settings(max_examples=200, deadline=None)
@given(mu=probabilities)
def test_mixed_model_is_the_weighted_sum(mu):
    F_mu, G_mu = mixed_model(mu, MATRICES.F, MATRICES.G)
    assert F_mu.shape == (3, 3) and G_mu.shape == (3,)
    F_sum = sum(mu[i] * MATRICES.F[i] for i in range(R_MODES))
    G_sum = sum(mu[i] * MATRICES.G[i] for i in range(R_MODES))
    np.testing.assert_allclose(F_mu, F_sum, rtol=1e-14, atol=1e-14 * np.abs(MATRICES.F).max())
    np.testing.assert_allclose(G_mu, G_sum, rtol=1e-14, atol=1e-16)


@pytest.mark.parametrize("i", range(R_MODES))
def test_mixed_model_one_hot_is_exactly_that_mode(i):
    F_mu, G_mu = mixed_model(np.eye(R_MODES)[i], MATRICES.F, MATRICES.G)
    assert np.array_equal(F_mu, MATRICES.F[i]) and np.array_equal(G_mu, MATRICES.G[i])


@settings(max_examples=300, deadline=None)
@given(i=st.integers(0, R_MODES - 1), y=vector3, xd_k=vector3, step=vector3)
def test_one_hot_mu_reproduces_smc_exactly(i, y, xd_k, step):
    """(4.1)-(4.2) with mu = e_i is (2.5)-(2.6) with (F_i, G_i), bit for bit."""
    xd_next = xd_k + 1e-4 * step
    mu = np.eye(R_MODES)[i]
    u_imm = smc_imm_control(y, xd_k, xd_next, mu, MATRICES.F, MATRICES.G, CONFIG)
    u_smc = smc_control(y, xd_k, xd_next, MATRICES.F[i], MATRICES.G[i], CONFIG)
    assert u_imm == u_smc


@settings(max_examples=200, deadline=None)
@given(mu=probabilities, y=vector3, xd_k=vector3)
def test_general_mu_is_smc_on_the_mixed_model(mu, y, xd_k):
    F_mu, G_mu = mixed_model(mu, MATRICES.F, MATRICES.G)
    u = smc_imm_control(y, xd_k, xd_k, mu, MATRICES.F, MATRICES.G, CONFIG)
    assert u == smc_control(y, xd_k, xd_k, F_mu, G_mu, CONFIG)
    assert math.isfinite(u) and abs(u) <= CONFIG.u_max


def test_weighting_changes_the_input_between_modes():
    """The modes differ: the same state gives different inputs. Where two modes share G (the paper's
    faults change only F), u is affine in mu and a mixed mu lies between the one-hot inputs."""
    if R_MODES == 1:
        pytest.skip("one mode: nothing to weight")
    xd = np.array([0.07, 0.05, 0.0])
    y = xd + [1e-5, 1e-4, 1e-3]
    u = [
        smc_imm_control(y, xd, xd, np.eye(R_MODES)[i], MATRICES.F, MATRICES.G, CONFIG) for i in range(R_MODES)
    ]
    assert len(set(u)) == R_MODES
    if np.array_equal(MATRICES.G[0], MATRICES.G[1]):
        mu_half = 0.5 * (np.eye(R_MODES)[0] + np.eye(R_MODES)[1])
        u_half = smc_imm_control(y, xd, xd, mu_half, MATRICES.F, MATRICES.G, CONFIG)
        assert min(u[0], u[1]) <= u_half <= max(u[0], u[1])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_state_gives_finite_u(bad):
    mu = np.arange(1.0, R_MODES + 1) / np.arange(1.0, R_MODES + 1).sum()
    for index in range(3):
        y = np.array([0.07, 0.0, 0.0])
        y[index] = bad
        u = smc_imm_control(y, y * 0 + 0.07, [0.07, 0, 0], mu, MATRICES.F, MATRICES.G, CONFIG)
        assert math.isfinite(u) and abs(u) <= CONFIG.u_max


def test_synthetic_two_mode_shapes():
    F = np.stack([np.eye(3), 2 * np.eye(3)])
    G = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 3.0]])
    F_mu, G_mu = mixed_model([0.25, 0.75], F, G)
    assert np.array_equal(F_mu, 1.75 * np.eye(3)) and np.array_equal(G_mu, [0.0, 0.0, 2.5])
    config = SMCConfig([1.0, 1.0, 1.0], np.zeros((3, 3)), np.zeros(3), 10.0, np.zeros(3), 0.1)
    y = np.zeros(3)
    # s = 0, psi = epsilon, C x_d,next = 1, C F y = 0, C G = 2.5: u = u_eq = 0.4.
    assert smc_imm_control(y, y, [1.0, 0.0, 0.0], [0.25, 0.75], F, G, config) == pytest.approx(0.4)
