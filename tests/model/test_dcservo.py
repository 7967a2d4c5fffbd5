"""Design checks of the DC servo (``model/dcservo/``): its equations, its Euler step at the chosen T,
the linearisation of every mode, controllability and observability with the encoder and current
sensor, the surface designed from the poles of ``[controller] sliding_poles``, and how far apart the
modes are. The plant is not wired into the chain yet; these tests check its physics and data alone.

The mode changes of ``dcservo.toml`` come in two forms (a bare number multiplies, a table
``{value, unit}`` sets), which today's loader (``model/parameters.py``) does not read: :func:`_mode`
applies them here.
"""

from __future__ import annotations

import math
from pathlib import Path

import control
import numpy as np
import pytest
import sympy
import tomllib

from model.dcservo import equations
from model.eha.equations import FLOAT

PLANT = Path(equations.__file__).resolve().parent
DATA = tomllib.loads((PLANT / "dcservo.toml").read_text(encoding="utf-8"))
SCENARIO = tomllib.loads((PLANT / "scenarios" / "step.toml").read_text(encoding="utf-8"))
NAMES = ("J", "b", "tau_c", "K_t", "K_e", "R", "L")
T = DATA["discretisation"]["sample_time"]["value"]
MODES = tuple(DATA["modes"])
#: H: the rows of the identity for the measured states (angle and current).
STATES = tuple(DATA["states"])
H = np.eye(3)[[STATES.index(name) for name in DATA["measurement"]["measured"]]]


def _mode(name: str, exact: bool = False) -> dict:
    """Parameters of mode ``name`` plus ``T``: floats, or sympy Rationals of the file's decimals
    (``exact``) so that sympy's comparisons are exact."""
    number = (lambda v: sympy.Rational(repr(float(v)))) if exact else float
    p = {k: number(DATA["parameters"][k]["value"]) for k in NAMES}
    for key, change in DATA["modes"][name].items():
        if isinstance(change, dict):
            assert change["unit"] == DATA["parameters"][key]["unit"], (name, key)
            p[key] = number(change["value"])
        else:
            p[key] = p[key] * number(change)
    p["T"] = number(T)
    return p


def _hand_A_B(p: dict) -> tuple:
    """The continuous Jacobians of the servo, derived by hand from its three equations (the Coulomb
    term is constant for omega != 0)."""
    A = [[0, 1, 0], [0, -p["b"] / p["J"], p["K_t"] / p["J"]], [0, -p["K_e"] / p["L"], -p["R"] / p["L"]]]
    B = [[0], [0], [1 / p["L"]]]
    return A, B


def _F_G(name: str) -> tuple[np.ndarray, np.ndarray]:
    """The Euler discretisation ``F = I + T A``, ``G = T B`` of mode ``name`` (floats)."""
    A, B = _hand_A_B(_mode(name))
    return np.eye(3) + T * np.array(A, dtype=float), T * np.array(B, dtype=float)


def _surface(F: np.ndarray, G: np.ndarray, poles: list[float], T: float) -> np.ndarray:
    """C of the sliding surface ``s = C x`` whose sliding dynamics have the poles ``exp(p T)``.

    Regular form (Edwards and Spurgeon, Sliding Mode Control, 1998, section 3.6, discrete form):
    an orthogonal ``Tr`` from the QR factorisation of G with ``Tr G = [0; g2]``; in ``z = Tr x`` the
    sliding motion on ``s = 0`` is ``z1_{k+1} = (F11 - F12 K) z1`` with ``z2 = -K z1``, K placed by
    ``control.place`` on (F11, F12). Then ``C = [K, 1] Tr``, scaled so that its last entry is 1 (the
    scale does not change the surface).
    """
    n = F.shape[0]
    q, _ = np.linalg.qr(G, mode="complete")
    Tr = np.flipud(q.T)  # rows of Q^T reversed: G's direction last
    Fr = Tr @ F @ Tr.T
    K = control.place(Fr[: n - 1, : n - 1], Fr[: n - 1, n - 1 :], np.exp(np.asarray(poles) * T))
    C = np.hstack([K.ravel(), [1.0]]) @ Tr
    return C / C[-1]


def _sliding_eigenvalues(F: np.ndarray, G: np.ndarray, C: np.ndarray) -> np.ndarray:
    """The n - 1 eigenvalues of the motion on ``s = 0`` under the equivalent control: those of
    ``(I - G (C G)^-1 C) F`` without the one at 0 (the direction that leaves the surface)."""
    Feq = (np.eye(F.shape[0]) - G @ C[None, :] / (C @ G).item()) @ F
    eigenvalues = np.linalg.eigvals(Feq)
    return np.sort_complex(np.delete(eigenvalues, np.argmin(np.abs(eigenvalues))))


