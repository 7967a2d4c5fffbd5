"""Discrete sliding mode controller of Section 2 (Misawa's law with the variable gain of [14]).

Plain-numpy reference of the SMC step (2.3)-(2.10) of the paper, for a plant of n states
(1 <= n <= 8) and one input. For the paper's EHA the state is x = [position m, velocity m/s,
acceleration m/s^2] and the input u is the pump speed [rad/s].

Conventions
-----------
* Tracking error ``e_k = x_{d,k} - y_k`` (paper, text above (2.3)): the controller acts on the
  (held) measurement or estimate ``y`` of the n states, never on the true state. With every state
  measured (H = I) ``y`` is the held measurement; with partial measurement (m < n, or any H other
  than I) it is a state estimate: the IMM's combined estimate (3.9) for the SMC-IMM, the nominal
  mode's Kalman filter (:mod:`smcimm.control.kalman`) for the standard SMC.
* ``v_max`` is a bound on ``|y_k - x_k|`` elementwise, one entry per state (length n): how far the
  state the law acts on may be from the true state. With H = I that is the measurement noise
  amplitude (the paper's meaning); with partial measurement it must bound the estimation error of
  the filter that supplies ``y``, which is the plant's responsibility to give. It enters (2.10)
  only through ``C v_max``, the bound on ``|C (y - x)|``.
* The uncertainty bound ``gamma`` of (2.2) is not a constant here: (2.9)-(2.10) replace it by a
  state-dependent bound, so ``psi`` (boundary-layer thickness) and ``K_c`` (switching gain) are
  recomputed every step with ``K_c = psi + epsilon`` (the same sum with 2 epsilon instead of 1).
* The controller never returns NaN: a NaN result of (2.5) is mapped to 0, then the input is
  saturated to ``[-u_max, u_max]``. This is the only non-finite guard in the law itself; non-finite
  *measurements* are handled one level up by :func:`hold_measurement`.
* Measurement validity bound ``z_limit``: a component with ``|z_i| > z_limit`` (default
  :data:`DEFAULT_Z_LIMIT` = 1e6 in SI units, far beyond any EHA state) is treated exactly like a
  non-finite one: held for the controller, and the IMM skips its update and flags the step. The
  bound keeps a finite glitch such as ``z = [1e300, 0, 0]`` out of the IMM's covariances, which it
  would overflow (NaN estimates for good in the compiled step from ~1e100; a LinAlgError or NaN in
  the reference from ~1e154).
* Arithmetic on n-vectors is done on Python floats: one numpy call on a small vector costs more
  than the whole scalar expression, and the experiment calls the law 160,000 times. Sums run left
  to right from the first term (``c1 e1 + c2 e2 + ...``); n = 3 has its own unrolled form of the
  same operations, bit-identical to the loop and faster (it is the paper's case).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "DEFAULT_Z_LIMIT",
    "MAX_STATES",
    "MAX_Z_LIMIT",
    "SMCConfig",
    "boundary_layer",
    "hold_measurement",
    "measurement_valid",
    "sliding_surface",
    "smc_control",
    "z_limit_value",
    "frozen_array",
    "floats",
    "smc_law",
    "sized_floats",
]

#: Largest number of states n accepted: plants of 1 to 8 states, one input.
MAX_STATES = 8

#: Default measurement validity bound [SI units of each state]: |z_i| above it is treated as non-finite.
DEFAULT_Z_LIMIT = 1e6
#: Largest accepted ``z_limit``: glitches up to this size are shown (tests/control/test_robustness.py) to
#: leave both backends finite and recoverable; far above it the covariances' squares overflow float64.
MAX_Z_LIMIT = 1e10


def frozen_array(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Copy ``value`` to a finite, read-only float array of ``shape`` or raise ValueError."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a real array of shape {shape}") from None
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: all entries must be finite")
    array.setflags(write=False)
    return array


def _positive_float(value, name: str) -> float:
    """``value`` as a finite float > 0 or raise ValueError."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a real number, got {value!r}") from None
    if not (np.isfinite(number) and number > 0.0):
        raise ValueError(f"{name}: must be finite and > 0, got {number!r}")
    return number


