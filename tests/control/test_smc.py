"""Standard SMC of Section 2 (reference implementation): the law (2.3)-(2.10), its NaN policy,
saturation, measurement hold, and tracking on the exact nominal linear model."""

from __future__ import annotations

import dataclasses
import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from smcimm.control import SMCConfig, boundary_layer, hold_measurement, sliding_surface, smc_control
from smcimm.io.matrices import load_matrices

# A small synthetic model whose numbers are easy to follow by hand.
C = [2.0, 1.0, 0.5]
F = [[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [-0.2, -0.3, 0.9]]
G = [0.0, 0.05, 1.0]
F_TILDE = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.01, 0.02, 0.03]]
G_TILDE = [0.0, 0.0, 0.1]
U_MAX = 100.0
V_MAX = [0.01, 0.02, 0.04]
EPSILON = 0.5


def synthetic_config(**changes) -> SMCConfig:
    values = dict(
        sliding_surface=C, F_tilde_max=F_TILDE, G_tilde_max=G_TILDE, u_max=U_MAX, v_max=V_MAX, epsilon=EPSILON
    )
    values.update(changes)
    return SMCConfig(**values)


def expected_u(y, xd_k, xd_next) -> tuple[float, float]:
    """(2.3)-(2.10) in exact rational arithmetic, written out independently of the module.

    Returns u and s / psi (to tell which case of (2.8) applies)."""
    q = [[Fraction(v) for v in row] for row in (C, G, G_TILDE, V_MAX)]
    c, g, gt, vmax = q
    f = [[Fraction(v) for v in row] for row in F]
    ft = [[Fraction(v) for v in row] for row in F_TILDE]
    y, xd_k, xd_next = ([Fraction(v) for v in vec] for vec in (y, xd_k, xd_next))
    e = [xd_k[i] - y[i] for i in range(3)]
    s = sum(c[i] * e[i] for i in range(3))
    cg = sum(c[i] * g[i] for i in range(3))
    c_ft = [sum(c[i] * ft[i][j] for i in range(3)) for j in range(3)]
    psi = (
        sum(c_ft[j] * abs(e[j]) for j in range(3))
        + sum(c_ft[j] * abs(xd_k[j]) for j in range(3))
        + sum(c[i] * gt[i] for i in range(3)) * Fraction(U_MAX)
        + sum(c[i] * vmax[i] for i in range(3))
        + Fraction(EPSILON)
    )
    k_c = psi + Fraction(EPSILON)
    fy = [sum(f[i][j] * y[j] for j in range(3)) for i in range(3)]
    u_eq = (sum(c[i] * xd_next[i] for i in range(3)) - sum(c[i] * fy[i] for i in range(3))) / cg
    sat = max(min(s / psi, Fraction(1)), Fraction(-1))
    u = u_eq - s / cg + k_c * sat / cg
    return float(max(min(u, Fraction(U_MAX)), Fraction(-U_MAX))), float(s / psi)


# --- configuration --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"sliding_surface": [[1.0, 2.0]]}, "sliding_surface: expected shape"),
        ({"sliding_surface": np.ones(9)}, r"sliding_surface: expected shape \(n,\) with 1 <= n <= 8"),
        ({"sliding_surface": [1.0, 2.0]}, r"F_tilde_max: expected shape \(2, 2\)"),  # sizes disagree
        ({"F_tilde_max": np.zeros(3)}, "F_tilde_max: expected shape"),
        ({"G_tilde_max": [0.0, np.nan, 0.0]}, "G_tilde_max: all entries must be finite"),
        ({"v_max": [0.0, -1e-3, 0.0]}, "v_max: uncertainty/noise bounds must be >= 0"),
        ({"F_tilde_max": -np.eye(3)}, "F_tilde_max: uncertainty/noise bounds must be >= 0"),
        ({"u_max": 0.0}, "u_max: must be finite and > 0"),
        ({"u_max": np.inf}, "u_max: must be finite and > 0"),
        ({"u_max": "fast"}, "u_max: expected a real number"),
        ({"epsilon": -0.1}, "epsilon: must be finite and > 0"),
        ({"sliding_surface": [-1.0, 1.0, 1.0], "F_tilde_max": np.eye(3)}, "psi >= epsilon"),
        ({"sliding_surface": [1.0, 1.0, -1.0]}, "psi >= epsilon"),  # C Gt < 0
        ({"sliding_surface": [[1.0, "a", 1.0]]}, "sliding_surface: expected a real array"),
    ],
)
def test_config_validation(changes, message):
    with pytest.raises(ValueError, match=message):
        synthetic_config(**changes)