def test_the_data_names_three_states_one_input_and_every_mode_parameter():
    assert STATES == ("angle", "speed", "current")
    assert list(DATA["input"]) == ["voltage"]
    assert DATA["discretisation"]["method"] == "euler"
    assert MODES[0] == "normal" and set(MODES) == {"normal", "bearing_friction", "winding_resistance"}
    for mode in MODES:
        assert set(DATA["modes"][mode]) <= set(NAMES)
    for name in NAMES:
        entry = DATA["parameters"][name]
        low, high = entry["plausible"]
        assert low <= entry["value"] <= high, name
    assert [f["mode"] for f in SCENARIO["faults"]][:3] == list(MODES)
    assert SCENARIO["time"]["steps"] * T == pytest.approx(SCENARIO["faults"][-1]["end"], rel=1e-12)
    amplitude = SCENARIO["trajectory"]["offset_rad"] + SCENARIO["trajectory"]["amplitude_rad"]
    assert amplitude < math.pi


def test_the_steady_state_speed_at_constant_voltage_is_the_analytic_one():
    """tau_c = 0, constant V: omega_ss = K_t V / (R b + K_t K_e), exactly (sympy) and in floats."""
    p = {k: sympy.Symbol(k, positive=True) for k in NAMES}
    V, omega, i = sympy.symbols("V omega i")
    f = equations.derivatives([0, omega, i], V, {**p, "tau_c": 0}, sympy)
    solution = sympy.solve(f[1:], [omega, i], dict=True)
    assert len(solution) == 1
    expected = p["K_t"] * V / (p["R"] * p["b"] + p["K_t"] * p["K_e"])
    assert sympy.simplify(solution[0][omega] - expected) == 0
    # The same with the file's values in floats: the derivatives vanish at the analytic point, to
    # rounding (relative 1e-12 of the terms that cancel, K_t i / J ~ 1e2 rad/s^2 and V / L ~ 2e4 A/s).
    q = {**_mode("normal"), "tau_c": 0.0}
    V = 24.0
    omega_ss = q["K_t"] * V / (q["R"] * q["b"] + q["K_t"] * q["K_e"])
    i_ss = (V - q["K_e"] * omega_ss) / q["R"]
    f = equations.derivatives([0.0, omega_ss, i_ss], V, q, FLOAT)
    assert f[0] == omega_ss
    assert abs(f[1]) <= 1e-12 * q["K_t"] * abs(i_ss) / q["J"]
    assert abs(f[2]) <= 1e-12 * V / q["L"]
    assert omega_ss == pytest.approx(598.13, rel=1e-4)  # the no-load speed dcservo.toml quotes


def _rk4(x: np.ndarray, u: float, p: dict, h: float, n: int) -> np.ndarray:
    def f(y):
        return np.array(equations.derivatives(list(y), u, p, FLOAT))

    for _ in range(n):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.parametrize("mode", MODES)
def test_the_euler_step_at_T_follows_a_fine_rk4_over_10_ms(mode):
    """A 12 V step from (0, 100 rad/s, 0.5 A), the speed positive throughout (no sign switch): the
    Euler step at T against RK4 at T / 100 (whose own error is ~1e-10 here), every sample of 10 ms.

    Bound: the largest error of each state is below 3 % of the largest value that state takes.
    The step excites the electrical pole (-967 1/s; -1478 1/s with R x 1.5) fully, the worst case for
    Euler: its per-step error on that mode is (lambda T)^2 / 2 ~ 0.5 % (1 % with R x 1.5), and the
    current's error (2.0 % nominal, 2.8 % with R x 1.5) is the sum of these over the transient; angle
    and speed stay within 0.2 %. Stability: |1 + lambda T| < 1 for
    every eigenvalue lambda of A (checked below) holds with a 20x margin (13x with R x 1.5).
    """
    p = _mode(mode)
    A, _ = _hand_A_B(p)
    assert np.all(np.abs(1.0 + T * np.linalg.eigvals(np.array(A, dtype=float))) <= 1.0)
    x0 = np.array([0.0, 100.0, 0.5])
    euler, fine = [x0], [x0]
    for _ in range(100):
        euler.append(np.array(equations.step(list(euler[-1]), 12.0, p, FLOAT)))
        fine.append(_rk4(fine[-1], 12.0, p, T / 100, 100))
    euler, fine = np.array(euler), np.array(fine)
    assert np.all(fine[:, 1] > 0)
    relative = np.max(np.abs(euler - fine), axis=0) / np.max(np.abs(fine), axis=0)
    assert np.all(relative < 0.03), relative