def z_limit_value(value) -> float:
    """``value`` as a measurement validity bound, ``0 < z_limit <= MAX_Z_LIMIT``, or ValueError."""
    number = _positive_float(value, "z_limit")
    if number > MAX_Z_LIMIT:
        raise ValueError(
            f"z_limit: must be <= {MAX_Z_LIMIT:g} (larger glitches overflow the IMM), got {number!r}"
        )
    return number


def measurement_valid(z_i: float, z_limit: float = DEFAULT_Z_LIMIT) -> bool:
    """True if the measurement component is usable: finite and ``|z_i| <= z_limit``."""
    return math.isfinite(z_i) and abs(z_i) <= z_limit


# eq=False: the fields are arrays, so the generated __eq__/__hash__ would be ambiguous/unhashable;
# configs compare by identity (they are built once per run, never per step).
@dataclass(frozen=True, eq=False)
class SMCConfig:
    """Parameters of the SMC law (2.5)-(2.10); validated once, at construction.

    The number of states n (1..8) is the length of ``sliding_surface``.

    Parameters
    ----------
    sliding_surface : ndarray, shape (n,)
        C of (2.3); the paper's (5.8) uses C = [2500 1/s^2, 100 1/s, 1], so s is in m/s^2.
    F_tilde_max : ndarray, shape (n, n)
        Elementwise bound on the system-matrix uncertainty |F - F_hat| (2.9)-(2.10), >= 0.
    G_tilde_max : ndarray, shape (n,)
        Elementwise bound on the input-matrix uncertainty |G - G_hat| [state units per input unit], >= 0.
    u_max : float
        Maximum allowable input [input units, rad/s for the EHA], > 0; also the saturation limit of
        the output.
    v_max : ndarray, shape (n,)
        Bound on ``|y - x|`` per state, >= 0 [state units]: the measurement noise amplitude with
        H = I, the estimation error of the filter supplying ``y`` otherwise (module notes).
    epsilon : float
        The arbitrary positive constant of (2.7)-(2.10), > 0.
    z_limit : float, default :data:`DEFAULT_Z_LIMIT`
        Measurement validity bound of :func:`hold_measurement`, ``0 < z_limit <= MAX_Z_LIMIT``.
    gain_offset : float, default 0
        Constant added to the bound of (2.9)-(2.10), >= 0: the terms of the certified gain that
        (2.9)-(2.10) lack (docs/stability.md); 0 is the paper's gain.

    Attributes
    ----------
    C_floats : tuple of n float
        C as Python floats (the per-step law runs on floats, module notes).
    C_Ft_floats : tuple of n float
        ``C @ F_tilde_max`` as Python floats.
    psi_const : float
        The error-independent part of psi (2.10): ``C Gt u_max + C v_max + gain_offset + epsilon``.

    Raises
    ------
    ValueError
        On a wrong shape, a non-finite entry, a negative bound, ``u_max <= 0`` or
        ``epsilon <= 0``; these together guarantee ``psi >= epsilon > 0`` for every error.

    Notes
    -----
    The error-independent part of (2.10), ``C Gt u_max + C v_max + epsilon``, and the row vector
    ``C Ft`` are computed here once so that the per-step law costs a few vector products.
    """

    sliding_surface: np.ndarray
    F_tilde_max: np.ndarray
    G_tilde_max: np.ndarray
    u_max: float
    v_max: np.ndarray
    epsilon: float
    z_limit: float = DEFAULT_Z_LIMIT
    gain_offset: float = 0.0
    C_floats: tuple = field(init=False, repr=False)  # C as Python floats
    C_Ft_floats: tuple = field(init=False, repr=False)  # C @ F_tilde_max as Python floats
    psi_const: float = field(init=False, repr=False)  # C Gt u_max + C v_max + gain_offset + epsilon

    def __post_init__(self) -> None:
        put = object.__setattr__  # frozen dataclass: the normalised values are set once, here
        C = frozen_array(self.sliding_surface, "sliding_surface", np.shape(self.sliding_surface))
        n = C.shape[0] if C.ndim == 1 else 0
        if not (1 <= n <= MAX_STATES):
            raise ValueError(
                f"sliding_surface: expected shape (n,) with 1 <= n <= {MAX_STATES}, got {C.shape}"
            )
        Ft = frozen_array(self.F_tilde_max, "F_tilde_max", (n, n))
        Gt = frozen_array(self.G_tilde_max, "G_tilde_max", (n,))
        v_max = frozen_array(self.v_max, "v_max", (n,))
        for name, bound in (("F_tilde_max", Ft), ("G_tilde_max", Gt), ("v_max", v_max)):
            if np.any(bound < 0.0):
                raise ValueError(f"{name}: uncertainty/noise bounds must be >= 0 elementwise")
        u_max = _positive_float(self.u_max, "u_max")
        epsilon = _positive_float(self.epsilon, "epsilon")
        C_Ft = C @ Ft
        C_Gt, C_v = float(C @ Gt), float(C @ v_max)
        # psi of (2.10) must stay >= epsilon for every e and x_d, otherwise sat(s/psi) and the
        # gain K_c = psi + epsilon lose their meaning; with C of mixed sign this can fail.
        if np.any(C_Ft < 0.0) or C_Gt < 0.0 or C_v < 0.0:
            raise ValueError(
                "sliding_surface: C @ F_tilde_max, C @ G_tilde_max and C @ v_max "
                "must be >= 0 so that psi >= epsilon > 0"
            )
        gain_offset = float(self.gain_offset)
        if not (math.isfinite(gain_offset) and gain_offset >= 0.0):
            raise ValueError(f"gain_offset: must be finite and >= 0, got {self.gain_offset!r}")
        psi_const = C_Gt * u_max + C_v + gain_offset + epsilon
        for name, value in (
            ("sliding_surface", C),
            ("F_tilde_max", Ft),
            ("G_tilde_max", Gt),
            ("u_max", u_max),
            ("v_max", v_max),
            ("epsilon", epsilon),
            ("z_limit", z_limit_value(self.z_limit)),
            ("gain_offset", gain_offset),
            ("C_floats", tuple(C.tolist())),
            ("C_Ft_floats", tuple(C_Ft.tolist())),
            ("psi_const", psi_const),
        ):
            put(self, name, value)

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return len(self.C_floats)


