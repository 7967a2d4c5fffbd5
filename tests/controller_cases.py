"""Random controller-step cases and the numpy-reference answers (shared by the controller tests).

Each case is one step input of the SMC / SMC-IMM step Functions: measurement, desired states, IMM
state, previous input, hold vector and tuning. Categories cover the regimes of the step:
generic, saturated input, boundary layer (|s| <= psi), near-zero velocity, non-finite z.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from codegen.design.controller_graph import ControllerConstants, tuning_layout, tuning_size
from smcimm.control import (
    IMMConfig,
    IMMState,
    SMCConfig,
    hold_measurement,
    imm_combine,
    imm_cycle,
    smc_control,
    smc_imm_control,
)

__all__ = [
    "CATEGORIES",
    "Case",
    "default_constants",
    "random_cases",
    "reference_smc_imm",
    "reference_smc",
    "relative_error",
    "columns",
    "IMM_INPUTS",
    "SMC_INPUTS",
    "law_scale",
    "imm_law_scale",
    "output_floor",
]


def default_constants() -> ControllerConstants:
    """The controller constants of the generated matrices (generated/eha_matrices.json)."""
    from smcimm.io.matrices import load_matrices

    return ControllerConstants.from_document(load_matrices())


CATEGORIES = ("generic", "saturated", "boundary_layer", "low_velocity", "non_finite")
IMM_INPUTS = ("z", "xd", "xd_next", "mu", "xs", "Ps", "u_prev", "y_hold", "tuning")
SMC_INPUTS = ("z", "xd", "xd_next", "y_hold", "tuning")


@dataclass(frozen=True, eq=False)
class Case:
    """One step input; ``tuning`` is the packed vector, ``fields`` its named parts."""

    category: str
    z: np.ndarray
    xd: np.ndarray
    xd_next: np.ndarray
    mu: np.ndarray
    xs: np.ndarray
    Ps: np.ndarray
    u_prev: float
    y_hold: np.ndarray
    tuning: np.ndarray
    fields: dict


def _spd(rng, scale: float) -> np.ndarray:
    L = rng.normal(size=(3, 3)) * scale
    M = L @ L.T + np.diag(rng.uniform(0.2, 1.0, 3)) * scale**2
    return 0.5 * (M + M.T)


def _tuning(rng, r: int, category: str) -> tuple[np.ndarray, dict]:
    Pi = rng.uniform(0.0, 1.0, (r, r)) + np.eye(r) * rng.uniform(1.0, 50.0)
    Pi /= Pi.sum(axis=1, keepdims=True)
    fields = {
        "epsilon": rng.uniform(1e-3, 0.1),
        "u_max": rng.uniform(200.0, 2000.0),
        "v_max": rng.uniform(0.0, 5e-3, 3),
        "mu_floor": rng.choice([1e-6, 1e-4, 1e-3]),
        "use_estimate": float(rng.random() < 0.3),
        "z_limit": 1e6,
        "transition": Pi,
        "Q": _spd(rng, 10 ** rng.uniform(-4, -2)),
        "R": _spd(rng, 10 ** rng.uniform(-4, -2)),
    }
    if category == "saturated":
        fields["u_max"] = rng.uniform(1.0, 30.0)
    v = np.zeros(tuning_size(r))
    for name, s in tuning_layout(r).items():
        v[s] = np.ravel(fields[name])
    return v, fields


def _case(rng, model_F: np.ndarray, model_G: np.ndarray, category: str) -> Case:
    r = len(model_F)
    base = np.array([rng.uniform(0.0, 0.14335), rng.uniform(-0.1, 0.1), rng.uniform(-1.0, 1.0)])
    if category == "low_velocity":
        base[1] = rng.choice([0.0, 1e-12, -1e-9, 1e-7])
    # A plausible measurement: the true mode's prediction from the estimate plus noise (u_prev moves
    # the acceleration by up to 14 m/s^2 per step; an inconsistent z would be an outlier of that size).
    u_prev = float(rng.uniform(-1000, 1000))
    true_mode = rng.integers(r)
    z = model_F[true_mode] @ base + model_G[true_mode] * u_prev + rng.normal(size=3) * 1e-3
    xd = z + rng.normal(size=3) * np.array([1e-3, 1e-2, 1e-1])
    tuning, fields = _tuning(rng, r, category)
    if category == "boundary_layer":  # |s| = |C (xd - y)| well inside psi
        xd = z + rng.normal(size=3) * np.array([1e-8, 1e-7, 1e-6])
        fields["use_estimate"] = tuning[tuning_layout(r)["use_estimate"]] = 0.0
    if category == "low_velocity":
        z[1] = rng.choice([0.0, 1e-12, -1e-10])
        xd[1] = rng.choice([0.0, -z[1], 1e-10])
    xd_next = xd + 1e-4 * np.array([xd[1], xd[2], rng.normal() * 5.0])
    mu = rng.dirichlet(np.full(r, rng.choice([0.2, 1.0, 5.0])))
    mu = np.maximum(mu, 1e-6)
    mu /= mu.sum()
    xs = base + rng.normal(size=(r, 3)) * 10 ** rng.uniform(-5, -3)
    Ps = np.stack([_spd(rng, 10 ** rng.uniform(-4, -2)) for _ in range(r)])
    y_hold = z + rng.normal(size=3) * 1e-3
    if category == "non_finite":
        z[rng.random(3) < 0.5] = rng.choice([np.nan, np.inf, -np.inf])
        if np.isfinite(z).all():
            z[rng.integers(3)] = np.nan
    return Case(category, z, xd, xd_next, mu, xs, Ps, u_prev, y_hold, tuning, fields)


def random_cases(n_per_category: int, model: ControllerConstants, seed: int = 0) -> list[Case]:
    """``n_per_category`` cases of each of :data:`CATEGORIES` for the modes of ``model``."""
    rng = np.random.default_rng(seed)
    return [_case(rng, model.F, model.G, c) for c in CATEGORIES for _ in range(n_per_category)]


def _configs(case: Case, model: ControllerConstants) -> tuple[SMCConfig, IMMConfig]:
    f = case.fields
    smc = SMCConfig(
        sliding_surface=model.C,
        F_tilde_max=model.F_tilde_max,
        G_tilde_max=model.G_tilde_max,
        u_max=f["u_max"],
        v_max=f["v_max"],
        epsilon=f["epsilon"],
        z_limit=f["z_limit"],
    )
    imm = IMMConfig(
        F=model.F,
        G=model.G,
        Q=f["Q"],
        R=f["R"],
        transition=f["transition"],
        mu_floor=f["mu_floor"],
        z_limit=f["z_limit"],
    )
    return smc, imm


def reference_smc_imm(case: Case, model: ControllerConstants) -> dict[str, np.ndarray]:
    """The numpy reference's answer for one SMC-IMM step k >= 1."""
    smc, imm = _configs(case, model)
    y = hold_measurement(case.z, case.y_hold, case.fields["z_limit"])
    state, skipped = imm_cycle(
        IMMState(case.mu.copy(), case.xs.copy(), case.Ps.copy()), case.u_prev, case.z, imm
    )
    xhat = imm_combine(state)[0]
    target = xhat if case.fields["use_estimate"] > 0.5 else y
    u = smc_imm_control(target, case.xd, case.xd_next, state.mode_probabilities, model.F, model.G, smc)
    return {
        "u": np.array([u]),
        "mu_next": state.mode_probabilities,
        "xs_next": state.estimates.ravel(),
        "Ps_next": state.covariances.ravel(),
        "y_hold_next": y,
        "measurement_skipped": np.array([skipped]),
        "xhat": xhat,
    }


