"""Numerical robustness of both controller backends: non-finite and out-of-range measurements, degenerate
covariances and tunings, and property tests over random states.

Backends: the numpy reference (``smcimm.control``; closed loop ``smcimm.sim.simulate.ReferenceBackend``) and
the compiled C (``smcimm.sim.compiled``: the per-step functions ``smc_step`` / ``smc_imm_step`` of the shared
library, called as in tests/sim/compiled/test_compiled_backend.py, and the closed-loop rollouts of
``CompiledBackend``). Every test checks both unless its docstring says otherwise. Sections:

1. log-domain likelihoods; 2. the mu floor (compiled; the reference's tests are in tests/control/test_imm.py);
3. non-finite measurements; 4. input saturation; 5. extreme finite measurements and the measurement
validity bound ``z_limit``; 7. extreme faults; 8. hypothesis property tests of the compiled step against
the reference. (6, the 10^7-step soak, is tests/sim/test_simulate_soak.py.)
"""

from __future__ import annotations

import dataclasses
import math
import re
import shutil
import subprocess
import warnings

import numpy as np
import pytest
import tomllib
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import model
from codegen.design.controller_graph import tuning_layout, tuning_size
from smcimm.control import IMMConfig, SMCConfig, hold_measurement, imm_cycle, imm_init, smc_imm_control
from smcimm.control.imm import _mix
from smcimm.control.smc import MAX_Z_LIMIT
from smcimm.sim.compiled import CompiledBackend, Tuning, library_for, load_function
from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, parse_scenario
from smcimm.sim.simulate import ReferenceBackend, controller_setup, rollout_inputs
from tests.conftest import model_scenario, scenario_data
from tests.controller_cases import (
    Case,
    default_constants,
    imm_law_scale,
    law_scale,
    reference_smc,
    reference_smc_imm,
    relative_error,
)

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"
)

EPS = float(np.finfo(float).eps)
R_MODES = default_constants().n_modes  # the generated model's r
_OFF = 0.001 / (R_MODES - 1) if R_MODES > 1 else 0.0
PI_DEFAULT = (
    np.full((R_MODES, R_MODES), _OFF) + np.eye(R_MODES) * (0.999 - _OFF) if R_MODES > 1 else np.ones((1, 1))
)  # { stay = 0.999 }
MODE_LAST = R_MODES - 1
needs_two_modes = pytest.mark.skipif(R_MODES < 2, reason="needs two modes (one to leave, one to return)")
DEFAULTS = {
    "epsilon": 0.01,
    "u_max": 1000.0,
    "v_max": np.full(3, 3e-3),
    "mu_floor": 1e-6,
    "use_estimate": 0.0,
    "z_limit": 1e6,
    "transition": PI_DEFAULT,
    "Q": 1e-6 * np.eye(3),
    "R": 1e-6 * np.eye(3),
}
X0 = np.array([0.07, 0.01, 0.0])  # a mid-stroke EHA state


def mu_of(*weights: float) -> np.ndarray:
    """Mode probabilities: ``weights`` on modes 0, 1, ... (zeros after); with fewer modes than weights,
    the first r weights renormalised."""
    if R_MODES >= len(weights):
        return np.r_[weights, np.zeros(R_MODES - len(weights))]
    kept = np.array(weights[:R_MODES])
    return kept / kept.sum()


# --------------------------------------------------------------------------------------------------
# helpers


@pytest.fixture(scope="module")
def cmodel():
    return default_constants()


@pytest.fixture(scope="module")
def steps(cmodel) -> dict:
    """The compiled per-step functions of the default library."""
    library = str(library_for())
    return {name: load_function(library, name) for name in ("smc_step", "smc_imm_step")}


def make_case(
    z, *, xd=None, xd_next=None, mu=None, xs=None, Ps=None, u_prev=0.0, y_hold=None, **changes
) -> Case:
    """A step input (:class:`controller_cases.Case`) around :data:`X0` with the scenario's defaults."""
    fields = {**DEFAULTS, **changes}
    tuning = np.zeros(tuning_size(R_MODES))
    for name, s in tuning_layout(R_MODES).items():
        tuning[s] = np.ravel(fields[name])
    return Case(
        "robustness",
        np.array(z, dtype=float),
        np.array(X0 if xd is None else xd, dtype=float),
        np.array(X0 if xd_next is None else xd_next, dtype=float),
        np.array(mu_of(1.0) if mu is None else mu, dtype=float),
        np.tile(X0, (R_MODES, 1)) if xs is None else np.array(xs, dtype=float),
        np.tile(fields["R"], (R_MODES, 1, 1)) if Ps is None else np.array(Ps, dtype=float),
        float(u_prev),
        np.array(X0 if y_hold is None else y_hold, dtype=float),
        tuning,
        fields,
    )


def compiled_imm(steps: dict, case: Case) -> dict[str, np.ndarray]:
    """One compiled SMC-IMM step; outputs named as :func:`controller_cases.reference_smc_imm`'s."""
    f = steps["smc_imm_step"]
    outs = f(
        case.z,
        case.xd,
        case.xd_next,
        case.mu,
        case.xs.ravel(),
        case.Ps.ravel(),
        case.u_prev,
        case.y_hold,
        case.tuning,
    )
    return {name: np.array(value).ravel() for name, value in zip(f.name_out(), outs)}


def compiled_smc(steps: dict, case: Case) -> dict[str, np.ndarray]:
    """One compiled standard-SMC step."""
    f = steps["smc_step"]
    outs = f(case.z, case.xd, case.xd_next, case.y_hold, case.tuning)
    return {name: np.array(value).ravel() for name, value in zip(f.name_out(), outs)}


def reference_imm(case: Case, cmodel) -> dict[str, np.ndarray]:
    """The reference's SMC-IMM step (warnings of the degenerate-regime arithmetic silenced)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return {k: np.ravel(v) for k, v in reference_smc_imm(case, cmodel).items()}


def assert_valid_mu(mu: np.ndarray, mu_floor: float = 0.0, atol: float = 1e-12) -> None:
    """mu is a probability vector (rows): finite, >= the floor's bound, summing to 1, not all zero."""
    mu = np.atleast_2d(mu)
    assert np.isfinite(mu).all()
    assert (mu >= mu_floor / (1.0 + mu.shape[1] * mu_floor) * (1.0 - 1e-12)).all()
    assert np.abs(mu.sum(axis=1) - 1.0).max() <= atol
    assert (mu.max(axis=1) >= 1.0 / mu.shape[1] - atol).all()  # never all zero


def log_likelihoods(case: Case, cmodel) -> np.ndarray:
    """logL_j of (3.5)-(3.6) from the spec's formula (numpy solve / slogdet; only the mixing (3.1)-(3.4)
    is the reference's), to show how far below exp()'s underflow (-745) they are."""
    config = IMMConfig(cmodel.F, cmodel.G, case.fields["Q"], case.fields["R"], case.fields["transition"])
    _, x0, P0 = _mix(case.mu, case.xs, case.Ps, config)
    out = []
    for j in range(R_MODES):
        xp = cmodel.F[j] @ x0[j] + cmodel.G[j] * case.u_prev
        S = cmodel.F[j] @ P0[j] @ cmodel.F[j].T + config.Q + config.R
        nu = case.z - xp
        out.append(-0.5 * (nu @ np.linalg.solve(S, nu) + np.linalg.slogdet(S)[1] + 3 * math.log(2 * math.pi)))
    return np.array(out)


