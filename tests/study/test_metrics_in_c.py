"""smcimm.study.metrics_in_c: the metrics the measured C rollout accumulates are numpy's, number for
number."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np
import pytest

from smcimm.sim.scenario import parse_scenario
from smcimm.sim.simulate import controller_setup, get_backend, simulate
from smcimm.study.metrics import seed_metrics
from smcimm.study.metrics_in_c import (
    AUDIT_OFFSETS,
    AUDIT_SIZE,
    HEAD,
    MEASURE_OFFSETS,
    audit_vector,
    finite,
    run_marks,
)
from smcimm.study.sliding_audit import HOLD_LIMIT
from smcimm.study.sweep_metrics import high_frequency_rms, study_row
from tests.conftest import mode_names, scenario_data


@pytest.fixture(scope="module")
def compiled():
    from smcimm.errors import BackendUnavailableError

    try:
        return get_backend("compiled")
    except BackendUnavailableError as exc:
        pytest.skip(str(exc))


def _scenario(steps: int, **controller):
    data = scenario_data(steps, intervals=len(mode_names()))
    data["controller"].update(controller)
    return parse_scenario(data, "short.toml")


def _same(a, b) -> bool:
    """Equal, NaN equal to NaN, at any depth (the numbers must be identical, not close)."""
    if isinstance(a, Mapping):  # dicts and the metrics' records, key order included
        return isinstance(b, Mapping) and list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def _both(run) -> tuple[dict, dict]:
    """(the run's metrics from its measures, numpy's from its arrays)."""
    assert run.measures is not None
    plain = dataclasses.replace(run, measures=None)  # the arrays alone: numpy's functions
    names = mode_names()
    return (
        {"seed": seed_metrics(run, 3, names), "study": study_row(run)},
        {"seed": seed_metrics(plain, 3, names), "study": study_row(plain)},
    )


@pytest.mark.parametrize("steps", [34_000, 3000])
def test_measured_metrics_are_numpys(compiled, steps):
    # 34,000 steps: past 3.3 s, so the misclassification near 3 s is counted, not NaN.
    scenario = _scenario(steps)
    measured, numpy_ = _both(simulate(scenario, 3, compiled, controller_setup(scenario)))
    assert _same(measured, numpy_)
    assert steps < 33_000 or math.isfinite(measured["study"]["misclassified_near_3s"])


@pytest.mark.parametrize("steps", [2, 9, 130, 1001])
def test_measured_metrics_on_short_horizons(compiled, steps):
    # The pairwise sums' small-block and split branches, a horizon without fault switches.
    scenario = _scenario(steps)
    measured, numpy_ = _both(simulate(scenario, 1, compiled, controller_setup(scenario)))
    assert _same(measured, numpy_)


def test_measured_metrics_when_smc_imm_acts_on_the_estimate(compiled):
    scenario = _scenario(3000, input="estimate")
    measured, numpy_ = _both(simulate(scenario, 0, compiled, controller_setup(scenario)))
    assert measured["seed"]["sliding"]["max_excursion"]["smc_imm"] is None
    assert _same(measured, numpy_)


def test_the_reference_backend_has_no_measures():
    scenario = _scenario(50)
    assert simulate(scenario, 0, "reference", controller_setup(scenario)).measures is None


def test_non_finite_sums_reject_the_measures():
    values = np.zeros(HEAD)
    assert finite(values)
    for index in (0, 1, 2, 6, 9, 11):  # squares, du^2, mu error, mu sum
        bad = values.copy()
        bad[index] = np.nan if index % 2 else np.inf
        assert not finite(bad)


def test_mode_steps_count_the_sequence():
    mode = np.array([0, 0, 1, 1, 1, 2, 0, 0, 2, 2])
    marks = run_marks(mode, np.arange(len(mode)) * 0.1)
    for first in range(len(mode) + 1):
        for end in range(first, len(mode) + 1):
            assert marks.mode_steps(first, end, 3) == np.bincount(mode[first:end], minlength=3).tolist()


def test_high_frequency_rms_is_the_high_passed_signals():
    # Parseval against the inverse transform of the zeroed spectrum: two orders of summing the same
    # N-term energy, each within ~log2(N) eps relative of it.
    rng = np.random.default_rng(5)
    for n in (2, 3, 101, 1000, 4001):
        u = rng.standard_normal(n) + 3.0
        for cutoff in (0.0, 50.0, 2500.0, 5000.0, 9000.0):
            spectrum = np.fft.rfft(u - u.mean())
            spectrum[np.fft.rfftfreq(n, 1e-4) < cutoff] = 0.0
            expected = math.sqrt(np.mean(np.fft.irfft(spectrum, n=n) ** 2))
            assert math.isclose(high_frequency_rms(u, 1e-4, cutoff), expected, rel_tol=1e-13, abs_tol=1e-15)


def test_measured_metrics_with_held_measurements(compiled, monkeypatch):
    # NaN, inf and beyond-the-bound components in V: the loop holds them as numpy's held_measurement does.
    import smcimm.sim.simulate as simulate_module

    draw = simulate_module.draw_noise

    def with_bad_readings(scenario, seed):
        W, V = draw(scenario, seed)
        for k, i, bad in ((0, 1, np.nan), (5, 0, np.inf), (6, 0, -np.inf), (700, 2, 1e9), (701, 2, np.nan)):
            V[k, i] = bad
        return W, V

    monkeypatch.setattr(simulate_module, "draw_noise", with_bad_readings)
    scenario = _scenario(3000)
    run = simulate(scenario, 2, compiled, controller_setup(scenario))
    assert run["smc_imm_skipped"].sum() == 4  # k = 0 has no IMM cycle to skip
    measured, numpy_ = _both(run)
    assert _same(measured, numpy_)


def test_the_audit_holds_readings_beyond_the_runs_own_z_limit(compiled, monkeypatch):
    # Readings between the scenario's z_limit (10) and the default bound (1e6): the law held them, and
    # so do both audits, from the recorded tuning_z_limit; the default bound would audit another y.
    import smcimm.sim.simulate as simulate_module

    draw = simulate_module.draw_noise

    def with_large_readings(scenario, seed):
        W, V = draw(scenario, seed)
        V[700:703, 2] = 50.0
        return W, V

    monkeypatch.setattr(simulate_module, "draw_noise", with_large_readings)
    scenario = _scenario(3000, z_limit=10.0)
    run = simulate(scenario, 2, compiled, controller_setup(scenario))
    assert float(run["tuning_z_limit"]) == 10.0 and run["smc_imm_skipped"].sum() == 3
    measured, numpy_ = _both(run)
    assert _same(measured, numpy_)
    # audited with the default bound instead of the run's, the held readings differ
    default = dataclasses.replace(run, measures=None, tuning_z_limit=np.array(HOLD_LIMIT))
    assert not _same(seed_metrics(default, 3, mode_names())["sliding"], measured["seed"]["sliding"])


def test_a_run_with_a_non_finite_state_is_measured_by_numpy(compiled, monkeypatch):
    # The C maxima ignore NaN where numpy's propagate it: such a run carries no measures.
    import smcimm.sim.simulate as simulate_module

    draw = simulate_module.draw_noise

    def with_nan_process_noise(scenario, seed):
        W, V = draw(scenario, seed)
        W[100, 0] = np.nan
        return W, V

    monkeypatch.setattr(simulate_module, "draw_noise", with_nan_process_noise)
    scenario = _scenario(300)
    run = simulate(scenario, 0, compiled, controller_setup(scenario))
    assert run.measures is None and np.isnan(run["smc_x"][101:, 0]).all()
    assert math.isnan(seed_metrics(run, 0, mode_names())["smc"]["max_abs"]["position"])


def test_measured_outputs_keep_mu_two_dimensional_for_one_mode():
    """The measured rollout names its outputs as the chunked one does: mu (n, r) also for r = 1."""
    from smcimm.sim.compiled.rollout import named_outputs, output_arrays

    arrays, z = output_arrays(5, (3, 1, 1, 1))
    arrays[3][:] = [0.0, 1.0, 0.0, 0.0, 1.0]
    out = named_outputs("smc_imm", arrays, z, 1)
    assert out["mu"].shape == (5, 1) and out["x"].shape == (5, 3) and out["z"].shape == (5, 3)
    assert out["skipped"].tolist() == [False, True, False, False, True]
    assert set(named_outputs("smc", arrays[:2], z, 1)) == {"x", "z", "u"}


def test_the_offsets_are_the_measured_rollouts():
    """The layout of the audit constants and of the measures' head, written once for the C
    (``SMCIMM_A_*``, ``SMCIMM_M_*`` in the generated rollout) and once here, is the same; the audit
    vector fills every slot."""
    import re

    from smcimm.io.matrices import DEFAULT_MATRICES_FILE

    text = (DEFAULT_MATRICES_FILE.parent / "smcimm_rollout.c").read_text()
    defines = {
        (m.group(1), m.group(2)): int(m.group(3))
        for m in re.finditer(r"^#define SMCIMM_([AM])_(\w+) (\d+)$", text, flags=re.M)
    }
    assert {name: offset for (kind, name), offset in defines.items() if kind == "A"} == AUDIT_OFFSETS
    assert {name: offset for (kind, name), offset in defines.items() if kind == "M"} == MEASURE_OFFSETS
    tuning = {
        "sliding_surface": np.array([2500.0, 100.0, 1.0]),
        "F_tilde_max": np.eye(3),
        "G_tilde_max": np.ones(3),
        "u_max": 1000.0,
        "v_max": np.full(3, 3e-3),
        "epsilon": 0.01,
    }
    vector = audit_vector(tuning, np.array([0.07, 0.0, 0.0]), True, 1e6)
    assert vector.shape == (AUDIT_SIZE,) and np.isfinite(vector).all()
