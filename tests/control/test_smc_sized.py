"""The SMC law (2.3)-(2.10) for n = 1..8 states, and for n = 3 bit for bit what the 3-state code gave."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smcimm.control import SMCConfig, mixed_model, smc_control, smc_imm_control
from smcimm.control.smc import _law_3, _law_n, sized_floats
from smcimm.io.matrices import load_matrices
from tests.control.legacy_reference import legacy_smc_law

EPS = np.finfo(float).eps
finite = st.floats(-10.0, 10.0, allow_nan=False)


@st.composite
def laws(draw, n: int | None = None):
    """(config, y, xd_k, xd_next, F, G) for a random n-state plant; C > 0 so every bound is valid."""
    n = draw(st.integers(1, 8)) if n is None else n
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    C = rng.uniform(0.1, 10.0, n)
    G = rng.standard_normal(n)
    G[-1] = np.sign(G[-1] or 1.0) * (abs(G[-1]) + 0.5)
    if abs(C @ G) < 1e-3:  # keep C G away from 0: the law divides by it
        G[-1] += np.sign(C[-1] * G[-1]) * 1.0
    config = SMCConfig(
        sliding_surface=C,
        F_tilde_max=np.abs(rng.standard_normal((n, n))) * draw(st.sampled_from([0.0, 0.01, 1.0])),
        G_tilde_max=np.abs(rng.standard_normal(n)) * 0.01,
        u_max=draw(st.floats(0.5, 100.0)),
        v_max=np.abs(rng.standard_normal(n)) * 1e-3,
        epsilon=draw(st.floats(1e-3, 1.0)),
        gain_offset=draw(st.sampled_from([0.0, 0.5])),
    )
    scale = draw(st.sampled_from([1e-3, 1.0, 10.0]))
    y, xd_k, xd_next = (rng.standard_normal(n) * scale for _ in range(3))
    return config, y, xd_k, xd_next, rng.standard_normal((n, n)), G


def direct_u(config: SMCConfig, y, xd_k, xd_next, F, G) -> tuple[float, float]:
    """(2.3)-(2.10) with numpy vector products, straight from the paper; returns (u, rounding scale)."""
    C, Ft, Gt, v = config.sliding_surface, config.F_tilde_max, config.G_tilde_max, config.v_max
    e = xd_k - y
    s = C @ e  # (2.3)
    CG = C @ G
    u_eq = (C @ xd_next - C @ F @ y) / CG  # (2.6)
    psi = C @ Ft @ np.abs(e) + C @ Ft @ np.abs(xd_k) + C @ Gt * config.u_max + C @ v
    psi += config.gain_offset + config.epsilon  # (2.10)
    K_c = psi + config.epsilon  # (2.9)
    sat = np.clip(s / psi, -1.0, 1.0)  # (2.8)
    u = float(np.clip(u_eq - s / CG + K_c * sat / CG, -config.u_max, config.u_max))  # (2.5)
    scale = (np.abs(C) @ np.abs(xd_next) + np.abs(C) @ np.abs(F) @ np.abs(y) + np.abs(C) @ np.abs(e)) / abs(
        CG
    )
    return u, float(scale + K_c / abs(CG) + abs(u_eq))


@settings(max_examples=400, deadline=None)
@given(case=laws())
def test_law_matches_the_direct_formula_for_any_n(case):
    """smc_control against the numpy formula for n = 1..8. The two sum the dot products in different
    orders (left to right here, pairwise or BLAS in numpy): each of the <= n + n^2 products and sums
    is exact to eps relative, so the results differ by at most a few n eps times the sum of the
    magnitudes of the terms (8 n eps, the scale returned by direct_u); clipping is continuous."""
    config, y, xd_k, xd_next, F, G = case
    u = smc_control(y, xd_k, xd_next, F, G, config)
    expected, scale = direct_u(config, y, xd_k, xd_next, F, G)
    n = config.n_states
    assert abs(u) <= config.u_max
    assert abs(u - expected) <= 8 * n * EPS * scale


@settings(max_examples=300, deadline=None)
@given(case=laws(n=3))
def test_written_out_n3_form_is_the_loop_bit_for_bit(case):
    """The unrolled n = 3 form performs the same operations as the general loop."""
    config, y, xd_k, xd_next, F, G = case
    y, xd_k, xd_next = (v.tolist() for v in (y, xd_k, xd_next))
    a = _law_3(y, xd_k, xd_next, F, G, config)
    b = _law_n(y, xd_k, xd_next, F, G, config)
    assert np.array(a[0]).tobytes() == np.array(b[0]).tobytes()
    assert np.array(a[1:]).tobytes() == np.array(b[1:]).tobytes()


def _legacy(config: SMCConfig, y, xd_k, xd_next, F, G) -> float:
    return legacy_smc_law(
        y,
        xd_k,
        xd_next,
        F,
        G,
        config.sliding_surface,
        config.F_tilde_max,
        config.G_tilde_max,
        config.u_max,
        config.v_max,
        config.epsilon,
        config.gain_offset,
    )


@settings(max_examples=300, deadline=None)
@given(case=laws(n=3), weights=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3))
def test_n3_law_is_bit_identical_to_the_3_state_code(case, weights):
    """smc_control and smc_imm_control for n = 3 equal the frozen 3-state law byte for byte (the
    EHA's reference results must not change)."""
    config, y, xd_k, xd_next, F, G = case
    u = smc_control(y, xd_k, xd_next, F, G, config)
    assert np.float64(u).tobytes() == np.float64(_legacy(config, y, xd_k, xd_next, F, G)).tobytes()
    m = load_matrices()
    mu = np.array(weights[: m.n_modes]) + 1e-3
    mu /= mu.sum()
    u = smc_imm_control(y, xd_k, xd_next, mu, m.F, m.G, config)
    F_mu = (mu @ m.F.reshape(m.n_modes, 9)).reshape(3, 3)  # the 3-state mixed_model
    expected = _legacy(config, y, xd_k, xd_next, F_mu, mu @ m.G)
    assert np.float64(u).tobytes() == np.float64(expected).tobytes()


@settings(max_examples=100, deadline=None)
@given(case=laws(), weights=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=8))
def test_one_hot_mu_reproduces_the_mode_law_for_any_n(case, weights):
    """SMC-IMM with a one-hot mu is the standard SMC of that mode, bit for bit, for any n and r."""
    config, y, xd_k, xd_next, F, G = case
    r = len(weights)
    Fs, Gs = np.stack([F * (1 + 0.1 * j) for j in range(r)]), np.stack([G] * r)
    i = int(np.argmax(weights))
    F_mu, G_mu = mixed_model(np.eye(r)[i], Fs, Gs)
    assert F_mu.tobytes() == Fs[i].tobytes() and G_mu.tobytes() == Gs[i].tobytes()
    u = smc_imm_control(y, xd_k, xd_next, np.eye(r)[i], Fs, Gs, config)
    assert u == smc_control(y, xd_k, xd_next, Fs[i], Gs[i], config)


