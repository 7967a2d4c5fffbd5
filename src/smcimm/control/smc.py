"""Discrete sliding mode controller of Section 2 (Misawa's law with the variable gain of [14]).

Plain-numpy reference of the SMC step (2.3)-(2.10) of the paper. The state is
x = [position m, velocity m/s, acceleration m/s^2] and the input u is the pump speed [rad/s].

Conventions
-----------
* Tracking error ``e_k = x_{d,k} - y_k`` (paper, text above (2.3)): the controller acts on the
  (held) measurement or estimate ``y``, never on the true state.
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
* Arithmetic on 3-vectors is done on Python floats: one numpy call on a 3-vector costs more than
  the whole scalar expression, and the experiment calls the law 160,000 times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "DEFAULT_Z_LIMIT",
    "MAX_Z_LIMIT",
    "SMCConfig",
    "boundary_layer",
    "hold_measurement",
    "measurement_valid",
    "sliding_surface",
    "smc_control",
    "z_limit_value",
    "frozen_array",
    "floats3",
    "smc_law",
]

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

    Parameters
    ----------
    sliding_surface : ndarray, shape (3,)
        C of (2.3); the paper's (5.8) uses C = [2500 1/s^2, 100 1/s, 1], so s is in m/s^2.
    F_tilde_max : ndarray, shape (3, 3)
        Elementwise bound on the system-matrix uncertainty |F - F_hat| (2.9)-(2.10), >= 0.
    G_tilde_max : ndarray, shape (3,)
        Elementwise bound on the input-matrix uncertainty |G - G_hat| [state units per rad/s], >= 0.
    u_max : float
        Maximum allowable input [rad/s], > 0; also the saturation limit of the output.
    v_max : ndarray, shape (3,)
        Maximum noise amplitude per state [m, m/s, m/s^2], >= 0.
    epsilon : float
        The arbitrary positive constant of (2.7)-(2.10), > 0.
    z_limit : float, default :data:`DEFAULT_Z_LIMIT`
        Measurement validity bound of :func:`hold_measurement`, ``0 < z_limit <= MAX_Z_LIMIT``.
    gain_offset : float, default 0
        Constant added to the bound of (2.9)-(2.10), >= 0: the terms of the certified gain that
        (2.9)-(2.10) lack (docs/stability.md); 0 is the paper's gain.

    Attributes
    ----------
    C_floats : tuple of 3 float
        C as Python floats (the per-step law runs on floats, module notes).
    C_Ft_floats : tuple of 3 float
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
        C = frozen_array(self.sliding_surface, "sliding_surface", (3,))
        Ft = frozen_array(self.F_tilde_max, "F_tilde_max", (3, 3))
        Gt = frozen_array(self.G_tilde_max, "G_tilde_max", (3,))
        v_max = frozen_array(self.v_max, "v_max", (3,))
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


def sliding_surface(error, C) -> float:
    """Sliding variable ``s_k = C e_k`` of (2.3).

    Parameters
    ----------
    error : array_like, shape (3,)
        Tracking error ``e_k = x_{d,k} - y_k`` [m, m/s, m/s^2].
    C : array_like, shape (3,)
        Sliding surface parameter vector.

    Returns
    -------
    float
        s_k (NaN/inf propagate; the law maps a NaN output to 0).
    """
    c1, c2, c3 = floats3(C)
    e1, e2, e3 = floats3(error)
    return c1 * e1 + c2 * e2 + c3 * e3


def boundary_layer(error, xd_k, config: SMCConfig) -> float:
    """Boundary-layer thickness ``psi`` of (2.10).

    ``psi = C Ft |e_k| + C Ft |x_{d,k}| + C Gt u_max + C v_max + epsilon`` (|.| elementwise).

    Parameters
    ----------
    error : array_like, shape (3,)
        Tracking error e_k [m, m/s, m/s^2].
    xd_k : array_like, shape (3,)
        Desired state x_{d,k} [m, m/s, m/s^2].
    config : SMCConfig

    Returns
    -------
    float
        psi >= epsilon > 0 for finite inputs (guaranteed by :class:`SMCConfig` validation).
    """
    return _psi(floats3(error), floats3(xd_k), config)


def floats3(v) -> list[float]:
    """A 3-vector as a list of Python floats (see the module notes)."""
    return np.asarray(v, dtype=float).tolist()


def _psi(e: list[float], xd: list[float], config: SMCConfig) -> float:
    """psi of (2.10) on float lists (C Ft and the error-independent terms precomputed)."""
    k1, k2, k3 = config.C_Ft_floats
    return (
        (k1 * abs(e[0]) + k2 * abs(e[1]) + k3 * abs(e[2]))
        + (k1 * abs(xd[0]) + k2 * abs(xd[1]) + k3 * abs(xd[2]))
        + config.psi_const
    )


def smc_law(
    y: list[float],
    xd_k: list[float],
    xd_next: list[float],
    F_hat: np.ndarray,
    G_hat: np.ndarray,
    config: SMCConfig,
) -> float:
    """The law (2.5)-(2.10) for a given model (F_hat (3, 3), G_hat (3,)); shared by SMC and SMC-IMM.

    ``y``, ``xd_k``, ``xd_next`` are float lists; see :func:`smc_control` for their meaning.
    """
    c1, c2, c3 = config.C_floats
    e = [xd_k[0] - y[0], xd_k[1] - y[1], xd_k[2] - y[2]]
    s = c1 * e[0] + c2 * e[1] + c3 * e[2]  # (2.3)
    (f11, f12, f13), (f21, f22, f23), (f31, f32, f33) = F_hat.tolist()
    g1, g2, g3 = G_hat.tolist()
    CG = c1 * g1 + c2 * g2 + c3 * g3
    if not (math.isfinite(CG) and CG != 0.0):
        raise ValueError(f"C @ G_hat = {CG!r}: the SMC law (2.5)-(2.6) needs a finite, nonzero C G")
    y1, y2, y3 = y
    CFy = (
        c1 * (f11 * y1 + f12 * y2 + f13 * y3)
        + c2 * (f21 * y1 + f22 * y2 + f23 * y3)
        + c3 * (f31 * y1 + f32 * y2 + f33 * y3)
    )  # C (F_hat y)
    u_eq = ((c1 * xd_next[0] + c2 * xd_next[1] + c3 * xd_next[2]) - CFy) / CG  # (2.6)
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
    y : array_like, shape (3,)
        State the controller acts on (held measurement or estimate) [m, m/s, m/s^2].
    xd_k : array_like, shape (3,)
        Desired state x_{d,k}.
    xd_next : array_like, shape (3,)
        Desired state x_{d,k+1} (used by the equivalent control (2.6)).
    F : array_like, shape (3, 3)
        Model system matrix F_hat (the nominal mode's F_1 for the standard SMC).
    G : array_like, shape (3,)
        Model input matrix G_hat [state units per rad/s].
    config : SMCConfig

    Returns
    -------
    float
        u_k [rad/s], finite and within ``[-u_max, u_max]``; a NaN result of the law is 0
        (non-finite ``y``/``xd`` give 0 or +-u_max, never NaN).

    Raises
    ------
    ValueError
        If ``C @ G`` is zero or not finite (a model error, not a runtime condition).
    """
    return smc_law(
        floats3(y),
        floats3(xd_k),
        floats3(xd_next),
        np.asarray(F, dtype=float),
        np.asarray(G, dtype=float),
        config,
    )


def hold_measurement(z, y_hold, z_limit: float = DEFAULT_Z_LIMIT) -> np.ndarray:
    """Elementwise hold of invalid measurement components (non-finite or beyond ``z_limit``).

    ``y_i = z_i`` if ``z_i`` is finite and ``|z_i| <= z_limit`` (:func:`measurement_valid`), else
    ``y_hold_i``. The caller then sets ``y_hold = y``.

    Parameters
    ----------
    z : array_like, shape (3,)
        Measurement z_k [m, m/s, m/s^2]; may contain NaN, +-inf or absurd finite values.
    y_hold : array_like, shape (3,)
        Last held value (initially the initial estimate x0_est).
    z_limit : float, default :data:`DEFAULT_Z_LIMIT`
        Validity bound (``SMCConfig.z_limit``).

    Returns
    -------
    ndarray, shape (3,)
        A new array y; finite wherever ``z`` or ``y_hold`` is finite.
    """
    held = np.asarray(y_hold, dtype=float).tolist()
    return np.array(
        [
            z_i if measurement_valid(z_i, z_limit) else h_i
            for z_i, h_i in zip(np.asarray(z, dtype=float).tolist(), held)
        ]
    )