def linear_data(cmodel, modes: np.ndarray, seed: int, x0=X0, noise: float = 1e-3):
    """Open-loop data of the EHA's linear mode models: true states, measurements z and inputs u.

    ``x_{k+1} = F_m x_k + G_m u_k + noise w``, ``z_k = x_k + noise v``, ``u_k = 300 sin(2 pi k / 500)``
    rad/s (enough excitation to tell the modes apart).
    """
    rng = np.random.default_rng(seed)
    n = len(modes)
    u = 300.0 * np.sin(2.0 * np.pi * np.arange(n) / 500.0)
    x = np.empty((n, 3))
    x[0] = x0
    for k in range(n - 1):
        x[k + 1] = cmodel.F[modes[k]] @ x[k] + cmodel.G[modes[k]] * u[k] + noise * rng.standard_normal(3)
    return x, x + noise * rng.standard_normal((n, 3)), u


def run_steps(backend: str, steps: dict, cmodel, z: np.ndarray, u: np.ndarray, mu0, **changes) -> dict:
    """Cycles k = 1..n-1 of one backend on given data (``u_prev = u[k-1]``, the data's input).

    Returns per-step ``mu`` (n, r), ``xs`` (n, r, 3), ``Ps`` (n, r, 3, 3), ``u`` (n,) and ``skipped`` (n,)
    (row 0 = the initial state). The controller's own u is computed (it must stay finite) but not fed
    back: the data is open loop.
    """
    base = make_case(z[0], mu=mu0, xs=np.tile(z[0], (R_MODES, 1)), y_hold=z[0], **changes)
    n = len(z)
    out = {
        "mu": np.empty((n, R_MODES)),
        "xs": np.empty((n, R_MODES, 3)),
        "Ps": np.empty((n, R_MODES, 3, 3)),
        "u": np.zeros(n),
        "skipped": np.zeros(n, dtype=bool),
    }
    mu, xs, Ps, y_hold = base.mu, base.xs, base.Ps, base.y_hold
    out["mu"][0], out["xs"][0], out["Ps"][0] = mu, xs, Ps
    fields = base.fields
    if backend == "reference":
        smc = SMCConfig(
            cmodel.C,
            cmodel.F_tilde_max,
            cmodel.G_tilde_max,
            fields["u_max"],
            fields["v_max"],
            fields["epsilon"],
            z_limit=fields["z_limit"],
        )
        imm = IMMConfig(
            cmodel.F,
            cmodel.G,
            fields["Q"],
            fields["R"],
            fields["transition"],
            fields["mu_floor"],
            z_limit=fields["z_limit"],
        )
        state = imm_init(imm, z[0], fields["R"], mu0)
    f = steps["smc_imm_step"]
    for k in range(1, n):
        if backend == "reference":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                state, skipped = imm_cycle(state, u[k - 1], z[k], imm)
            y_hold = hold_measurement(z[k], y_hold, fields["z_limit"])
            mu, xs, Ps = state.mode_probabilities, state.estimates, state.covariances
            control = smc_imm_control(y_hold, X0, X0, mu, cmodel.F, cmodel.G, smc)
        else:
            o = f(z[k], X0, X0, mu, xs.ravel(), Ps.ravel(), u[k - 1], y_hold, base.tuning)
            xs, Ps, mu = (
                np.array(o[0]).reshape(R_MODES, 3),
                np.array(o[1]).reshape(R_MODES, 3, 3),
                np.array(o[2]).ravel(),
            )
            control, y_hold, skipped = float(o[4]), np.array(o[5]).ravel(), float(o[6]) > 0.5
        out["mu"][k], out["xs"][k], out["Ps"][k], out["u"][k], out["skipped"][k] = (
            mu,
            xs,
            Ps,
            control,
            skipped,
        )
    return out


@pytest.fixture(scope="module")
def paper():
    """The paper scenario's controller models and the rollout inputs of seed 5."""
    scenario = model_scenario()
    return rollout_inputs(scenario, 5), controller_setup(scenario)