@pytest.mark.parametrize("mode", MODES)
def test_the_sympy_jacobian_of_each_mode_is_the_hand_derived_one_exactly(mode):
    """The Jacobians of ``step`` at the operating point, in exact rationals, equal F = I + T A and
    G = T B from :func:`_hand_A_B`; the continuous ones equal A, B. The sign term's derivative
    (2 DiracDelta(omega)) vanishes at omega != 0."""
    p = _mode(mode, exact=True)
    x = sympy.symbols("theta omega i", real=True)  # real: d sign(omega) / d omega = 2 DiracDelta(omega)
    u = sympy.Symbol("V", real=True)
    point = {s: sympy.Rational(repr(float(v))) for s, v in zip(x, DATA["linearisation"]["operating_point"])}
    assert point[x[1]] != 0
    f = sympy.Matrix(equations.derivatives(list(x), u, p, sympy))
    step = sympy.Matrix(equations.step(list(x), u, p, sympy))
    A, B = (sympy.Matrix(m) for m in _hand_A_B(p))
    assert f.jacobian(x).subs(point) == A
    assert f.jacobian([u]).subs(point) == B
    assert step.jacobian(x).subs(point) == sympy.eye(3) + p["T"] * A
    assert step.jacobian([u]).subs(point) == p["T"] * B


@pytest.mark.parametrize("mode", MODES)
def test_each_mode_is_controllable_and_observable_from_angle_and_current(mode):
    """Ranks of python-control's ctrb(F, G) and obsv(F, H) with numpy's default tolerance
    (3 eps sigma_max ~ 1e-16). The smallest singular values, ~3e-7 of ctrb (sigma_max 0.16: T^2 K_t
    / (J L) of the angle's row) and ~6e-3 of obsv, are 1e9 and more above it, so the ranks are not
    an artefact of rounding; the ratios are asserted too."""
    F, G = _F_G(mode)
    for matrix, floor in ((control.ctrb(F, G), 1e-6), (control.obsv(F, H), 1e-3)):
        assert np.linalg.matrix_rank(matrix) == 3
        sigma = np.linalg.svd(matrix, compute_uv=False)
        assert sigma[-1] / sigma[0] > floor, sigma


def test_the_surface_from_the_poles_gives_them_and_C_G_is_nonzero_in_every_mode():
    """C from ``[controller] sliding_poles`` on the nominal (F, G); the motion on s = 0 under the
    equivalent control has the eigenvalues exp(p T) (to 1e-9: place's and eig's rounding on
    eigenvalues ~0.97, a conditioning of the 2 x 2 sliding matrix of a few); C G != 0 in every mode.
    The winding fault leaves the sliding dynamics unchanged (R and L enter only the current's row,
    which s = 0 eliminates); the bearing fault moves them by 9e-5 (below 1e-4; ~0.9 rad/s of the
    continuous poles: the 3e-5 change of F's speed entry, amplified by the two close eigenvalues)."""
    poles = DATA["controller"]["sliding_poles"]
    assert len(poles) == 2 and all(p < 0 for p in poles)
    F, G = _F_G("normal")
    C = _surface(F, G, poles, T)
    wanted = np.sort_complex(np.exp(np.asarray(poles, dtype=complex) * T))
    assert np.allclose(_sliding_eigenvalues(F, G, C), wanted, rtol=0, atol=1e-9)
    # The surface dcservo.toml quotes, C = [73.15 A/rad, 0.6168 A s/rad, 1]. The same poles placed on
    # the continuous form (i = -k1 theta - k2 omega: s^2 + (b/J + K_t k2/J) s + K_t k1/J) give
    # k1 = p1 p2 J / K_t = 75, k2 = (-(p1 + p2) - b/J) J / K_t = 0.6249: within 3 %, the difference of
    # exp(p T) and Euler's 1 + p T over the sliding motion.
    assert C == pytest.approx([73.152, 0.61682, 1.0], rel=1e-4)
    q = _mode("normal")
    k1, k2 = (
        poles[0] * poles[1] * q["J"] / q["K_t"],
        (-(poles[0] + poles[1]) - q["b"] / q["J"]) * q["J"] / q["K_t"],
    )
    assert C[:2] == pytest.approx([k1, k2], rel=0.03)
    for mode in MODES:
        Fm, Gm = _F_G(mode)
        assert abs((C @ Gm).item()) >= 0.1 * T / _mode("normal")["L"], mode  # C G = T / L here, 0.1
        moved = np.max(np.abs(_sliding_eigenvalues(Fm, Gm, C) - wanted))
        assert moved < (1e-9 if mode == "winding_resistance" else 1e-4), (mode, moved)