def _dot(a, b) -> float:
    """``a_1 b_1 + a_2 b_2 + ...`` on floats, summed left to right from the first term.

    The same operations as the written-out ``a1 * b1 + a2 * b2 + a3 * b3`` (``sum`` would start from
    0, turning a -0.0 result into +0.0, and ``math.sumprod`` uses extended precision).
    """
    total = a[0] * b[0]
    for i in range(1, len(a)):
        total += a[i] * b[i]
    return total


def sliding_surface(error, C) -> float:
    """Sliding variable ``s_k = C e_k`` of (2.3).

    Parameters
    ----------
    error : array_like, shape (n,)
        Tracking error ``e_k = x_{d,k} - y_k`` [state units].
    C : array_like, shape (n,)
        Sliding surface parameter vector.

    Returns
    -------
    float
        s_k (NaN/inf propagate; the law maps a NaN output to 0).
    """
    c, e = floats(C), floats(error)
    if len(c) != len(e) or not c:
        raise ValueError(f"error: expected {len(c)} entries (one per state, as C), got {len(e)}")
    return _dot(c, e)


def boundary_layer(error, xd_k, config: SMCConfig) -> float:
    """Boundary-layer thickness ``psi`` of (2.10).

    ``psi = C Ft |e_k| + C Ft |x_{d,k}| + C Gt u_max + C v_max + epsilon`` (|.| elementwise).

    Parameters
    ----------
    error : array_like, shape (n,)
        Tracking error e_k [state units].
    xd_k : array_like, shape (n,)
        Desired state x_{d,k} [state units].
    config : SMCConfig

    Returns
    -------
    float
        psi >= epsilon > 0 for finite inputs (guaranteed by :class:`SMCConfig` validation).
    """
    return _psi(sized_floats(error, "error", config), sized_floats(xd_k, "xd_k", config), config)


