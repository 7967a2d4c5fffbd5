"""Run-time audit of the sliding condition: the realised lumped uncertainty C w_k against the gain.

The law (2.5)-(2.10) (SMC) or (4.1)-(4.2) (SMC-IMM) drives the sliding variable by

    s_{k+1} = s_k - K_c,k sat(s_k / psi_k) - C w_k,      K_c,k = gamma_k + 2 epsilon,  psi_k = gamma_k + epsilon,

(``codegen.certificate`` derives it and splits C w_k into its terms; ``docs/stability.md`` proves that
|C w_k| <= gamma_k makes |s| fall by 2 epsilon per step outside the layer |s| <= psi and keeps it
inside once there). Everything here is recomputed from what a run records (y, x_d, mu and the
tuning), so the audit of ``metrics.json`` can be checked against ``timeseries.npz``.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from smcimm.metrics import CONTROLLERS

__all__ = ["law_quantities", "controller_matrices", "realised_uncertainty", "sliding_audit", "run_quantities"]


def law_quantities(y: np.ndarray, xd_k: np.ndarray, xd_next: np.ndarray, F_hat: np.ndarray, G_hat: np.ndarray,
                   sliding_surface: np.ndarray, F_tilde_max: np.ndarray, G_tilde_max: np.ndarray,
                   u_max: float, v_max: np.ndarray, epsilon: float) -> dict[str, np.ndarray]:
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

    Returns
    -------
    dict of ndarray (N,)
        ``s`` (2.3), ``gamma`` (the uncertainty bound the gain claims: (2.10) minus epsilon), ``psi``
        (2.10), ``K_c`` (2.9), ``sat`` (2.8), ``u_law`` ((2.5) before the input saturation) [rad/s].
    """
    C = np.asarray(sliding_surface, dtype=float)
    e = xd_k - y
    s = e @ C
    C_Ft = C @ F_tilde_max
    gamma = np.abs(e) @ C_Ft + np.abs(xd_k) @ C_Ft + float(C @ G_tilde_max) * u_max + float(C @ v_max)
    psi = gamma + epsilon
    K_c = psi + epsilon
    sat = np.clip(s / psi, -1.0, 1.0)
    CF = np.einsum("j,...jk->...k", C, F_hat)
    CG = np.einsum("j,...j->...", C, G_hat)
    u_law = (xd_next @ C - np.einsum("...k,...k->...", CF, y) - s + K_c * sat) / CG
    return {"s": s, "gamma": gamma, "psi": psi, "K_c": K_c, "sat": sat, "u_law": u_law}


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


def run_quantities(timeseries: Mapping[str, np.ndarray], controller: str, tuning: Mapping[str, Any]
                   ) -> dict[str, np.ndarray]:
    """:func:`law_quantities` of one controller of a recorded run (``timeseries.npz`` keys).

    The law acts on y_k = z_k (the measurement; every component valid in the recorded runs that this
    accepts) or, for ``controller_input = "estimate"``, on the recorded ``smc_imm_y``.

    Parameters
    ----------
    timeseries : mapping
        Needs ``xd`` (N, 3) and ``xd_next`` (N, 3) or ``xd_final`` (3,); ``<controller>_z`` or
        ``<controller>_y``; ``imm_F``, ``imm_G``; for SMC-IMM ``smc_imm_mu``.
    tuning : mapping
        ``sliding_surface, F_tilde_max, G_tilde_max, u_max, v_max, epsilon``.
    """
    y = np.asarray(timeseries.get(f"{controller}_y", timeseries[f"{controller}_z"]), dtype=float)
    xd = np.asarray(timeseries["xd"], dtype=float)
    xd_next = np.vstack([xd[1:], np.asarray(timeseries["xd_final"], dtype=float)[None, :]])
    mu = np.asarray(timeseries["smc_imm_mu"], dtype=float) if controller == "smc_imm" else None
    F_hat, G_hat = controller_matrices(np.asarray(timeseries["imm_F"]), np.asarray(timeseries["imm_G"]), mu)
    return law_quantities(y, xd, xd_next, F_hat, G_hat, **{k: tuning[k] for k in (
        "sliding_surface", "F_tilde_max", "G_tilde_max", "u_max", "v_max", "epsilon")})


def _reaching_steps(s: np.ndarray, psi: np.ndarray, switches: np.ndarray) -> list[int | None]:
    """Steps from each switch until |s| <= psi (0 if already inside; None if never before the end)."""
    inside = np.abs(s) <= psi
    result = []
    for k in switches:
        hits = np.flatnonzero(inside[k:])
        result.append(int(hits[0]) if hits.size else None)
    return result


def sliding_audit(timeseries: Mapping[str, np.ndarray], tuning: Mapping[str, Any],
                  mode_names: tuple[str, ...]) -> dict[str, dict]:
    """The sliding audit of one run: per controller and per true mode.

    Returns
    -------
    dict
        ``violation_fraction`` (steps with |C w_k| > gamma_k), ``in_layer_fraction`` (steps after the
        first entry with |s_k| <= psi_k), ``max_excursion`` (max |s_k| / psi_k, after the first entry),
        each ``{controller: {mode: value}}`` (None for a mode with no steps), and ``reaching_steps``
        ``{controller: {mode: [steps after each switch into that mode]}}``.
    """
    modes = np.asarray(timeseries["mode"])
    switches = np.flatnonzero(np.diff(modes)) + 1
    out: dict[str, dict] = {key: {} for key in ("violation_fraction", "in_layer_fraction", "max_excursion",
                                                 "reaching_steps")}
    for controller in CONTROLLERS:
        q = run_quantities(timeseries, controller, tuning)
        violation = np.abs(realised_uncertainty(q)) > q["gamma"][:-1]
        ratio = np.abs(q["s"]) / q["psi"]
        entered = np.flatnonzero(ratio <= 1.0)
        after = np.arange(len(ratio)) >= (entered[0] if entered.size else len(ratio))
        reach = _reaching_steps(q["s"], q["psi"], switches)
        for key in out:
            out[key][controller] = {}
        for i, name in enumerate(mode_names):
            in_mode = modes == i
            steps_w = in_mode[:-1]
            steps_s = in_mode & after
            out["violation_fraction"][controller][name] = float(violation[steps_w].mean()) if steps_w.any() else None
            out["in_layer_fraction"][controller][name] = (float((ratio[steps_s] <= 1.0).mean())
                                                         if steps_s.any() else None)
            out["max_excursion"][controller][name] = float(ratio[steps_s].max()) if steps_s.any() else None
            out["reaching_steps"][controller][name] = [r for k, r in zip(switches, reach) if modes[k] == i]
    return out