def test_config_is_frozen_and_read_only():
    config = synthetic_config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.u_max = 1.0
    with pytest.raises(ValueError):
        config.sliding_surface[0] = 3.0  # stored as a read-only copy
    assert dataclasses.replace(config, epsilon=1.0).epsilon == 1.0  # revalidated, recomputed


# --- the law -------------------------------------------------------------------------------


def test_sliding_surface_and_boundary_layer_by_hand():
    error, xd = [0.1, -0.2, 0.4], [1.0, -2.0, 3.0]
    assert sliding_surface(error, C) == pytest.approx(2 * 0.1 - 0.2 + 0.5 * 0.4, rel=1e-15)
    # C Ft = [0.005, 0.01, 0.015]; C Gt u_max = 0.05 * 100; C v_max = 0.02 + 0.02 + 0.02.
    psi = (0.005 * 0.1 + 0.01 * 0.2 + 0.015 * 0.4) + (0.005 * 1 + 0.01 * 2 + 0.015 * 3) + 5.0 + 0.06 + 0.5
    assert boundary_layer(error, xd, synthetic_config()) == pytest.approx(psi, rel=1e-14)


@pytest.mark.parametrize(
    "y, xd_k, xd_next, branch",
    [
        ([0.10, 0.20, -0.30], [0.12, 0.18, -0.25], [0.13, 0.17, -0.20], 0),  # |s| <= psi: s/psi
        ([0.10, 0.20, -0.30], [3.10, 0.20, -0.30], [3.10, 0.20, -0.30], 1),  # s > psi: sat = +1
        ([0.10, 0.20, -0.30], [-2.9, 0.20, -0.30], [-2.9, 0.20, -0.30], -1),  # s < -psi: sat = -1
    ],
)
def test_single_step_by_hand(y, xd_k, xd_next, branch):
    u, ratio = expected_u(y, xd_k, xd_next)
    assert (branch == 0 and abs(ratio) <= 1) or ratio * branch > 1  # the intended case of (2.8)
    assert abs(u) < U_MAX  # not saturated
    assert smc_control(y, xd_k, xd_next, F, G, synthetic_config()) == pytest.approx(u, rel=1e-12)


def test_single_step_numbers_written_out():
    """One case with every intermediate value written out, as a reviewer would check it."""
    y, xd_k, xd_next = [0.10, 0.20, -0.30], [0.12, 0.18, -0.25], [0.13, 0.17, -0.20]
    e = [0.02, -0.02, 0.05]
    s = 2 * 0.02 - 0.02 + 0.5 * 0.05  # 0.045
    cg = 1.0 * 0.05 + 0.5 * 1.0  # 0.55
    fy = [0.10 + 0.1 * 0.20, 0.20 + 0.1 * -0.30, -0.02 - 0.06 - 0.27]  # F y
    u_eq = ((2 * 0.13 + 0.17 + 0.5 * -0.20) - (2 * fy[0] + fy[1] + 0.5 * fy[2])) / cg
    psi = (
        (0.005 * 0.02 + 0.01 * 0.02 + 0.015 * 0.05)
        + (0.005 * 0.12 + 0.01 * 0.18 + 0.015 * 0.25)
        + 5.0
        + 0.06
        + 0.5
    )
    assert abs(s) < psi
    u = u_eq - s / cg + (psi + 0.5) * (s / psi) / cg
    assert e == pytest.approx([xd_k[i] - y[i] for i in range(3)])
    assert smc_control(y, xd_k, xd_next, F, G, synthetic_config()) == pytest.approx(u, rel=1e-12)