def floats(v) -> list[float]:
    """A vector as a list of Python floats (see the module notes)."""
    return np.asarray(v, dtype=float).tolist()


def sized_floats(v, name: str, config: SMCConfig) -> list[float]:
    """``v`` as n Python floats, or ValueError naming ``name`` (a wrong length would be cut by zip)."""
    values = np.asarray(v, dtype=float).tolist()
    if not isinstance(values, list) or len(values) != len(config.C_floats):
        raise ValueError(f"{name}: expected shape ({len(config.C_floats)},), got {np.shape(v)}")
    return values


def _psi(e: list[float], xd: list[float], config: SMCConfig) -> float:
    """psi of (2.10) on float lists (C Ft and the error-independent terms precomputed)."""
    k = config.C_Ft_floats
    if len(k) == 3:  # the paper's case, written out (module notes)
        k1, k2, k3 = k
        return (
            (k1 * abs(e[0]) + k2 * abs(e[1]) + k3 * abs(e[2]))
            + (k1 * abs(xd[0]) + k2 * abs(xd[1]) + k3 * abs(xd[2]))
            + config.psi_const
        )
    return (_dot(k, [abs(v) for v in e]) + _dot(k, [abs(v) for v in xd])) + config.psi_const


def _law_3(y, xd_k, xd_next, F_hat: np.ndarray, G_hat: np.ndarray, config: SMCConfig):
    """(2.3), C G and (2.6) for n = 3, written out: returns (e, s, CG, u_eq)."""
    c1, c2, c3 = config.C_floats
    e = [xd_k[0] - y[0], xd_k[1] - y[1], xd_k[2] - y[2]]
    s = c1 * e[0] + c2 * e[1] + c3 * e[2]  # (2.3)
    (f11, f12, f13), (f21, f22, f23), (f31, f32, f33) = F_hat.tolist()
    g1, g2, g3 = G_hat.tolist()
    CG = c1 * g1 + c2 * g2 + c3 * g3
    if not (math.isfinite(CG) and CG != 0.0):
        return e, s, CG, None
    y1, y2, y3 = y
    CFy = (
        c1 * (f11 * y1 + f12 * y2 + f13 * y3)
        + c2 * (f21 * y1 + f22 * y2 + f23 * y3)
        + c3 * (f31 * y1 + f32 * y2 + f33 * y3)
    )  # C (F_hat y)
    u_eq = ((c1 * xd_next[0] + c2 * xd_next[1] + c3 * xd_next[2]) - CFy) / CG  # (2.6)
    return e, s, CG, u_eq


def _law_n(y, xd_k, xd_next, F_hat: np.ndarray, G_hat: np.ndarray, config: SMCConfig):
    """(2.3), C G and (2.6) for any n, in the order of :func:`_law_3`: returns (e, s, CG, u_eq)."""
    C = config.C_floats
    e = [a - b for a, b in zip(xd_k, y, strict=True)]
    s = _dot(C, e)  # (2.3)
    CG = _dot(C, G_hat.tolist())
    if not (math.isfinite(CG) and CG != 0.0):
        return e, s, CG, None
    CFy = _dot(C, [_dot(row, y) for row in F_hat.tolist()])  # C (F_hat y)
    u_eq = (_dot(C, xd_next) - CFy) / CG  # (2.6)
    return e, s, CG, u_eq


