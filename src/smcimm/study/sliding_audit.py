"""Run-time audit of the sliding condition: the realised lumped uncertainty C w_k against the gain.

The law (2.5)-(2.10) (SMC) or (4.1)-(4.2) (SMC-IMM) drives the sliding variable by

    s_{k+1} = s_k - K_c,k sat(s_k / psi_k) - C w_k,
    K_c,k = gamma_k + 2 epsilon,  psi_k = gamma_k + epsilon,

(``codegen.design.certificate`` derives it and splits C w_k into its terms; ``docs/stability.md`` proves that
|C w_k| <= gamma_k makes |s| fall by 2 epsilon per step outside the layer |s| <= psi and keeps it
inside once there). Everything here is recomputed from what a run records (y, x_d, mu and the
tuning), so the audit of ``metrics.json`` can be checked against ``timeseries.npz``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from smcimm.study.record import MappingRecord

if TYPE_CHECKING:
    from smcimm.study.timeseries import Timeseries

__all__ = [
    "CONTROLLERS",
    "HOLD_LIMIT",
    "PROCESS_NOISE_SIGMAS",
    "certified_bounds",
    "gain_terms",
    "trajectory_gain",
    "law_quantities",
    "controller_matrices",
    "realised_uncertainty",
    "held_measurement",
    "hold_limit_of",
    "tuning_of",
    "run_quantities",
    "sliding_audit",
    "aggregate_sliding",
    "format_sliding_summary",
]


#: Timeseries prefixes of the two controllers (``smcimm.study.metrics`` uses the same, from here).
CONTROLLERS = ("smc", "smc_imm")
#: Validity bound of the held measurement the audit recomputes for a timeseries that does not record
#: its run's (``tuning_z_limit``): the scenarios' default ``z_limit``.
HOLD_LIMIT = 1e6
#: Process-noise multiple of sigma in the certified gain: |C w^p| <= 3 sigma with probability 99.73 % per
#: step.
PROCESS_NOISE_SIGMAS = 3.0


def certified_bounds(
    F: np.ndarray,
    G: np.ndarray,
    sliding_surface: np.ndarray,
    v_max: np.ndarray,
    coulomb_max: float,
    process_sigma: float,
) -> tuple[np.ndarray, np.ndarray, float]:
    """The corrected sufficient gain of docs/stability.md, in the law's form (F~, G~, offset).

    gamma* = C F* (|e| + |x_d|) + C G* u_max + C v_max + offset, with F* = max_{i,j} |F_i - F_j|,
    G* = max_{i,j} |G_i - G_j| (elementwise over pairs of modes) and
    offset = C F* v_max + max_i |C F_i| v_max + (|C| - C) v_max + |C_3| coulomb_max + 3 process_sigma.

    Parameters
    ----------
    F, G : ndarray, shapes (r, 3, 3), (r, 3)
        The controller's mode models.
    sliding_surface : ndarray, shape (3,)
    v_max : ndarray, shape (3,)
        Measurement-error bound per state.
    coulomb_max : float
        Largest |c(x)| of the sign(x2) term over the modes [m/s^2].
    process_sigma : float
        Standard deviation of C w^p_k (``noise_scale * sqrt(C Q C^T)``).

    Returns
    -------
    F_star : ndarray (3, 3)
    G_star : ndarray (3,)
    offset : float
    """
    C = np.asarray(sliding_surface, dtype=float)
    F, G, v_max = np.asarray(F, dtype=float), np.asarray(G, dtype=float), np.asarray(v_max, dtype=float)
    F_star = np.max(np.abs(F[:, None] - F[None, :]), axis=(0, 1))
    G_star = np.max(np.abs(G[:, None] - G[None, :]), axis=(0, 1))
    noise_at_k = np.max(np.abs(np.einsum("j,ijk->ik", C, F)), axis=0) @ v_max
    offset = (
        float(C @ F_star @ v_max)
        + float(noise_at_k)
        + float((np.abs(C) - C) @ v_max)
        + abs(float(C[2])) * float(coulomb_max)
        + PROCESS_NOISE_SIGMAS * float(process_sigma)
    )
    return F_star, G_star, offset


def _dot3(a: np.ndarray, b) -> np.ndarray:
    """a_0 b_0 + a_1 b_1 + a_2 b_2 over the last axis of ``a``, left to right (an order every machine and
    the measured C rollout share, unlike a BLAS product's)."""
    return a[..., 0] * b[0] + a[..., 1] * b[1] + a[..., 2] * b[2]


def gain_terms(
    sliding_surface: np.ndarray,
    F_tilde_max: np.ndarray,
    G_tilde_max: np.ndarray,
    u_max: float,
    v_max: np.ndarray,
) -> tuple[np.ndarray, float, float]:
    """The run-constant parts of gamma_k (2.10): C F~ (3,), (C G~) u_max and C v_max, left-to-right sums."""
    C, Ft = np.asarray(sliding_surface, dtype=float), np.asarray(F_tilde_max, dtype=float)
    C_Ft = np.array([C[0] * Ft[0, j] + C[1] * Ft[1, j] + C[2] * Ft[2, j] for j in range(3)])
    gain_u = float(_dot3(np.asarray(G_tilde_max, dtype=float), C)) * float(u_max)
    return C_Ft, gain_u, float(_dot3(np.asarray(v_max, dtype=float), C))


def trajectory_gain(
    xd_k: np.ndarray,
    sliding_surface: np.ndarray,
    F_tilde_max: np.ndarray,
    G_tilde_max: np.ndarray,
    u_max: float,
    v_max: np.ndarray,
    gain_offset: float = 0.0,
) -> np.ndarray:
    """The part of gamma_k (2.10) that does not depend on the measurement, per step:
    ``|x_{d,k}| . C F~ + (C G~) u_max + C v_max + offset``, summed left to right (shape of ``xd_k`` without
    its last axis)."""
    C_Ft, gain_u, gain_v = gain_terms(sliding_surface, F_tilde_max, G_tilde_max, u_max, v_max)
    return _dot3(np.abs(xd_k), C_Ft) + gain_u + gain_v + gain_offset


def _sliding_quantities(
    y: np.ndarray,
    xd_k: np.ndarray,
    sliding_surface: np.ndarray,
    F_tilde_max: np.ndarray,
    G_tilde_max: np.ndarray,
    u_max: float,
    v_max: np.ndarray,
    epsilon: float,
    gain_offset: float = 0.0,
    gain: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """s, gamma, psi, K_c, sat of :func:`law_quantities` (what the audit needs: no model); ``gain``:
    :func:`trajectory_gain` of ``xd_k`` if already computed."""
    C = np.asarray(sliding_surface, dtype=float)
    C_Ft = gain_terms(C, F_tilde_max, G_tilde_max, u_max, v_max)[0]
    if gain is None:
        gain = trajectory_gain(xd_k, C, F_tilde_max, G_tilde_max, u_max, v_max, gain_offset)
    e = xd_k - y
    s = _dot3(e, C)
    gamma = _dot3(np.abs(e), C_Ft) + gain
    psi = gamma + epsilon
    K_c = psi + epsilon
    return {"s": s, "gamma": gamma, "psi": psi, "K_c": K_c, "sat": np.clip(s / psi, -1.0, 1.0)}


def law_quantities(
    y: np.ndarray,
    xd_k: np.ndarray,
    xd_next: np.ndarray,
    F_hat: np.ndarray,
    G_hat: np.ndarray,
    sliding_surface: np.ndarray,
    F_tilde_max: np.ndarray,
    G_tilde_max: np.ndarray,
    u_max: float,
    v_max: np.ndarray,
    epsilon: float,
    gain_offset: float = 0.0,
) -> dict[str, np.ndarray]:
    """The law's intermediate quantities for every step, vectorised.

    Parameters
    ----------
    y, xd_k, xd_next : ndarray, shape (N, 3)
        What the law acts on, x_{d,k} and x_{d,k+1} [m, m/s, m/s^2].
    F_hat : ndarray, shape (N, 3, 3) or (3, 3)
        Model used at each step (F_1, or F_mu of Section 4).
    G_hat : ndarray, shape (N, 3) or (3,)
    sliding_surface, F_tilde_max, G_tilde_max, u_max, v_max, epsilon
        The tuning of (2.9)-(2.10).
    gain_offset : float, default 0
        Added to the bound (the certified gain, :func:`certified_bounds`).

    Returns
    -------
    dict of ndarray (N,)
        ``s`` (2.3), ``gamma`` (the uncertainty bound the gain claims: (2.10) minus epsilon), ``psi``
        (2.10), ``K_c`` (2.9), ``sat`` (2.8), ``u_law`` ((2.5) before the input saturation) [rad/s].
        The products with C and C F~ are left-to-right sums (:func:`gain_terms`) and gamma is
        ``|e_k| . C F~ + trajectory_gain``: the order of the measured C rollout's audit
        (``smcimm.study.metrics_in_c``).
    """
    q = _sliding_quantities(
        y, xd_k, sliding_surface, F_tilde_max, G_tilde_max, u_max, v_max, epsilon, gain_offset
    )
    C = np.asarray(sliding_surface, dtype=float)
    CF = np.einsum("j,...jk->...k", C, F_hat)
    CG = np.einsum("j,...j->...", C, G_hat)
    q["u_law"] = (xd_next @ C - np.einsum("...k,...k->...", CF, y) - q["s"] + q["K_c"] * q["sat"]) / CG
    return q


def controller_matrices(F: np.ndarray, G: np.ndarray, mu: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The model each step's law used: F_1, G_1 (``mu`` None: standard SMC) or F_mu, G_mu per step.

    Returns
    -------
    F_hat : ndarray, shape (3, 3) or (N, 3, 3)
    G_hat : ndarray, shape (3,) or (N, 3)
    """
    if mu is None:
        return np.asarray(F[0], dtype=float), np.asarray(G[0], dtype=float)
    return np.einsum("ki,ijl->kjl", mu, F), mu @ G


def realised_uncertainty(q: Mapping[str, np.ndarray]) -> np.ndarray:
    """C w_k = s_k - K_c,k sat_k - s_{k+1}, k = 0..N-2 (the recursion solved for the uncertainty)."""
    return q["s"][:-1] - q["K_c"][:-1] * q["sat"][:-1] - q["s"][1:]


def held_measurement(z: np.ndarray, initial: np.ndarray, z_limit: float = HOLD_LIMIT) -> np.ndarray:
    """y_k of the law: z_k where valid (finite, ``|z_i| <= z_limit``), else the last valid value
    (``initial`` before the first), component by component, as ``smcimm.control.hold_measurement``."""
    z = np.asarray(z, dtype=float)
    valid = np.abs(z) <= z_limit  # False for NaN and inf
    if valid.all():
        return z.copy()
    steps = np.arange(len(z))[:, None]
    last = np.maximum.accumulate(np.where(valid, steps, -1), axis=0)
    held = np.take_along_axis(z, np.maximum(last, 0), axis=0)
    return np.where(last >= 0, held, np.asarray(initial, dtype=float)[None, :])


def hold_limit_of(timeseries: Mapping[str, np.ndarray]) -> float:
    """The run's measurement validity bound ``z_limit`` (``tuning_z_limit``; :data:`HOLD_LIMIT` for a
    timeseries written without it)."""
    return float(timeseries.get("tuning_z_limit", HOLD_LIMIT))


def tuning_of(timeseries: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The law's tuning recorded in a timeseries (``tuning_*`` keys of ``smcimm.sim.simulate.simulate``)."""
    return {
        "sliding_surface": np.asarray(timeseries["tuning_sliding_surface"], dtype=float),
        "F_tilde_max": np.asarray(timeseries["tuning_F_tilde_max"], dtype=float),
        "G_tilde_max": np.asarray(timeseries["tuning_G_tilde_max"], dtype=float),
        "u_max": float(timeseries["tuning_u_max"]),
        "v_max": np.asarray(timeseries["tuning_v_max"], dtype=float),
        "epsilon": float(timeseries["tuning_epsilon"]),
        "gain_offset": float(timeseries.get("tuning_gain_offset", 0.0)),
    }


def run_quantities(
    timeseries: Timeseries, controller: str, law_input: bool = True
) -> dict[str, np.ndarray] | None:
    """:func:`law_quantities` of one controller of a recorded run (a run, or ``timeseries.npz`` loaded).

    The law acts on the held measurement y_k (:func:`held_measurement` of ``<controller>_z``, from the
    initial estimate ``imm_x0``, with the run's validity bound, :func:`hold_limit_of`). Returns None for the
    SMC-IMM acting on the IMM estimate (``tuning_use_estimate``), which a run does not record. ``law_input``
    False: without ``u_law`` (the audit needs no model).
    """
    if controller == "smc_imm" and float(timeseries.tuning_use_estimate) > 0.5:
        return None
    y = held_measurement(timeseries.log(controller).z, timeseries.imm_x0, hold_limit_of(timeseries))
    xd = np.asarray(timeseries.xd, dtype=float)
    if not law_input:
        return _sliding_quantities(y, xd, **tuning_of(timeseries))
    xd_next = np.vstack([xd[1:], np.asarray(timeseries.xd_final, dtype=float)[None, :]])
    mu = np.asarray(timeseries.smc_imm_mu, dtype=float) if controller == "smc_imm" else None
    F_hat, G_hat = controller_matrices(np.asarray(timeseries.imm_F), np.asarray(timeseries.imm_G), mu)
    return law_quantities(y, xd, xd_next, F_hat, G_hat, **tuning_of(timeseries))


def _reaching_steps(s: np.ndarray, psi: np.ndarray, switches: np.ndarray) -> list[int | None]:
    """Steps from each switch until |s| <= psi (0 if already inside; None if never before the end)."""
    inside = np.abs(s) <= psi
    result = []
    for k in switches:
        hits = np.flatnonzero(inside[k:])
        result.append(int(hits[0]) if hits.size else None)
    return result


@dataclass(frozen=True, eq=False)
class SlidingAudit(MappingRecord):
    """The sliding audit of a run (:func:`sliding_audit`) or over seeds (:func:`aggregate_sliding`).

    Each attribute is ``{controller: {mode or "all": value}}``, a controller None where its law's
    input is not recorded, a value None for a mode with no steps (see :func:`sliding_audit`).

    Attributes
    ----------
    violation_fraction, in_layer_fraction, max_excursion : Mapping
        Fractions of steps, and max |s_k| / psi_k.
    reaching_steps : Mapping
        ``{controller: {mode: [steps per switch into the mode, None if never]}}`` (no "all").
    """

    violation_fraction: Mapping[str, Mapping[str, float | None] | None]
    in_layer_fraction: Mapping[str, Mapping[str, float | None] | None]
    max_excursion: Mapping[str, Mapping[str, float | None] | None]
    reaching_steps: Mapping[str, Mapping[str, list[int | None]] | None]


def sliding_audit(timeseries: Timeseries, mode_names: tuple[str, ...]) -> SlidingAudit:
    """The sliding audit of one run: per controller and per true mode.

    Returns
    -------
    SlidingAudit
        ``violation_fraction`` (steps with |C w_k| > gamma_k), ``in_layer_fraction`` (steps after the
        first entry with |s_k| <= psi_k), ``max_excursion`` (max |s_k| / psi_k, after the first entry),
        each ``{controller: {mode: value, "all": value over every step}}`` (None for a mode with no
        steps), and ``reaching_steps`` ``{controller: {mode: [steps from each switch into that mode until
        |s_k| <= psi_k; None if never]}}``. A controller whose law input is not recorded
        (:func:`run_quantities` None) has None in place of its dicts.
    """
    modes = np.asarray(timeseries.mode)
    switches = np.flatnonzero(np.diff(modes)) + 1
    out: dict[str, dict] = {
        key: {} for key in ("violation_fraction", "in_layer_fraction", "max_excursion", "reaching_steps")
    }
    for controller in CONTROLLERS:
        q = run_quantities(timeseries, controller, law_input=False)
        if q is None:
            for key in out:
                out[key][controller] = None
            continue
        violation = np.abs(realised_uncertainty(q)) > q["gamma"][:-1]
        ratio = np.abs(q["s"]) / q["psi"]
        entered = np.flatnonzero(ratio <= 1.0)
        after = np.arange(len(ratio)) >= (entered[0] if entered.size else len(ratio))
        reach = _reaching_steps(q["s"], q["psi"], switches)
        for key in out:
            out[key][controller] = {}
        for i, name in [*enumerate(mode_names), (None, "all")]:
            in_mode = modes == i if i is not None else np.ones(len(modes), dtype=bool)
            steps_w = in_mode[:-1]
            steps_s = in_mode & after
            out["violation_fraction"][controller][name] = (
                float(violation[steps_w].mean()) if steps_w.any() else None
            )
            out["in_layer_fraction"][controller][name] = (
                float((ratio[steps_s] <= 1.0).mean()) if steps_s.any() else None
            )
            out["max_excursion"][controller][name] = float(ratio[steps_s].max()) if steps_s.any() else None
            if i is not None:
                out["reaching_steps"][controller][name] = [
                    r for k, r in zip(switches, reach) if modes[k] == i
                ]
    return SlidingAudit(**out)


def _combine(values: list, how) -> Any:
    if any(v is None for v in values):
        return None
    return float(how(values))


def aggregate_sliding(audits: list[SlidingAudit]) -> SlidingAudit:
    """:func:`sliding_audit` over seeds: mean violation and in-layer fractions, max excursion, and per
    switch the largest reaching time (None if some seed never reached the layer)."""
    first = audits[0]
    out: dict[str, dict] = {}
    for key, how in (
        ("violation_fraction", np.mean),
        ("in_layer_fraction", np.mean),
        ("max_excursion", np.max),
    ):
        out[key] = {
            c: None
            if first[key][c] is None
            else {m: _combine([a[key][c][m] for a in audits], how) for m in first[key][c]}
            for c in first[key]
        }
    reach = first["reaching_steps"]
    out["reaching_steps"] = {
        c: None
        if reach[c] is None
        else {
            m: [
                None
                if any(a["reaching_steps"][c][m][j] is None for a in audits)
                else int(max(a["reaching_steps"][c][m][j] for a in audits))
                for j in range(len(reach[c][m]))
            ]
            for m in reach[c]
        }
        for c in reach
    }
    return SlidingAudit(**out)


def format_sliding_summary(sliding: SlidingAudit) -> str:
    """Lines for the ``reproduce`` summary: per controller and true mode, the audit's numbers."""
    lines = [
        "sliding condition (docs/stability.md): |C w_k| > gamma_k / in layer |s_k| <= psi_k / "
        "max |s_k|/psi_k / steps to reach the layer after switches into the mode"
    ]
    for controller, label in zip(CONTROLLERS, ("SMC", "SMC-IMM")):
        if sliding.violation_fraction[controller] is None:
            lines.append(f"  {label}: not audited (the law's input is the unrecorded IMM estimate)")
            continue
        for mode, violation in sliding.violation_fraction[controller].items():
            if violation is None:
                continue
            layer = sliding.in_layer_fraction[controller][mode]
            excursion = sliding.max_excursion[controller][mode]
            reach = sliding.reaching_steps[controller].get(mode, "-")
            lines.append(
                f"  {label:<8}{mode:<10} violated {100 * violation:6.2f} %   in layer "
                f"{'-' if layer is None else f'{100 * layer:6.2f} %'}   max excursion "
                f"{'-' if excursion is None else f'{excursion:6.3g}'}   reaching {reach}"
            )
    return "\n".join(lines)