def reference_smc(case: Case, model: ControllerConstants) -> dict[str, np.ndarray]:
    """The numpy reference's answer for one standard-SMC step."""
    smc, _ = _configs(case, model)
    y = hold_measurement(case.z, case.y_hold, case.fields["z_limit"])
    return {
        "u": np.array([smc_control(y, case.xd, case.xd_next, model.F[0], model.G[0], smc)]),
        "y_hold_next": y,
    }


def columns(cases: list[Case], names: tuple[str, ...]) -> list[np.ndarray]:
    """Inputs ``names`` of all cases as CasADi column blocks (size x n_cases)."""

    def flat(case: Case, name: str) -> np.ndarray:
        return np.atleast_1d(np.asarray(getattr(case, name), dtype=float)).ravel()

    return [np.column_stack([flat(c, n) for c in cases]) for n in names]


def relative_error(got: np.ndarray, expected: np.ndarray, floor: float = 0.0) -> float:
    """Normwise relative difference ``max|got - expected| / max(max|expected|, floor)``.

    Non-finite entries must match exactly (same NaN / inf positions), and are left out of the norms.
    """
    got, expected = np.asarray(got, float).ravel(), np.asarray(expected, float).ravel()
    finite = np.isfinite(expected)
    same_nonfinite = np.array_equal(got[~finite], expected[~finite], equal_nan=True)
    if not same_nonfinite or not np.isfinite(got[finite]).all():
        return float("inf")
    if not finite.any():
        return 0.0
    got, expected = got[finite], expected[finite]
    scale = max(float(np.max(np.abs(expected))), floor)
    diff = float(np.max(np.abs(got - expected)))
    return 0.0 if diff == 0.0 else diff / scale


def law_scale(case: Case, mu, y, model) -> float:
    """Scale of u's rounding error: sum of |terms| of (2.5)-(2.6) and (2.10), over |C G_mu|.

    u can be a small difference of those terms (e.g. 3.6 rad/s out of terms ~1e4: dy/du = C F / C G is
    ~1e5 rad/s per m), so a rounding-level difference of the acted-on state y shows up in u at eps times
    this scale, not eps |u|: u is compared normwise against it (relative_error's floor)."""
    mu, y = np.asarray(mu, float), np.asarray(y, float)
    F, G, C = np.tensordot(mu, model.F, 1), mu @ model.G, model.C
    f = case.fields
    e = case.xd - y
    psi = (
        C @ model.F_tilde_max @ (np.abs(e) + np.abs(case.xd))
        + (C @ model.G_tilde_max) * f["u_max"]
        + C @ f["v_max"]
        + f["epsilon"]
    )
    return float((abs(C @ case.xd_next) + abs(C @ F @ y) + abs(C @ e) + 2 * psi) / abs(C @ G))


def imm_law_scale(case: Case, expected: dict, model) -> float:
    """:func:`law_scale` of the SMC-IMM step's law (on xhat or the held measurement)."""
    y = expected["xhat"] if case.fields["use_estimate"] > 0.5 else expected["y_hold_next"]
    return law_scale(case, expected["mu_next"], y, model)


def output_floor(name: str, case: Case, expected: dict, model) -> float:
    """relative_error's floor for output ``name`` of either step: the law's scale for u (the SMC's on
    mode 0 when ``expected`` has no mu_next), none for the others."""
    if name != "u":
        return 0.0
    if "mu_next" in expected:
        return imm_law_scale(case, expected, model)
    return law_scale(case, np.eye(1, model.n_modes)[0], expected["y_hold_next"], model)