def smc_law(
    y: list[float],
    xd_k: list[float],
    xd_next: list[float],
    F_hat: np.ndarray,
    G_hat: np.ndarray,
    config: SMCConfig,
) -> float:
    """The law (2.5)-(2.10) for a given model (F_hat (n, n), G_hat (n,)); shared by SMC and SMC-IMM.

    ``y``, ``xd_k``, ``xd_next`` are lists of n floats; see :func:`smc_control` for their meaning.
    """
    law = _law_3 if len(config.C_floats) == 3 else _law_n
    e, s, CG, u_eq = law(y, xd_k, xd_next, F_hat, G_hat, config)
    if u_eq is None:
        raise ValueError(f"C @ G_hat = {CG!r}: the SMC law (2.5)-(2.6) needs a finite, nonzero C G")
    psi = _psi(e, xd_k, config)  # (2.10)
    K_c = psi + config.epsilon  # (2.9) = (2.10) + epsilon
    sat = min(max(s / psi, -1.0), 1.0)  # (2.8); NaN stays NaN
    u = u_eq - s / CG + K_c * sat / CG  # (2.5)
    if u != u:  # NaN -> 0
        u = 0.0
    return min(max(u, -config.u_max), config.u_max)  # input saturation


def smc_control(y, xd_k, xd_next, F, G, config: SMCConfig) -> float:
    """Standard SMC input ``u_k`` of (2.5)-(2.10) for one model (F_hat, G_hat).

    Parameters
    ----------
    y : array_like, shape (n,)
        State the controller acts on: the held measurement (H = I) or a state estimate (the nominal
        mode's Kalman filter, :mod:`smcimm.control.kalman`, with partial measurement) [state units].
    xd_k : array_like, shape (n,)
        Desired state x_{d,k}.
    xd_next : array_like, shape (n,)
        Desired state x_{d,k+1} (used by the equivalent control (2.6)).
    F : array_like, shape (n, n)
        Model system matrix F_hat (the nominal mode's F_1 for the standard SMC).
    G : array_like, shape (n,)
        Model input matrix G_hat [state units per input unit].
    config : SMCConfig

    Returns
    -------
    float
        u_k [input units], finite and within ``[-u_max, u_max]``; a NaN result of the law is 0
        (non-finite ``y``/``xd`` give 0 or +-u_max, never NaN).

    Raises
    ------
    ValueError
        If ``C @ G`` is zero or not finite (a model error, not a runtime condition), or a vector or
        matrix is not sized n.
    """
    F, G = np.asarray(F, dtype=float), np.asarray(G, dtype=float)
    n = len(config.C_floats)
    if F.shape != (n, n) or G.shape != (n,):
        raise ValueError(f"F, G: expected shapes ({n}, {n}) and ({n},), got {F.shape} and {G.shape}")
    return smc_law(
        sized_floats(y, "y", config),
        sized_floats(xd_k, "xd_k", config),
        sized_floats(xd_next, "xd_next", config),
        F,
        G,
        config,
    )


def hold_measurement(z, y_hold, z_limit: float = DEFAULT_Z_LIMIT) -> np.ndarray:
    """Elementwise hold of invalid measurement components (non-finite or beyond ``z_limit``).

    ``y_i = z_i`` if ``z_i`` is finite and ``|z_i| <= z_limit`` (:func:`measurement_valid`), else
    ``y_hold_i``. The caller then sets ``y_hold = y``.

    Parameters
    ----------
    z : array_like, shape (m,)
        Measurement z_k [measurement units]; may contain NaN, +-inf or absurd finite values.
    y_hold : array_like, shape (m,)
        Last held value (initially the initial estimate x0_est; with H = I, m = n).
    z_limit : float, default :data:`DEFAULT_Z_LIMIT`
        Validity bound (``SMCConfig.z_limit``).

    Returns
    -------
    ndarray, shape (m,)
        A new array y; finite wherever ``z`` or ``y_hold`` is finite.
    """
    held = np.asarray(y_hold, dtype=float).tolist()
    return np.array(
        [
            z_i if measurement_valid(z_i, z_limit) else h_i
            for z_i, h_i in zip(np.asarray(z, dtype=float).tolist(), held, strict=True)
        ]
    )