def test_saturation_is_exactly_u_max():
    # s = 0 but the desired state jumps: u_eq = C x_{d,k+1} / (C G) = +-100 / 0.55 > u_max.
    config = synthetic_config()
    y = [0.0, 0.0, 0.0]
    assert smc_control(y, y, [50.0, 0, 0], F, G, config) == U_MAX
    assert smc_control(y, y, [-50.0, 0, 0], F, G, config) == -U_MAX


@pytest.mark.parametrize("index", [0, 1, 2])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", ["y", "xd_k", "xd_next"])
def test_non_finite_inputs_give_finite_u(index, bad, where):
    vectors = {"y": [0.1, 0.2, -0.3], "xd_k": [0.12, 0.18, -0.25], "xd_next": [0.13, 0.17, -0.2]}
    vectors[where][index] = bad
    u = smc_control(vectors["y"], vectors["xd_k"], vectors["xd_next"], F, G, synthetic_config())
    assert math.isfinite(u) and abs(u) <= U_MAX


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)
vector3 = st.lists(finite_or_not, min_size=3, max_size=3)


@settings(max_examples=300, deadline=None)
@given(y=vector3, xd_k=vector3, xd_next=vector3)
def test_output_always_finite_and_saturated(y, xd_k, xd_next):
    u = smc_control(y, xd_k, xd_next, F, G, synthetic_config())
    assert isinstance(u, float) and math.isfinite(u) and abs(u) <= U_MAX


def test_zero_CG_is_a_model_error():
    with pytest.raises(ValueError, match="C @ G_hat"):
        smc_control([0, 0, 0], [1, 0, 0], [1, 0, 0], F, [1.0, -2.0, 0.0], synthetic_config())


# --- measurement hold ------------------------------------------------------------------------


def test_hold_measurement_elementwise():
    held = np.array([1.0, 2.0, 3.0])
    y = hold_measurement([np.nan, 5.0, -np.inf], held)
    assert y.tolist() == [1.0, 5.0, 3.0]
    assert hold_measurement([4.0, 5.0, 6.0], held).tolist() == [4.0, 5.0, 6.0]
    assert hold_measurement([np.inf, np.inf, np.inf], held).tolist() == held.tolist()
    assert held.tolist() == [1.0, 2.0, 3.0]  # inputs untouched, a new array is returned


# --- closed loop on the exact nominal linear model -------------------------------------------


def sine_trajectory(t: np.ndarray, offset=0.071675, amplitude=0.05, period=4.0) -> np.ndarray:
    """x_d = [offset + A sin(w t), its derivative, its second derivative] (spec defaults)."""
    w = 2.0 * np.pi / period
    return np.stack(
        [
            offset + amplitude * np.sin(w * t),
            amplitude * w * np.cos(w * t),
            -amplitude * w * w * np.sin(w * t),
        ],
        axis=1,
    )


def test_tracks_exact_nominal_model_inside_boundary_layer():
    """x_{k+1} = F_1 x + G_1 u, no noise: from a 5 mm initial error, s enters the boundary layer
    within a few steps (each step outside reduces |s| by K_c) and then stays inside (there,
    s_{k+1} = -s_k epsilon / psi exactly for the true model)."""
    m = load_matrices()
    F1, G1 = m.F[0], m.G[0]
    config = SMCConfig(
        m.sliding_surface, m.F_tilde_max, m.G_tilde_max, u_max=1000.0, v_max=np.full(3, 3e-3), epsilon=0.01
    )
    steps = 2000
    xd = sine_trajectory(m.sample_time * np.arange(steps + 1))
    x = xd[0] + [5e-3, 0.0, 0.0]
    inside = []
    for k in range(steps):
        e = xd[k] - x
        inside.append(abs(sliding_surface(e, m.sliding_surface)) <= boundary_layer(e, xd[k], config))
        u = smc_control(x, xd[k], xd[k + 1], F1, G1, config)
        assert abs(u) < 1000.0  # the test stays in the unsaturated regime
        x = F1 @ x + G1 * u
    first = inside.index(True)
    assert first <= 5
    assert all(inside[first:])
    # On the surface C e = 0 the error decays with a double pole at -50 1/s (C = [2500, 100, 1]):
    # after 0.2 s = 10 time constants, 5 mm has become a few micrometres.
    assert abs(xd[steps][0] - x[0]) < 1e-5