def short_inputs(inputs, n: int, measurement_noise: np.ndarray | None = None):
    """The first n steps of ``inputs``, every plant mode in turn (n/r steps each)."""
    V = inputs.measurement_noise[:n].copy() if measurement_noise is None else measurement_noise
    return dataclasses.replace(
        inputs,
        desired=inputs.desired[: n + 1],
        process_noise=inputs.process_noise[:n],
        measurement_noise=V,
        mode_index=np.repeat(np.arange(R_MODES), n // R_MODES + 1)[:n],
    )


def both_rollouts(inputs, models) -> dict[str, dict[str, dict[str, np.ndarray]]]:
    """``{backend: {controller: rollout}}`` for the reference and the compiled backend."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return {
            name: {"smc": b.rollout_smc(inputs, models), "smc_imm": b.rollout_smc_imm(inputs, models)}
            for name, b in (("reference", ReferenceBackend()), ("compiled", CompiledBackend()))
        }


def assert_rollouts_agree(runs: dict, tolerance: float) -> None:
    """Reference and compiled rollouts equal (bool keys) or within ``tolerance`` normwise (floats)."""
    for controller, expected in runs["reference"].items():
        got = runs["compiled"][controller]
        for key, value in expected.items():
            if value.dtype == bool:
                assert np.array_equal(got[key], value), (controller, key)
            else:
                assert relative_error(got[key], value) <= tolerance, (controller, key)


def assert_rollout_finite(run: dict[str, np.ndarray]) -> None:
    """x, z, u (and mu) finite, |u| <= u_max is checked separately; mu a probability vector."""
    for key in ("x", "z", "u", "mu"):
        if key in run:
            assert np.isfinite(run[key]).all(), key
    if "mu" in run:
        assert (run["mu"] >= 0.0).all() and np.abs(run["mu"].sum(axis=1) - 1.0).max() <= 1e-9


# --------------------------------------------------------------------------------------------------
# 1. log-domain likelihoods


@pytest.mark.parametrize(
    "offset", [[1e3, 0, 0], [0, -1e3, 0], [0, 0, 1e3], [1e3, -1e3, 1e3], [1e5, 1e5, -1e5]]
)
def test_far_innovation_gives_valid_mu_on_both_backends(cmodel, steps, offset):
    """Guards (3.5)-(3.8) in the log domain: z offset by 1e3 (1e6 standard deviations of R = 1e-6 I) or
    1e5. Every exp(logL_j) underflows to 0 (logL from -1e8 to -5e15), so a likelihood-domain
    normalisation would give 0/0 = NaN; both backends must run the update (not skipped: the offset is
    within z_limit) and return a valid mu (floored, sums to 1), finite estimates and a finite u.

    Agreement: estimates and covariances to 1e-10. mu only to 1e-10 + 20 eps max|logL_j|: the modes
    predict the same position, so their logL ~ -2.5e11 differ by O(1) and mu depends on those
    differences, each carrying a rounding error ~ eps |logL| (measured 1.8e-6 for an offset of 1e3).
    u inherits that through F_mu, G_mu (measured 6e-8, a cancellation of terms ~1e6): the compiled u
    equals the reference law evaluated with the compiled mu to 1e-10."""
    case = make_case(X0 + np.array(offset), mu=mu_of(0.6, 0.3, 0.1))
    log_lik = log_likelihoods(case, cmodel)
    assert (np.exp(log_lik) == 0.0).all()  # logL < -745: exp() underflows for every mode
    got, expected = compiled_imm(steps, case), reference_imm(case, cmodel)
    for out in (got, expected):
        assert out["measurement_skipped"][0] == 0
        assert_valid_mu(out["mu_next"], 1e-6)
        assert np.isfinite(out["xs_next"]).all() and np.isfinite(out["Ps_next"]).all()
        assert np.isfinite(out["u"]).all() and abs(out["u"][0]) <= 1000.0
    for name in ("xs_next", "Ps_next"):
        assert relative_error(got[name], expected[name]) <= 1e-10, name
    assert np.abs(got["mu_next"] - expected["mu_next"]).max() <= 1e-10 + 20 * EPS * np.abs(log_lik).max()
    smc = SMCConfig(cmodel.C, cmodel.F_tilde_max, cmodel.G_tilde_max, 1000.0, np.full(3, 3e-3), 0.01)
    law = smc_imm_control(case.z, case.xd, case.xd_next, got["mu_next"], cmodel.F, cmodel.G, smc)
    # u is a difference of terms ~1e6: compared relative to their size (law_scale), not to |u|.
    assert relative_error(got["u"], law, law_scale(case, got["mu_next"], case.z, cmodel)) <= 1e-10


def test_far_innovations_in_closed_loop_keep_mu_valid(paper):
    """Measurements 1e6 sigma off (V += +-1e3 at six steps, two of them consecutive) in a 3,000-step
    closed loop: the update runs (nothing skipped), mu stays a probability vector and the two backends
    agree: to 1e-8 before the first outlier, and after it to the single-step bound of
    test_far_innovation_gives_valid_mu_on_both_backends, 20 eps max|logL_j| with |logL_j| ~ 0.5 (1e3)^2 /
    1e-6 = 5e11 (2.2e-3): mu depends on differences of such logL, each known to eps |logL|, and the
    loop carries that into x and u (measured 4e-9 in mu, 3e-10 in x with the paper's three modes,
    2.5e-7 in x with a fourth, combined, mode close to two others)."""
    inputs, models = paper
    V = inputs.measurement_noise[:3000].copy()
    for k, i, s in (
        (300, 0, 1e3),
        (301, 1, -1e3),
        (900, 2, 1e3),
        (1500, 0, -1e3),
        (1501, 0, -1e3),
        (2200, 1, 1e3),
    ):
        V[k, i] += s
    runs = both_rollouts(short_inputs(inputs, 3000, V), models)
    for backend in runs.values():
        assert not backend["smc_imm"]["skipped"].any()
        for run in backend.values():
            assert_rollout_finite(run)
    before = {
        name: {c: {key: value[:300] for key, value in run.items()} for c, run in backend.items()}
        for name, backend in runs.items()
    }
    assert_rollouts_agree(before, 1e-8)
    assert_rollouts_agree(runs, 20 * EPS * 0.5 * 1e3**2 / 1e-6)


# --------------------------------------------------------------------------------------------------
# 2. the mu floor (reference: tests/control/test_imm.py::test_long_absent_mode_returns_only_with_the_floor)


@pytest.fixture(scope="module")
def absent_mode_data(cmodel):
    """10,000 steps of mode-0 (normal) data, then 200 of mode 1 (friction)."""
    modes = np.r_[np.zeros(10_000, int), np.ones(200, int)]
    return linear_data(cmodel, modes, seed=11)


@needs_two_modes
@pytest.mark.slow  # 10,200 steps on both backends, the reference's in Python
def test_long_absent_mode_returns_on_compiled_backend(cmodel, steps, absent_mode_data):
    """Guards the documented floor (mu_floor = 1e-6, scenario key imm.mu_floor) on the COMPILED step:
    with transition = I (no a-priori switching) and 10,000 steps of normal-mode data, mu_friction stays
    at the floor's bound instead of underflowing, and the friction mode is the most probable within 30
    steps of its return and stays so; the compiled mu follows the reference's to 1e-8 throughout."""
    _, z, u = absent_mode_data
    got = run_steps("compiled", steps, cmodel, z, u, mu_of(0.5, 0.5), transition=np.eye(R_MODES))
    mu = got["mu"]
    assert_valid_mu(mu[1:], 1e-6)
    before, after = mu[1:10_000], mu[10_000:]
    assert (before[100:].argmax(axis=1) == 0).all()
    assert before[-1, 1] <= 2e-6  # absent: at the floor, not above
    first = int(np.argmax(after.argmax(axis=1) == 1))
    assert after[first].argmax() == 1 and first <= 30
    assert (after[first + 5 :].argmax(axis=1) == 1).all()
    expected = run_steps("reference", steps, cmodel, z, u, mu_of(0.5, 0.5), transition=np.eye(R_MODES))
    assert np.abs(mu - expected["mu"]).max() <= 1e-8


@needs_two_modes
@pytest.mark.slow  # 10,200 steps on both backends, the reference's in Python
def test_without_floor_zero_prior_mode_is_not_nan_on_compiled_backend(cmodel, steps, absent_mode_data):
    """With mu_floor = 0 and a sparse transition a mode's prior cbar_j is exactly 0 and (3.1) is 0/0,
    which would make mu, xhat and that mode's filter NaN for good (u then stuck at 0): the compiled step
    (codegen.design.imm_graph._mix), as the reference, mixes that filter with the unconditional mu, and
    everything stays finite. Without the floor the absent mode can never return (mu_1 exactly 0
    forever), on both backends, which agree to 1e-8."""
    _, z, u = absent_mode_data
    got = run_steps(
        "compiled", steps, cmodel, z, u, mu_of(0.5, 0.5), transition=np.eye(R_MODES), mu_floor=0.0
    )
    for key in ("mu", "xs", "Ps", "u"):
        assert np.isfinite(got[key]).all(), key
    assert_valid_mu(got["mu"])
    assert (got["mu"][:, 2:] == 0.0).all()  # zero prior from the start
    assert (got["mu"][10_000:, 1] == 0.0).all()  # underflowed: never comes back
    expected = run_steps(
        "reference", steps, cmodel, z, u, mu_of(0.5, 0.5), transition=np.eye(R_MODES), mu_floor=0.0
    )
    assert np.abs(got["mu"] - expected["mu"]).max() <= 1e-8
    assert np.abs(got["xs"] - expected["xs"]).max() <= 1e-8 * np.abs(expected["xs"]).max()


# --------------------------------------------------------------------------------------------------
# 3. non-finite measurements


@pytest.mark.parametrize("index", [0, 1, 2])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_component_skips_update_on_both_backends(cmodel, steps, index, bad):
    """Guards the spec's hold-and-skip: z with one non-finite component is held elementwise for the
    controller (y = [z_i or y_hold_i]), the IMM update is skipped (estimates = KF prediction, mu = floored
    Markov prediction cbar) and flagged, and u is finite. Compiled equals reference to 1e-10."""
    z = X0 + np.array([1e-3, -2e-3, 3e-3])
    z[index] = bad
    case = make_case(z, mu=mu_of(0.7, 0.2, 0.1), u_prev=150.0, y_hold=X0 + 5e-4, xd=X0 + 1e-3)
    got, expected = compiled_imm(steps, case), reference_imm(case, cmodel)
    held = np.where(np.isfinite(z), z, case.y_hold)
    config = IMMConfig(cmodel.F, cmodel.G, 1e-6 * np.eye(3), 1e-6 * np.eye(3), PI_DEFAULT)
    cbar, x0, _ = _mix(case.mu, case.xs, case.Ps, config)
    prediction = np.array([cmodel.F[j] @ x0[j] + cmodel.G[j] * case.u_prev for j in range(R_MODES)])
    floored = np.maximum(cbar, 1e-6)
    for out in (got, expected):
        assert out["measurement_skipped"][0] == 1
        assert np.array_equal(out["y_hold_next"], held)
        assert np.isfinite(out["u"]).all()
        assert relative_error(out["xs_next"], prediction.ravel()) <= 1e-13
        assert relative_error(out["mu_next"], floored / floored.sum()) <= 1e-13
    for name in expected:
        assert relative_error(got[name], expected[name]) <= 1e-10, name
    smc_got, smc_expected = compiled_smc(steps, case), reference_smc(case, cmodel)
    assert np.array_equal(smc_got["y_hold_next"], held) and np.isfinite(smc_got["u"]).all()
    assert relative_error(smc_got["u"], smc_expected["u"]) <= 1e-10


NON_FINITE_STEPS = {
    1: (0, np.nan),
    17: (1, np.inf),
    18: (2, -np.inf),
    19: (0, np.nan),
    500: (1, np.nan),
    1111: (2, np.inf),
    2999: (0, -np.inf),
}


def test_non_finite_measurements_in_closed_loop_are_flagged_exactly(paper):
    """Guards the closed-loop flag: NaN / +inf / -inf injected in V at chosen steps (single, consecutive,
    the last step, all three components). Both backends flag exactly those steps (skipped[k]), keep every
    x, u, mu finite, and agree with each other (1e-8); the standard SMC too. At k = 0 there is no IMM
    cycle (mu[0] = mu0, spec), so a NaN there is held but never flagged."""
    inputs, models = paper
    V = inputs.measurement_noise[:3000].copy()
    for k, (i, bad) in NON_FINITE_STEPS.items():
        V[k, i] = bad
    V[0, 1] = np.nan
    runs = both_rollouts(short_inputs(inputs, 3000, V), models)
    for backend in runs.values():
        assert np.flatnonzero(backend["smc_imm"]["skipped"]).tolist() == sorted(NON_FINITE_STEPS)
        for controller, run in backend.items():
            assert np.isfinite(run["x"]).all() and np.isfinite(run["u"]).all(), controller
            assert_rollout_finite({k: v for k, v in run.items() if k != "z"})
            assert (~np.isfinite(run["z"])).any(axis=1).sum() == len(NON_FINITE_STEPS) + 1
    assert_rollouts_agree(runs, 1e-8)


# --------------------------------------------------------------------------------------------------
# 4. input saturation


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_u_saturates_at_u_max_on_both_backends(cmodel, steps, sign):
    """Guards the saturation: a tracking error of 5 cm demands far more than u_max = 200 rad/s; both
    controllers on both backends return exactly +-u_max (the sign of the demand), never more."""
    case = make_case(
        X0, xd=X0 + sign * np.array([0.05, 0.0, 0.0]), xd_next=X0 + sign * np.array([0.05, 0, 0]), u_max=200.0
    )
    for u in (
        compiled_imm(steps, case)["u"],
        reference_imm(case, cmodel)["u"],
        compiled_smc(steps, case)["u"],
        reference_smc(case, cmodel)["u"],
    ):
        assert u[0] == sign * 200.0


def test_u_never_exceeds_u_max_in_closed_loop(paper):
    """u_max = 100 rad/s, below the ~236 rad/s the trajectory's feedforward needs: both controllers on
    both backends saturate often (measured > 10 % of the steps), |u| <= u_max at every step and the
    bound is reached exactly; the backends agree to 1e-8."""
    inputs, models = paper
    smc = dataclasses.replace(models.smc, u_max=100.0)
    runs = both_rollouts(short_inputs(inputs, 3000), dataclasses.replace(models, smc=smc))
    for backend in runs.values():
        for run in backend.values():
            assert np.abs(run["u"]).max() == 100.0
            assert np.mean(np.abs(run["u"]) == 100.0) > 0.1
            assert_rollout_finite(run)
    assert_rollouts_agree(runs, 1e-8)


# --------------------------------------------------------------------------------------------------
# 5. extreme finite measurements: the measurement validity bound z_limit

GLITCHES = [
    [1e300, 0.0, 0.0],
    [0.0, -1e300, 0.0],
    [0.0, 0.0, 1.7e308],
    [1e300, -1e300, 1e300],
    [2e6, 0.0, 0.0],
    [0.0, 0.0, -1e10],
]


@pytest.mark.parametrize("glitch", GLITCHES)
def test_absurd_finite_measurement_does_not_poison_the_imm(cmodel, steps, glitch):
    """Guards the measurement validity bound. Before it, z = [1e300, 0, 0] left the reference with NaN
    estimates for good (or a LinAlgError from eigh near 1e154) and the compiled step with NaN estimates
    from |z| ~ 1e100. Now a component with |z_i| > z_limit (1e6) is treated like a non-finite one: held,
    update skipped and flagged, u finite. Then 60 normal measurements of a mode-2 trajectory: estimates
    and covariances finite, covariances SPD, mu valid and on the true mode, and the estimate back within
    5 mm, 5 cm/s, 5 m/s^2 of the truth, on both backends."""
    modes = np.full(80, min(2, MODE_LAST))
    x, z, u = linear_data(cmodel, modes, seed=3)
    z[10] = z[10] + np.array(glitch)
    for backend in ("reference", "compiled"):
        out = run_steps(backend, steps, cmodel, z, u, mu_of(1.0))
        assert np.flatnonzero(out["skipped"]).tolist() == [10], backend
        for key in ("mu", "xs", "Ps", "u"):
            assert np.isfinite(out[key]).all(), (backend, key)
        assert_valid_mu(out["mu"][1:], 1e-6)
        assert (np.linalg.eigvalsh(out["Ps"][-1]) > 0.0).all()
        assert out["mu"][-1].argmax() == min(2, MODE_LAST)
        xhat = out["mu"][-1] @ out["xs"][-1]
        assert (np.abs(xhat - x[-1]) < [5e-3, 5e-2, 5.0]).all(), backend


@pytest.mark.parametrize("z_limit", [0.1, 1e6])
def test_z_limit_boundary_is_exact_on_both_backends(cmodel, steps, z_limit):
    """Guards the exact semantics ``valid = |z_i| <= z_limit`` (hold, skip, flag) on both backends and
    both controllers: |z_1| = z_limit is used, the next float above it is held."""
    for value, valid in (
        (z_limit, True),
        (-z_limit, True),
        (np.nextafter(z_limit, np.inf), False),
        (-np.nextafter(z_limit, np.inf), False),
    ):
        z = np.array([value, 0.01, 0.0])
        case = make_case(z, z_limit=z_limit, y_hold=X0)
        held = z if valid else np.array([X0[0], 0.01, 0.0])
        for out in (compiled_imm(steps, case), reference_imm(case, cmodel)):
            assert out["measurement_skipped"][0] == (0 if valid else 1)
            assert np.array_equal(out["y_hold_next"], held)
        for out in (compiled_smc(steps, case), reference_smc(case, cmodel)):
            assert np.array_equal(out["y_hold_next"], held)


GLITCH_STEPS = {
    40: [1e300, 0.0, 0.0],
    41: [0.0, 1e300, -1e300],
    1000: [0.0, 0.0, -1.7e308],
    2500: [2e6, 2e6, 2e6],
}


def test_absurd_measurements_in_closed_loop_are_flagged_and_backends_agree(paper):
    """Glitches beyond z_limit (1e300, 1.7e308, 2e6) injected in V: exactly those steps are flagged on
    both backends, every x, u, mu stays finite, the backends agree (1e-8), and tracking is unaffected
    (position error within 0.1 mm of the same run without glitches)."""
    inputs, models = paper
    V = inputs.measurement_noise[:3000].copy()
    for k, glitch in GLITCH_STEPS.items():
        V[k] += glitch
    runs = both_rollouts(short_inputs(inputs, 3000, V), models)
    clean = CompiledBackend()
    clean = {
        "smc": clean.rollout_smc(short_inputs(inputs, 3000), models),
        "smc_imm": clean.rollout_smc_imm(short_inputs(inputs, 3000), models),
    }
    for backend in runs.values():
        assert np.flatnonzero(backend["smc_imm"]["skipped"]).tolist() == sorted(GLITCH_STEPS)
        for controller, run in backend.items():
            assert_rollout_finite(run)
            error = np.abs(run["x"][:, 0] - inputs.desired[:3000, 0]).max()
            assert error < np.abs(clean[controller]["x"][:, 0] - inputs.desired[:3000, 0]).max() + 1e-4
    assert_rollouts_agree(runs, 1e-8)


def test_largest_allowed_z_limit_accepts_glitches_without_poisoning(paper):
    """Guards MAX_Z_LIMIT = 1e10: with z_limit at the maximum, glitches of 0.9e10 for 20 consecutive
    steps (in position, then acceleration) pass the bound and enter the update. Both backends stay
    finite and after 1,000 steps identify the same modes as without the glitches (> 99 % of the steps;
    measured 100 %, and still 100 % for accepted glitches up to 1e50)."""
    inputs, models = paper
    limited = dataclasses.replace(
        models,
        smc=dataclasses.replace(models.smc, z_limit=MAX_Z_LIMIT),
        imm=dataclasses.replace(models.imm, z_limit=MAX_Z_LIMIT),
    )
    clean = both_rollouts(short_inputs(inputs, 6000), limited)
    V = inputs.measurement_noise[:6000].copy()
    V[2500:2520, 0] += 0.9e10
    V[3000:3020, 2] -= 0.9e10
    runs = both_rollouts(short_inputs(inputs, 6000, V), limited)
    for name, backend in runs.items():
        assert not backend["smc_imm"]["skipped"].any()
        for run in backend.values():
            assert_rollout_finite(run)
        mu, mu_clean = backend["smc_imm"]["mu"][4500:], clean[name]["smc_imm"]["mu"][4500:]
        assert np.mean(mu.argmax(axis=1) == mu_clean.argmax(axis=1)) > 0.99


def test_z_limit_is_validated_everywhere(paper):
    """z_limit must be in (0, 1e10] (finite): Tuning, SMCConfig and IMMConfig reject anything else with a
    message naming it, and Tuning.from_setup rejects SMC and IMM configs with different bounds (the
    compiled steps have one)."""
    inputs, models = paper
    for bad in (0.0, -1.0, np.nan, np.inf, 2e10):
        with pytest.raises(ValueError, match="z_limit"):
            Tuning(z_limit=bad).vector()
        with pytest.raises(ValueError, match="z_limit"):
            dataclasses.replace(models.smc, z_limit=bad)
        with pytest.raises(ValueError, match="z_limit"):
            dataclasses.replace(models.imm, z_limit=bad)
    assert Tuning.from_setup(models).z_limit == models.smc.z_limit == models.imm.z_limit == 1e6
    mixed = dataclasses.replace(models, smc=dataclasses.replace(models.smc, z_limit=10.0))
    with pytest.raises(ValueError, match="z_limit"):
        Tuning.from_setup(mixed)


_EMBEDDED_DRIVER = r"""
#include <math.h>
#include "smcimm_embedded.h"
int main(void) {
    smcimm_tuning t; smcimm_imm_state s; smcimm_smc_state c; smcimm_output out;
    double x0[3] = {0.07, 0.0, 0.0}, P0[9] = {1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6},
           mu0[SMCIMM_N_MODES] = {1.0};
    double glitch[3] = {1e300, 0.0, 0.0};
    smcimm_default_tuning(&t);
    if (t.z_limit != 1e6) return 1;
    t.z_limit = 0.0;  if (smcimm_imm_init(&s, &t, x0, P0, mu0) != SMCIMM_EINVAL) return 2;
    t.z_limit = NAN;  if (smcimm_imm_init(&s, &t, x0, P0, mu0) != SMCIMM_EINVAL) return 3;
    t.z_limit = 2e10; if (smcimm_smc_init(&c, &t, x0) != SMCIMM_EINVAL) return 4;
    t.z_limit = 1e6;
    if (smcimm_imm_init(&s, &t, x0, P0, mu0) != SMCIMM_OK || smcimm_smc_init(&c, &t, x0) != SMCIMM_OK)
        return 5;
    if (smcimm_imm_step(&s, x0, x0, x0, &out) != SMCIMM_OK) return 6;
    if (smcimm_imm_step(&s, glitch, x0, x0, &out) != SMCIMM_OK || !out.measurement_skipped) return 7;
    if (!(fabs(out.u) <= 1000.0) || s.bank[s.current].y_hold[0] != x0[0]
        || !(fabs(s.bank[s.current].x[0][0]) < 1.0)) return 8;
    if (smcimm_smc_step(&c, glitch, x0, x0, &out) != SMCIMM_OK || !out.measurement_skipped) return 9;
    if (c.y_hold[0] != x0[0] || !(fabs(out.u) <= 1000.0)) return 10;
    return 0;
}
"""


def test_embedded_api_applies_and_validates_z_limit(tmp_path):
    """The embedded C API carries the same bound: default 1e6, z_limit outside (0, 1e10] or NaN is
    EINVAL, and a 1e300 glitch is held and flagged by both embedded steps (u finite, state finite)."""
    import json

    from codegen.emit import firmware_api as embedded
    from smcimm.io.matrices import DEFAULT_MATRICES_FILE
    from smcimm.sim.compiled.toolchain import STRICT_FLAGS, compile_c

    document = json.loads(DEFAULT_MATRICES_FILE.read_text())
    for name, content in embedded.controller_outputs(document, document["source_hash"]).items():
        (tmp_path / name).write_bytes(content)
    (tmp_path / "driver.c").write_text(_EMBEDDED_DRIVER)
    exe = compile_c(
        [tmp_path / "driver.c", tmp_path / "smcimm_embedded.c"],
        tmp_path / "driver",
        flags=STRICT_FLAGS,
        include_dirs=[tmp_path],
    )
    assert subprocess.run([str(exe)], timeout=60).returncode == 0


# --------------------------------------------------------------------------------------------------
# 7. extreme faults


def _fault_scenario(tmp_path, T: float, friction_B: float, leakage_L: float, steps: int):
    """Parameter file from model/eha/eha.toml with the given fault multipliers and sample time, its
    generated matrices, and a scenario of ``steps`` steps cycling normal/friction/leakage/friction/normal."""
    from codegen.emit.tree import write_tree
    from codegen.generate import build_outputs
    from smcimm.io.matrices import load_matrices

    text = model.parameters.DEFAULT_PARAMETER_FILE.read_text()
    for old, new in (
        ("value = 1.0e-4", f"value = {T!r}"),
        ("B = 2.0", f"B = {friction_B!r}"),
        ("L = 4.0", f"L = {leakage_L!r}"),
    ):
        text, count = re.subn(rf"^{re.escape(old)}$", new, text, flags=re.M)  # the key line, not comments
        assert count == 1, old
    parameter_file = tmp_path / "eha.toml"
    parameter_file.write_text(text)
    parameters = model.load_parameters(parameter_file)
    files, _, _ = build_outputs(parameters)
    write_tree(files, tmp_path / "generated")  # the generated tree of this parameter file
    matrices = load_matrices(tmp_path / "generated" / "eha_matrices.json")
    data = tomllib.loads(DEFAULT_SCENARIO_FILE.read_text())
    data["time"] = {"sample_time_s": T, "steps": steps}
    horizon, names = steps * T, ("normal", "friction", "leakage", "friction", "normal")
    data["faults"] = [
        {"mode": m, "start": horizon * i / 5, "end": horizon * (i + 1) / 5} for i, m in enumerate(names)
    ]
    return parse_scenario(data, tmp_path / "scenario.toml", matrices=matrices, parameters=parameters)


@pytest.mark.paper_modes  # scales the paper's friction and leakage faults of model/eha/eha.toml
@pytest.mark.parametrize(
    "T, friction_B, leakage_L, steps, agreement",
    [
        # leakage x20 at the paper's T: the backends agree as on the paper scenario (measured 1e-10).
        (1e-4, 2.0, 20.0, 20_000, 1e-8),
        # friction x10 (rejected at T = 1e-4: forward Euler unstable, F33 = -2.88) with leakage x20, at
        # T = 2e-5 s where it is stable. C G is 5x smaller, so the noise-driven switching term is 5x larger
        # and u saturates on ~58 % of the steps: rounding differences grow in that chattering loop
        # (measured 3e-9 in x, 2e-8 in mu over 50,000 steps), hence the looser agreement bound.
        (2e-5, 10.0, 20.0, 25_000, 1e-6),
    ],
    ids=["leakage_x20_T1e-4", "friction_x10_leakage_x20_T2e-5"],
)
@pytest.mark.slow  # regenerates and compiles a tree per case; 20,000-step rollouts
def test_extreme_faults_keep_everything_finite(tmp_path, T, friction_B, leakage_L, steps, agreement):
    """Extreme faults keep every quantity finite, on both backends (the compiled one on the tree generated
    from the modified parameter file, which supports another sample time: T only enters F, G and the
    plant table). x, z, u, mu finite, mu valid, |u| <= u_max, bounded tracking (position error < 2 cm),
    and reference = compiled within ``agreement``."""
    scenario = _fault_scenario(tmp_path, T, friction_B, leakage_L, steps)
    if friction_B == 10.0:
        assert scenario.matrices.F[1, 2, 2] > 0.0  # stable here (-2.88 at T = 1e-4)
    inputs, models = rollout_inputs(scenario, 0), controller_setup(scenario, tmp_path / "generated")
    runs = both_rollouts(inputs, models)
    for backend in runs.values():
        for run in backend.values():
            assert_rollout_finite(run)
            assert np.abs(run["u"]).max() <= models.smc.u_max
            assert np.abs(run["x"][:, 0] - inputs.desired[:steps, 0]).max() < 2e-2
        assert np.mean(backend["smc_imm"]["mu"].argmax(axis=1) == inputs.mode_index) > 0.5
    assert_rollouts_agree(runs, agreement)


# --------------------------------------------------------------------------------------------------
# 8. property tests: compiled step against the reference over wide state ranges


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    return q * np.sign(np.diag(r))


def _spd(rng, smallest: float, condition: float) -> np.ndarray:
    """SPD matrix with eigenvalues in [smallest, smallest * condition] (both ends attained)."""
    lam = smallest * np.array([1.0, condition, condition ** rng.uniform(0.0, 1.0)])
    V = _rotation(rng)
    M = (V * lam) @ V.T
    return 0.5 * (M + M.T)


@st.composite
def simplex_points(draw):
    """mu anywhere on the simplex: interior (Dirichlet), exactly a vertex, or within 1e-15..1e-3 of one."""
    kind = draw(st.sampled_from(["interior", "vertex", "near_vertex"]))
    vertex = draw(st.integers(0, MODE_LAST))
    if kind == "interior":
        w = np.array(draw(st.lists(st.floats(1e-3, 1.0), min_size=R_MODES, max_size=R_MODES)))
        return w / w.sum()
    mu = np.zeros(R_MODES)
    if kind == "near_vertex":
        mu[:] = 10.0 ** np.array(draw(st.lists(st.floats(-15, -3), min_size=R_MODES, max_size=R_MODES)))
    mu[vertex] = 0.0
    mu[vertex] = 1.0 - mu.sum()
    return mu


@st.composite
def step_inputs(draw, regime: str):
    """One SMC-IMM step input over a wide domain (module section 8 docstrings give the ranges).

    regime "well" (shaped so that S_j = Pp_j + R is well conditioned, see :func:`_well_conditioned`):
    R, Q eigenvalues in [1e-8, 1e-2] with condition <= 10, P <= 1e-2 R (F's acceleration row amplifies
    P's velocity variance ~5e3 times in Pp) with condition <= 10, innovations <= 30 sigma. "ill": P
    condition up to 1e8 with eigenvalues from 1e-12 to 1e-2, R, Q down to 1e-12 with condition up to
    1e4, innovations up to 1e6 sigma. Both: positions over the stroke [0, 0.143] m and beyond
    ([-0.15, 0.3]), velocities +-10 m/s, accelerations +-1e3 m/s^2; mu anywhere on the simplex; a dense
    or sparse (zero entries) transition; mu_floor 0..1e-3; u_max up to 1e6 (the law unsaturated).
    """
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    base = np.array([draw(st.floats(-0.15, 0.3)), draw(st.floats(-10.0, 10.0)), draw(st.floats(-1e3, 1e3))])
    well = regime == "well"
    noise_low, noise_cond = (-8, 1) if well else (-12, 4)
    r_low = 10.0 ** draw(st.floats(noise_low, -2))
    R = _spd(rng, r_low, 10.0 ** draw(st.floats(0, noise_cond)))
    Q = _spd(rng, 10.0 ** draw(st.floats(noise_low, -2)), 10.0 ** draw(st.floats(0, noise_cond)))
    p_scale = r_low * 10.0 ** draw(st.floats(-6, -2)) if well else 10.0 ** draw(st.floats(-12, -2))
    p_cond = 10.0 ** draw(st.floats(0, 1 if well else 8))
    Ps = np.stack([_spd(rng, p_scale, p_cond) for _ in range(R_MODES)])
    spread = draw(st.floats(0.0, 3.0))  # mode estimates ~ spread * sqrt(P)
    xs = base + rng.standard_normal((R_MODES, 3)) * spread * math.sqrt(p_scale)
    mu = draw(simplex_points())
    Pi = rng.uniform(0.0, 1.0, (R_MODES, R_MODES)) * (
        rng.uniform(size=(R_MODES, R_MODES)) < draw(st.sampled_from([1.0, 0.5]))
    )
    Pi += np.eye(R_MODES) * 10.0 ** draw(st.floats(0, 3))
    Pi /= Pi.sum(axis=1, keepdims=True)
    u_prev = draw(st.floats(-2000.0, 2000.0))
    true_mode = draw(st.integers(0, MODE_LAST))
    sigma = 10.0 ** draw(st.floats(-2, 1.5 if well else 6))
    prediction = cmodel_for_strategies.F[true_mode] @ base + cmodel_for_strategies.G[true_mode] * u_prev
    z = prediction + np.linalg.cholesky(R + Ps[true_mode]) @ rng.standard_normal(3) * sigma
    xd = z + rng.standard_normal(3) * np.array([1e-3, 1e-2, 1e-1]) * 10.0 ** draw(st.floats(-3, 3))
    xd_next = xd + 1e-4 * np.array([xd[1], xd[2], rng.normal() * 5.0])
    fields = {
        "epsilon": 10.0 ** draw(st.floats(-3, -1)),
        "u_max": 10.0 ** draw(st.floats(2, 6)),
        "v_max": rng.uniform(0.0, 5e-3, 3),
        "mu_floor": draw(st.sampled_from([0.0, 1e-9, 1e-6, 1e-3])),
        "use_estimate": float(draw(st.booleans())),
        "transition": Pi,
        "Q": Q,
        "R": R,
    }
    return make_case(z, xd=xd, xd_next=xd_next, mu=mu, xs=xs, Ps=Ps, u_prev=u_prev, y_hold=z + 1e-3, **fields)


# The strategies need the model's F and G at draw time (module import, before fixtures exist).
cmodel_for_strategies = default_constants()


def _conditioning(case: Case, cmodel, expected: dict) -> dict[str, float]:
    """kappa = max_j cond(S_j), q = max_j nu_j^T S_j^-1 nu_j (and the same over the competitive modes,
    logL_j within 40 of the best: the others' mu are exp(-40) relative or at the floor, so their
    logL errors do not show), nu/x = max_j |nu_j|_inf / |x_next|_inf
    (the estimates' normwise scale), Pp/P = |Pp|_inf / |P_next|_inf, R/P = |R|_inf / |P_next|_inf, and
    whether the reference takes its
    degenerate-regime (whitened eigen-coordinates) branch."""
    config = IMMConfig(
        cmodel.F,
        cmodel.G,
        case.fields["Q"],
        case.fields["R"],
        case.fields["transition"],
        case.fields["mu_floor"],
    )
    cbar, x0, P0 = _mix(case.mu, case.xs, case.Ps, config)
    Pp = config.F @ P0 @ config.F_T + config.Q
    S = Pp + config.R
    xp = np.einsum("jab,jb->ja", config.F, x0) + config.G * case.u_prev
    nu = case.z - xp
    q = np.array([float(nu[j] @ np.linalg.solve(S[j], nu[j])) for j in range(R_MODES)])
    with np.errstate(divide="ignore"):
        log_lik = np.log(cbar) - 0.5 * (q + np.linalg.slogdet(S)[1])
    competitive = log_lik >= log_lik.max() - 40.0  # the others are at exp(-40) relative, or the floor
    return {
        "kappa": max(float(np.linalg.cond(s)) for s in S),
        "q": float(q.max()),
        "q_competitive": float(q[competitive].max()),
        "nu_over_x": float(np.abs(nu).max() / max(np.abs(expected["xs_next"]).max(), 1e-300)),
        "pp_over_p": float(np.abs(Pp).max() / max(np.abs(expected["Ps_next"]).max(), 1e-300)),
        "r_over_p": float(np.abs(config.R).max() / max(np.abs(expected["Ps_next"]).max(), 1e-300)),
        "degenerate": bool(Pp.max() > config.degenerate_limit),
    }


def _well_conditioned(info: dict) -> bool:
    """The class compared to 1e-10: kappa (1 + |nu| / |x|) <= 2e3 and kappa (1 + q) <= 2e5, q over the
    competitive modes. By the worst-case error models fitted for the ill-conditioned test (estimates
    within 188 eps kappa (1 + |nu| / |x|), mu within 1.8 eps kappa (1 + q)) this keeps both below
    9e-11; the typical differences are ~1e-13."""
    return (
        info["kappa"] * (1.0 + info["nu_over_x"]) <= 2e3
        and info["kappa"] * (1.0 + info["q_competitive"]) <= 2e5
        and not info["degenerate"]
    )


PROPERTY_SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@PROPERTY_SETTINGS
@given(case=step_inputs("well"))
def test_property_compiled_step_matches_reference_well_conditioned(steps, case):
    """Compiled SMC-IMM and SMC steps = reference to 1e-10 on well-conditioned inputs
    (:func:`_well_conditioned`) over the wide state domain of :func:`step_inputs` ("well"), with
    |u| <= u_max on both. Normwise relative (mu: relative to
    max mu >= 1/3, i.e. about absolute); u relative to :func:`law_scale`, the size of the law's terms.
    Measured worst over 16,507 well-conditioned examples of this strategy (covariance update K R in both
    backends): 6.5e-13 (mu), 4.7e-14 (estimates), 3.4e-14 (covariances), 2.8e-14 (u). The standard SMC step is
    compared on the same inputs (its law needs no conditioning assumption)."""
    cmodel = cmodel_for_strategies
    got, expected = compiled_imm(steps, case), reference_imm(case, cmodel)
    info = _conditioning(case, cmodel, expected)
    assume(_well_conditioned(info))  # most "well" examples are
    for name in ("mu_next", "xs_next", "Ps_next", "xhat", "y_hold_next", "measurement_skipped"):
        assert relative_error(got[name], expected[name]) <= 1e-10, (name, info)
    assert relative_error(got["u"], expected["u"], imm_law_scale(case, expected, cmodel)) <= 1e-10, info
    smc_got, smc_expected = compiled_smc(steps, case), reference_smc(case, cmodel)
    scale = law_scale(case, mu_of(1.0), smc_expected["y_hold_next"], cmodel)
    assert relative_error(smc_got["u"], smc_expected["u"], scale) <= 1e-10
    for u in (got["u"], expected["u"], smc_got["u"], smc_expected["u"]):
        assert abs(u[0]) <= case.fields["u_max"]


@pytest.mark.slow  # the well-conditioned property test stays in the quick run
@PROPERTY_SETTINGS
@given(case=step_inputs("ill"))
def test_property_compiled_step_matches_reference_ill_conditioned(steps, case):
    """Compiled = reference on ill-conditioned and near-singular inputs (P condition up to 1e8, R and Q
    down to 1e-12 with P as small, innovations up to 1e6 sigma), to an error model, not 1e-10.

    Tolerance and its reason: the C factorises S_j = Pp_j + R as L D L^T, the reference by LU, so the
    gains differ by forward errors ~ eps kappa |K|, kappa = max_j cond(S_j) (up to ~1e12 here). Then
    (normwise relative unless said): estimates and xhat <= 1e3 eps kappa (1 + |nu| / |x|) (the gain error
    multiplies the innovation nu); covariances <= 1e3 eps kappa (1 + |Pp| / |P| + |R| / |P|) (P carries
    the gain's error, P << Pp when Pp >> R; and the C forms P = R - (R S^-1) R, which cancels to P << R
    when Pp << R: an error of eps kappa |R| in the difference, the |R| / |P| term; its coefficient is the
    covariance one, not re-fitted: the example that showed the term had a ratio of 0.86);
    mu (absolute) <= 1e-12 + 300 eps kappa (1 + q) and u (relative to :func:`law_scale`)
    <= 1e-11 + 10 eps kappa (1 + q) (mu depends on differences of Mahalanobis terms of size
    q = max_j nu^T S^-1 nu; u on mu). Every bound is at least 1e-10. The coefficients are 8-17x the
    worst ratios error / (eps kappa (1 + ...)) measured on 10,522 non-degenerate examples of this
    strategy (estimates 57, covariances 80, mu 37, u 0.94; the distribution is heavy-tailed: three
    runs of 1,900-4,900 examples each gave covariance worsts of 80, 7.1 and 5.8).

    Domain restriction: examples where the reference switches to its whitened eigen-coordinate update
    (max Pp > 1e10 lambda_min(R, Q), src/smcimm/control/imm.py) are excluded here: there kappa > 1e10,
    the C's covariance form keeps no reliable digit and the two differ (mu by up to 1; measured on 2,134
    such cases). What the C still guarantees there is tested by the next test.
    """
    cmodel = cmodel_for_strategies
    got, expected = compiled_imm(steps, case), reference_imm(case, cmodel)
    info = _conditioning(case, cmodel, expected)
    assume(not info["degenerate"])
    scale = EPS * info["kappa"]
    estimates = 1e3 * scale * (1 + info["nu_over_x"])
    tolerances = {
        "xs_next": estimates,
        "xhat": estimates,
        "Ps_next": 1e3 * scale * (1 + info["pp_over_p"] + info["r_over_p"]),
        "mu_next": 1e-12 + 300 * scale * (1 + info["q"]),
        "u": 1e-11 + 10 * scale * (1 + info["q"]),
    }
    floors = {"u": imm_law_scale(case, expected, cmodel)}
    for name, tolerance in tolerances.items():
        error = relative_error(got[name], expected[name], floors.get(name, 0.0))
        assert error <= max(tolerance, 1e-10), (name, info)
    for name in ("y_hold_next", "measurement_skipped"):
        assert np.array_equal(got[name], expected[name])
    for u in (got["u"], expected["u"]):
        assert abs(u[0]) <= case.fields["u_max"]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=step_inputs("ill"))
