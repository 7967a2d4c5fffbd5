"""Closed-loop simulation (smcimm.sim.simulate) and metrics (smcimm.study.metrics) on a short scenario."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from smcimm.control import imm_cycle, imm_init, smc_control, smc_imm_control
from smcimm.io.matrices import state_names
from smcimm.sim.plant import coefficient_table, draw_noise, plant_step
from smcimm.sim.scenario import parse_scenario
from smcimm.sim.simulate import (
    TIMESERIES_KEYS,
    ReferenceBackend,
    controller_setup,
    get_backend,
    register_backend,
    rollout_inputs,
    simulate,
)
from smcimm.study.metrics import aggregate_metrics, dump_metrics, seed_metrics
from tests.conftest import mode_names, scenario_data

STEPS = 3000


def short_scenario_data(steps: int = STEPS) -> dict:
    """The paper scenario on a short horizon, adapted to the generated modes, every mode in turn."""
    return scenario_data(steps, intervals=len(mode_names()))


@pytest.fixture(scope="module")
def scenario():
    return parse_scenario(short_scenario_data(), "short.toml")


@pytest.fixture(scope="module")
def run(scenario):
    return simulate(scenario, seed=0)


def test_timeseries_keys_and_shapes(run):
    assert set(run) == set(TIMESERIES_KEYS)
    n, r = STEPS, len(mode_names())
    shapes = {
        "t": (n,),
        "mode": (n,),
        "xd": (n, 3),
        "smc_x": (n, 3),
        "smc_z": (n, 3),
        "smc_u": (n,),
        "smc_imm_x": (n, 3),
        "smc_imm_z": (n, 3),
        "smc_imm_u": (n,),
        "smc_imm_mu": (n, r),
        "smc_imm_skipped": (n,),
        "imm_F": (r, 3, 3),
        "imm_G": (r, 3),
        "imm_Q": (3, 3),
        "imm_R": (3, 3),
        "imm_transition": (r, r),
        "imm_mu0": (r,),
        "imm_x0": (3,),
        "imm_P0": (3, 3),
    }
    assert {key: run[key].shape for key in shapes} == shapes
    assert run["smc_imm_skipped"].dtype == bool and not run["smc_imm_skipped"].any()
    assert all(np.all(np.isfinite(run[key])) for key in TIMESERIES_KEYS if key != "smc_imm_skipped")


def test_timeseries_convention(scenario, run):
    T, r = scenario.time.sample_time, len(mode_names())
    np.testing.assert_allclose(run["t"], np.arange(STEPS) * T, rtol=4 * np.finfo(float).eps, atol=0)
    np.testing.assert_array_equal(run["smc_imm_mu"][0], run["imm_mu0"])  # mu[0] = mu0
    np.testing.assert_array_equal(run["imm_mu0"], np.eye(1, r)[0])
    np.testing.assert_array_equal(run["imm_x0"], run["xd"][0])
    expected = np.zeros(r, dtype=int)  # every mode in turn
    for fault in scenario.faults:
        expected[fault.mode_index] += round(fault.end / T) - round(fault.start / T)
    assert np.array_equal(np.bincount(run["mode"], minlength=r), expected) and expected.min() > 0
    _, v = draw_noise(scenario, 0)
    for prefix in ("smc", "smc_imm"):  # z[k] measures x[k]; both controllers see the same noise
        np.testing.assert_array_equal(run[f"{prefix}_z"], run[f"{prefix}_x"] + v)
        np.testing.assert_array_equal(run[f"{prefix}_x"][0], run["xd"][0])
    np.testing.assert_allclose(run["smc_imm_mu"].sum(axis=1), 1.0, rtol=0, atol=1e-12)


def test_first_steps_follow_the_loop_ordering(scenario, run):
    """u[k] acts at step k; mu[1] comes from the IMM cycle with u[0] and z[1]."""
    models = controller_setup(scenario)
    xd = run["xd"]
    desired_1 = rollout_inputs(scenario, 0).desired[1]
    assert run["smc_u"][0] == smc_control(
        run["smc_z"][0], xd[0], desired_1, models.F[0], models.G[0], models.smc
    )
    state = imm_init(models.imm, run["imm_x0"], run["imm_P0"], run["imm_mu0"])
    assert run["smc_imm_u"][0] == smc_imm_control(
        run["smc_imm_z"][0], xd[0], desired_1, run["imm_mu0"], models.F, models.G, models.smc
    )
    state, skipped = imm_cycle(state, run["smc_imm_u"][0], run["smc_imm_z"][1], models.imm)
    np.testing.assert_array_equal(run["smc_imm_mu"][1], state.mode_probabilities)
    w, _ = draw_noise(scenario, 0)
    row = tuple(coefficient_table(scenario)[run["mode"][0]])
    x1 = np.array(plant_step(row, *run["smc_x"][0], run["smc_u"][0])) + w[0]
    np.testing.assert_array_equal(run["smc_x"][1], x1)


def test_same_seed_same_result_different_seed_different(scenario, run):
    again = simulate(scenario, seed=0)
    assert all(np.array_equal(run[key], again[key]) for key in TIMESERIES_KEYS)
    other = simulate(scenario, seed=1)
    mu = ("smc_imm_mu",) if len(mode_names()) > 1 else ()  # one mode: mu = [1] whatever the noise
    for key in ("smc_x", "smc_z", "smc_u", "smc_imm_x", "smc_imm_u", *mu):
        assert not np.array_equal(run[key], other[key]), key


def test_non_finite_measurements_are_held_and_skipped(scenario):
    inputs = rollout_inputs(scenario, 0)
    noise = inputs.measurement_noise.copy()
    noise[[5, 6, 700], 1] = np.nan
    noise[900] = np.inf
    inputs = dataclasses.replace(inputs, measurement_noise=noise)
    result = ReferenceBackend().rollout_smc_imm(inputs, controller_setup(scenario))
    assert np.flatnonzero(result["skipped"]).tolist() == [5, 6, 700, 900]
    assert np.all(np.isfinite(result["u"])) and np.all(np.isfinite(result["x"]))
    assert np.all(np.isfinite(ReferenceBackend().rollout_smc(inputs, controller_setup(scenario))["u"]))


def test_unknown_backend(scenario):
    with pytest.raises(ValueError, match="unknown backend"):
        get_backend("quantum")


def test_a_registered_backend_is_used(scenario, run, monkeypatch):
    import smcimm.sim.simulate

    monkeypatch.setattr(smcimm.sim.simulate, "_BACKENDS", dict(smcimm.sim.simulate._BACKENDS))  # undone after
    calls = []

    class Recording(ReferenceBackend):
        name = "recording"

        def rollout_smc(self, inputs, models):
            calls.append(inputs.steps)
            return super().rollout_smc(inputs, models)

    register_backend("recording", Recording)
    result = simulate(scenario, seed=0, backend="recording")
    assert calls == [STEPS] and np.array_equal(result["smc_u"], run["smc_u"])


@pytest.mark.parametrize(
    "section, key, value", [("controller", "input", "estimate"), ("modelling_error", "where", "controller")]
)
def test_scenario_variants_run(section, key, value, run, tmp_path, monkeypatch):
    from smcimm.sim.simulate import controller_setup
    from smcimm.sim.variant_trees import generate_variant, needs_variant

    monkeypatch.setenv("SMCIMM_BUILD_DIR", str(tmp_path))
    data = short_scenario_data(1000)
    data["faults"] = [{"mode": mode_names()[0], "start": 0.0, "end": 0.1}]
    data[section][key] = value
    scenario = parse_scenario(data, "variant.toml")
    assert needs_variant(scenario) == (key == "where")
    setup = controller_setup(scenario, generate_variant(scenario) if needs_variant(scenario) else None)
    variant = simulate(scenario, seed=0, setup=setup)
    assert not np.array_equal(variant["smc_imm_u"], run["smc_imm_u"][:1000])
    if key == "where":  # controller-side error: the IMM models are re-linearised with B x 1.2
        assert variant["imm_F"][0, 2, 2] < run["imm_F"][0, 2, 2]
    assert np.all(np.isfinite(variant["smc_imm_x"]))


def test_metrics_schema(run, tmp_path):
    per_seed = [seed_metrics(run, 0), seed_metrics(run, 1)]
    metrics = aggregate_metrics(per_seed, "short", STEPS, "reference")
    assert list(metrics) == [
        "scenario",
        "steps",
        "seeds",
        "backend",
        "controllers",
        "improvement",
        "per_seed",
    ]
    assert (metrics["scenario"], metrics["steps"], metrics["seeds"], metrics["backend"]) == (
        "short",
        STEPS,
        2,
        "reference",
    )
    for name in ("smc", "smc_imm"):
        entry = metrics["controllers"][name]
        assert set(entry["rmse"]) == set(entry["max_abs"]) == set(state_names())
        assert entry["du_rms"] > 0
    assert set(metrics["controllers"]["smc_imm"]) == {"rmse", "max_abs", "du_rms", "mode_accuracy"}
    assert set(metrics["controllers"]["smc"]) == {"rmse", "max_abs", "du_rms"}
    assert 0.0 <= metrics["controllers"]["smc_imm"]["mode_accuracy"] <= 1.0
    for state in state_names():
        entry = metrics["improvement"][state]
        ratio = per_seed[0]["smc"]["rmse"][state] / per_seed[0]["smc_imm"]["rmse"][state]
        assert entry["mean"] == pytest.approx(ratio) and entry["ci95"] == pytest.approx([ratio, ratio])
        assert "Student t" in entry["ci_method"]
    # metrics.json: the records' fields in order (None left out), the interval as a list
    dump_metrics(metrics, tmp_path / "m.json")
    written = json.loads((tmp_path / "m.json").read_text())
    assert list(written["per_seed"][0]) == ["seed", "smc", "smc_imm", "improvement"]
    assert list(written["controllers"]["smc_imm"]) == ["rmse", "max_abs", "du_rms", "mode_accuracy"]
    assert list(written["improvement"]["position"]) == ["mean", "ci95", "ci_method"]
    assert written["improvement"]["position"]["ci95"] == list(metrics.improvement["position"].ci95)
    single = aggregate_metrics(per_seed[:1], "short", STEPS, "reference")["improvement"]["position"]
    assert single.ci95 == (single.mean, single.mean) and "single seed" in single.ci_method


def test_metrics_values(run):
    metrics = seed_metrics(run, 0)
    error = run["xd"] - run["smc_x"]
    assert metrics["smc"]["rmse"]["position"] == pytest.approx(math.sqrt(np.mean(error[:, 0] ** 2)))
    assert metrics["smc"]["max_abs"]["velocity"] == pytest.approx(np.max(np.abs(error[:, 1])))
    assert metrics["smc_imm"]["du_rms"] == pytest.approx(math.sqrt(np.mean(np.diff(run["smc_imm_u"]) ** 2)))
    accuracy = np.mean(np.argmax(run["smc_imm_mu"], axis=1) == run["mode"])
    assert metrics["smc_imm"]["mode_accuracy"] == pytest.approx(accuracy)


def test_t_interval_over_seeds():
    from smcimm.study.metrics import improvement_interval

    result = improvement_interval([3.0, 4.0, 5.0])
    half = 4.302652729911275 * 1.0 / math.sqrt(3)  # t_{0.975, 2} * s / sqrt(n), s = 1
    assert result["mean"] == pytest.approx(4.0)
    assert result["ci95"] == pytest.approx([4.0 - half, 4.0 + half])


def test_run_setup_is_a_pure_record(scenario):
    """Two builds are equal records (not one kept object); the gain is the law's along x_d, what the
    measured rollouts would compute from the recorded tuning; passing the record changes no result."""
    from smcimm.sim.run_setup import run_setup
    from smcimm.study.sliding_audit import trajectory_gain, tuning_of

    setup = controller_setup(scenario)
    first, second = run_setup(scenario, setup), run_setup(scenario, setup)
    assert first is not second
    for field in dataclasses.fields(first):
        a, b = getattr(first, field.name), getattr(second, field.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b)
            assert not a.flags.writeable
    assert run_setup(scenario).gain is None
    run = simulate(scenario, 0, setup=setup)
    law = tuning_of(run)
    expected = trajectory_gain(
        scenario.desired_states[:-1],
        law["sliding_surface"],
        law["F_tilde_max"],
        law["G_tilde_max"],
        law["u_max"],
        law["v_max"],
        law["gain_offset"],
    )
    np.testing.assert_array_equal(first.gain, expected)  # bit for bit: the same values, the same order
    again = simulate(scenario, 0, setup=setup, run=first)
    for key in TIMESERIES_KEYS:
        np.testing.assert_array_equal(again[key], run[key])


def test_timeseries_file_is_the_records_fields(run, tmp_path):
    """save writes what ``numpy.savez`` of the keys wrote (same bytes); load gives the arrays back and
    names a missing key in its one-line error."""
    from smcimm.study.timeseries import Timeseries, TimeseriesFileError

    path, plain = tmp_path / "timeseries.npz", tmp_path / "plain.npz"
    run.save(path)
    np.savez(plain, **{key: run[key] for key in TIMESERIES_KEYS})
    assert path.read_bytes() == plain.read_bytes()
    with np.load(path) as data:
        assert tuple(data.files) == TIMESERIES_KEYS
    loaded = Timeseries.load(path)
    assert loaded.measures is None
    for key in TIMESERIES_KEYS:
        np.testing.assert_array_equal(loaded[key], run[key])
        assert loaded[key].dtype == run[key].dtype
    np.savez(plain, **{key: run[key] for key in TIMESERIES_KEYS if key != "imm_P0"})
    with pytest.raises(TimeseriesFileError, match="plain.npz: key 'imm_P0'"):
        Timeseries.load(plain)
    (tmp_path / "text.npz").write_text("not a zip")
    with pytest.raises(TimeseriesFileError, match="text.npz: expected a timeseries"):
        Timeseries.load(tmp_path / "text.npz")