@pytest.mark.parametrize("n", range(1, 9))
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_state_gives_finite_saturated_u(n, bad):
    config, y, xd_k, xd_next, F, G = _fixed(n)
    y = y.copy()
    y[n - 1] = bad
    with np.errstate(invalid="ignore"):
        u = smc_control(y, xd_k, xd_next, F, G, config)
    assert np.isfinite(u) and abs(u) <= config.u_max


def _fixed(n: int):
    C = np.arange(1.0, n + 1.0)
    config = SMCConfig(C, 0.01 * np.ones((n, n)), 0.01 * np.ones(n), 10.0, 1e-3 * np.ones(n), 0.1)
    rng = np.random.default_rng(n)
    return (
        config,
        rng.standard_normal(n),
        rng.standard_normal(n),
        rng.standard_normal(n),
        0.9 * np.eye(n),
        np.ones(n),
    )


def test_vectors_of_the_wrong_size_are_rejected():
    config, y, xd_k, xd_next, F, G = _fixed(4)
    with pytest.raises(ValueError, match=r"y: expected shape \(4,\)"):
        smc_control(y[:3], xd_k, xd_next, F, G, config)
    with pytest.raises(ValueError, match=r"xd_next: expected shape \(4,\)"):
        smc_control(y, xd_k, np.zeros(5), F, G, config)
    with pytest.raises(ValueError, match=r"F, G: expected shapes \(4, 4\) and \(4,\)"):
        smc_control(y, xd_k, xd_next, np.eye(3), G, config)
    with pytest.raises(ValueError, match=r"F: expected shape \(r, 4, 4\)"):
        smc_imm_control(y, xd_k, xd_next, [1.0], np.eye(3)[None], G[None, :3], config)
    with pytest.raises(ValueError, match=r"xd_k: expected shape \(4,\)"):
        sized_floats(3.0, "xd_k", config)