def test_property_compiled_step_stays_valid_in_degenerate_regime(steps, case):
    """Where the backends are not compared (the reference's degenerate regime, previous test), the
    compiled step still returns finite estimates, covariances, xhat and u (|u| <= u_max), exactly
    symmetric covariances and a valid mu (sums to 1 within 1e-12, >= 0). Checked on the whole "ill"
    domain (about 40 % of its examples are degenerate)."""
    got = compiled_imm(steps, case)
    for name in ("xs_next", "Ps_next", "xhat", "u", "mu_next"):
        assert np.isfinite(got[name]).all(), name
    P = got["Ps_next"].reshape(R_MODES, 3, 3)
    assert np.array_equal(P, P.transpose(0, 2, 1))
    mu = got["mu_next"]
    assert (mu >= 0.0).all() and abs(mu.sum() - 1.0) <= 1e-12
    assert abs(got["u"][0]) <= case.fields["u_max"]


@needs_two_modes
@pytest.mark.parametrize("mu_floor", [0.0, 1e-6])
def test_compiled_mu_stays_valid_when_det_s_is_not_positive(cmodel, steps, mu_floor):
    """The C takes cbar_j / sqrt(det S_j) with det by cofactors, and in the degenerate regime rounding
    can make det S_j <= 0 (or leave the covariance-form update with a slightly indefinite P, which the
    next step turns into det S_j < 0). sqrt then gives NaN, which through C's NaN-ignoring fmax would
    make every mu NaN (mu_floor = 0, xhat NaN too) or silently [1/3, 1/3, 1/3] whatever the data
    (mu_floor > 0). In codegen.design.imm_graph.imm_cycle a mode whose cbar_j / sqrt(det S_j) is not
    finite and positive has likelihood 0 and takes no part in the shift of the exponents.

    Made deterministic with an indefinite P in mode 0 (eigenvalues -1, 0.01, 1: det S_0 < 0 exactly;
    outside the input contract, which is why the reference is not compared), transition = I (no mixing)
    and data from mode 2: mu is valid, mode 0 at the floor and mode 2 recognised, xhat finite."""
    rng = np.random.default_rng(2)
    for _ in range(5):
        V = _rotation(rng)
        P = (V * [-1.0, 1e-2, 1.0]) @ V.T
        P = 0.5 * (P + P.T)
        assert np.linalg.det(cmodel.F[0] @ P @ cmodel.F[0].T + 2e-6 * np.eye(3)) < 0.0
        z = cmodel.F[MODE_LAST] @ X0 + cmodel.G[MODE_LAST] * 500.0 + 1e-4 * rng.standard_normal(3)
        case = make_case(
            z,
            mu=np.full(R_MODES, 1 / R_MODES),
            Ps=np.stack([P] + [1e-6 * np.eye(3)] * MODE_LAST),
            u_prev=500.0,
            transition=np.eye(R_MODES),
            mu_floor=mu_floor,
        )
        got = compiled_imm(steps, case)
        for name in ("mu_next", "xhat", "xs_next", "Ps_next", "u"):
            assert np.isfinite(got[name]).all(), name
        assert_valid_mu(got["mu_next"], mu_floor)
        assert got["mu_next"][0] <= 2 * mu_floor and got["mu_next"][MODE_LAST] > 0.99


def test_scenario_z_limit_reaches_both_backends(tmp_path):
    """``controller.z_limit`` of the scenario file is the bound both laws and the IMM apply."""
    from smcimm.sim.scenario import parse_scenario
    from smcimm.sim.simulate import controller_setup

    data = scenario_data()
    data["controller"]["z_limit"] = 123.0
    models = controller_setup(parse_scenario(data, "z.toml"))
    assert models.smc.z_limit == 123.0 and models.imm.z_limit == 123.0
    from smcimm.sim.compiled import Tuning

    assert Tuning.from_setup(models).z_limit == 123.0