def _mode_separation() -> dict[str, tuple[float, float]]:
    """Per fault mode: the largest relative elementwise difference of F from the nominal F (over the
    non-zero entries of the nominal F), and of A = (F - I) / T from the nominal A."""
    F0, _ = _F_G("normal")
    A0 = (F0 - np.eye(3)) / T
    result = {}
    for mode in MODES[1:]:
        F, _ = _F_G(mode)
        A = (F - np.eye(3)) / T
        result[mode] = (
            float(np.max(np.abs(F - F0)[F0 != 0] / np.abs(F0[F0 != 0]))),
            float(np.max(np.abs(A - A0)[A0 != 0] / np.abs(A0[A0 != 0]))),
        )
    return result


def test_how_far_apart_the_modes_are():
    """The numbers docs/dcservo.md quotes. Winding fault: F's current-current entry 1 - T R / L moves
    from 0.9 to 0.85 (5.6 %; A's -R/L by 50 %). Bearing fault: F's speed-speed entry 1 - T b / J moves
    by 3 T b / J = 3e-5 (A's -b/J by 300 %): in (F, G) the two models differ by 3e-5, and the
    tripled Coulomb torque (1e-3 to 3e-3 N m) is in the affine sign term, outside (F, G). Relative
    tolerance 1e-9: these are differences of numbers ~1, rounding is ~1e-16 of them."""
    separation = _mode_separation()
    p = _mode("normal")
    assert separation["winding_resistance"] == pytest.approx(
        (0.5 * T * p["R"] / p["L"] / (1 - T * p["R"] / p["L"]), 0.5), rel=1e-9
    )
    assert separation["bearing_friction"] == pytest.approx(
        (3 * T * p["b"] / p["J"] / (1 - T * p["b"] / p["J"]), 3.0), rel=1e-9
    )
    assert separation["winding_resistance"][0] == pytest.approx(0.0556, abs=1e-4)
    assert separation["bearing_friction"][0] == pytest.approx(3.0e-5, rel=1e-3)
    # The Coulomb jump the bearing fault adds to the speed per step: T (3 tau_c - tau_c) / J [rad/s].
    added = equations.coulomb_bound(_mode("bearing_friction")) - equations.coulomb_bound(p)
    assert added == pytest.approx(4.0e-3, rel=1e-9)


def test_the_poles_and_time_constants_the_toml_quotes():
    """The figures of dcservo.toml's comments and docs/dcservo.md: the continuous poles (nominal
    0, -33.2, -966.9 1/s; winding fault 0, -21.7, -1478.4 1/s), the Euler pole of the electrical mode
    against exp(lambda T), and the mechanical time constant. Relative 1e-3: the figures are printed to
    three or four digits."""
    poles = {}
    for mode in ("normal", "winding_resistance"):
        A, _ = _hand_A_B(_mode(mode))
        poles[mode] = np.sort(np.linalg.eigvals(np.array(A, dtype=float)).real)
    assert poles["normal"] == pytest.approx([-966.9, -33.20, 0.0], rel=1e-3, abs=1e-9)
    assert poles["winding_resistance"] == pytest.approx([-1478.4, -21.75, 0.0], rel=1e-3, abs=1e-9)
    fast = poles["normal"][0]
    assert 1 + fast * T == pytest.approx(0.9033, rel=1e-4)
    assert math.exp(fast * T) == pytest.approx(0.9078, rel=1e-4)
    assert 2 / abs(fast) == pytest.approx(2.07e-3, rel=1e-3)
    assert 2 / abs(poles["winding_resistance"][0]) == pytest.approx(1.35e-3, rel=1e-2)
    p = _mode("normal")
    assert p["J"] * p["R"] / (p["K_t"] * p["K_e"]) == pytest.approx(31.25e-3, rel=1e-12)
    assert p["L"] / p["R"] == pytest.approx(10 * T, rel=1e-12)
    assert _mode("winding_resistance")["L"] / _mode("winding_resistance")["R"] == pytest.approx(
        6.67 * T, rel=1e-3
    )
