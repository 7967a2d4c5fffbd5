"""Sensor faults (smcimm.sim.sensor_faults, the scenario's [[sensor_faults]]): the loader's checks, each
kind's effect on the measurement z_k, the backends' agreement with faults, and closed loops that stay
bounded through them."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from model.errors import ModelInputError
from smcimm.io import resources
from smcimm.sim.plant import draw_noise
from smcimm.sim.scenario import ScenarioError, load_scenario, parse_scenario
from smcimm.sim.sensor_faults import AFTER_FAULT_S, fault_windows, stuck_windows
from smcimm.sim.simulate import ReferenceBackend, controller_setup, rollout_inputs, simulate
from tests.conftest import scenario_data

STEPS = 600  # 60 ms: five plant-mode intervals of 12 ms, the first nominal
T = 1e-4

#: One fault of each kind (channels and windows chosen so that each kind's steps are known by hand).
FAULTS = {
    "dropout": {"channel": "position", "kind": "dropout", "start": 0.02, "end": 0.025, "value": "nan"},
    "stuck": {"channel": "velocity", "kind": "stuck", "start": 0.01, "end": 0.02, "value": "last"},
    "stuck_value": {"channel": "velocity", "kind": "stuck", "start": 0.03, "end": 0.035, "value": 0.01},
    "spike": {
        "channel": "acceleration",
        "kind": "spike",
        "start": 0.02,
        "end": 0.04,
        "amplitude": 1.0,
        "period_s": 0.005,
    },
    "spike_times": {
        "channel": "acceleration",
        "kind": "spike",
        "start": 0.02,
        "end": 0.04,
        "amplitude": -2.0,
        "times_s": [0.021, 0.03],
    },
    "bias": {"channel": "position", "kind": "bias", "start": 0.03, "end": 0.05, "offset": 1e-3},
    "drift": {"channel": "position", "kind": "drift", "start": 0.005, "end": 0.015, "rate_per_s": 0.1},
}


def _data(*faults: dict) -> dict:
    data = scenario_data(STEPS)
    data["sensor_faults"] = [copy.deepcopy(fault) for fault in faults]
    return data


def _scenario(*faults: dict):
    return parse_scenario(_data(*faults), "faults.toml")


# --- the loader -----------------------------------------------------------------------------------

INVALID = [
    ("not a list", None, {"sensor_faults": {"channel": "position"}}, "sensor_faults"),
    ("no kind", "dropout", {"kind": None}, "sensor_faults[0].kind"),
    ("unknown kind", "dropout", {"kind": "dropped"}, "sensor_faults[0].kind"),
    ("unknown channel", "dropout", {"channel": "pressure"}, "sensor_faults[0].channel"),
    ("channel as an index", "dropout", {"channel": 0}, "sensor_faults[0].channel"),
    ("unknown key", "bias", {"rate_per_s": 1.0}, "sensor_faults[0].rate_per_s"),
    ("missing parameter", "bias", {"offset": None}, "sensor_faults[0].offset"),
    ("negative start", "bias", {"start": -0.1}, "sensor_faults[0].start"),
    ("end before start", "bias", {"end": 0.02}, "sensor_faults[0].end"),
    ("end beyond the horizon", "bias", {"end": 1.0}, "sensor_faults[0].end"),
    ("no step inside", "bias", {"start": 0.03001, "end": 0.03009}, "sensor_faults[0]"),
    ("dropout value", "dropout", {"value": 0.0}, "sensor_faults[0].value"),
    ("stuck word", "stuck", {"value": "first"}, "sensor_faults[0].value"),
    ("stuck beyond z_limit", "stuck", {"value": 1e7}, "sensor_faults[0].value"),
    ("stuck last at step 0", "stuck", {"start": 0.0}, "sensor_faults[0].start"),
    ("zero bias", "bias", {"offset": 0.0}, "sensor_faults[0].offset"),
    ("zero drift", "drift", {"rate_per_s": 0.0}, "sensor_faults[0].rate_per_s"),
    ("non-finite bias", "bias", {"offset": float("nan")}, "sensor_faults[0].offset"),
    ("spike period and times", "spike", {"times_s": [0.021]}, "sensor_faults[0]"),
    ("spike period not > 0", "spike", {"period_s": 0.0}, "sensor_faults[0].period_s"),
    ("spike time outside", "spike_times", {"times_s": [0.021, 0.05]}, "sensor_faults[0].times_s[1]"),
    ("spike times decreasing", "spike_times", {"times_s": [0.03, 0.021]}, "sensor_faults[0].times_s[1]"),
]


@pytest.mark.parametrize(
    "fault, change, key", [case[1:] for case in INVALID], ids=[case[0] for case in INVALID]
)
def test_invalid_sensor_fault_is_a_one_line_error(fault, change, key):
    if fault is None:
        data = _data()
        data.update(change)
    else:
        entry = dict(FAULTS[fault])
        for name, value in change.items():
            if value is None:
                entry.pop(name)
            else:
                entry[name] = value
        data = _data(entry)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "bad.toml")
    message = str(info.value)
    assert isinstance(info.value, ModelInputError)
    assert "\n" not in message and message.startswith("bad.toml: ")
    assert info.value.key == key, message
    assert f"key '{key}': expected " in message


def test_overlapping_faults_of_one_channel_are_rejected_other_channels_may_overlap():
    with pytest.raises(
        ScenarioError, match=r"key 'sensor_faults\[1\]': expected no overlap with sensor_faults\[0\]"
    ):
        _scenario(FAULTS["bias"], dict(FAULTS["dropout"], start=0.045, end=0.055))
    assert len(_scenario(FAULTS["bias"], FAULTS["spike"], FAULTS["stuck"]).sensor_faults) == 3


def test_without_sensor_faults_the_scenario_is_unchanged():
    assert parse_scenario(scenario_data(STEPS), "plain.toml").sensor_faults == ()
    assert _scenario().sensor_faults == ()


def _write_extending(tmp_path, text: str, name: str = "faulty.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_extends_layers_a_fault_onto_a_base(tmp_path):
    base = resources.scenarios_dir() / "paper.toml"
    (tmp_path / "base.toml").write_bytes(base.read_bytes())
    path = _write_extending(
        tmp_path,
        'extends = "base"\nname = "base + bias"\n[controller]\nepsilon = 0.02\n'
        '[[sensor_faults]]\nchannel = "position"\nkind = "bias"\nstart = 0.5\nend = 1.0\noffset = 1e-3\n',
    )
    scenario, paper = load_scenario(path), load_scenario(base)
    assert scenario.name == "base + bias" and scenario.controller.epsilon == 0.02
    assert scenario.controller.u_max == paper.controller.u_max and scenario.faults == paper.faults
    assert scenario.sensor_faults[0].offset == 1e-3
    # provenance: the file's bytes, then its base's
    assert scenario.source == path.read_bytes() + b"\0" + base.read_bytes()
    # a bare name not next to the file is a bundled scenario
    other = _write_extending(tmp_path, 'extends = "paper"\nname = "bundled"\n', "other.toml")
    assert load_scenario(other).faults == paper.faults


@pytest.mark.parametrize(
    "text, expected",
    [
        ('extends = "no-such-scenario"\n', "expected an existing scenario file"),
        ("extends = 3\n", "expected the name or path of the scenario this one extends"),
        ('extends = "loop"\n', "expected a chain of at most 8 bases without a cycle"),
    ],
)
def test_bad_extends_is_a_one_line_error(tmp_path, text, expected):
    path = _write_extending(tmp_path, text, "loop.toml")
    with pytest.raises(ScenarioError, match=f"key 'extends': {expected}") as info:
        load_scenario(path)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("kind", ["dropout", "stuck", "spike", "bias", "drift"])
def test_bundled_sensor_fault_scenarios_extend_the_paper(kind):
    path = resources.scenarios_dir() / f"sensor_{kind}.toml"
    scenario, paper = load_scenario(path), load_scenario()
    (fault,) = scenario.sensor_faults
    assert fault.kind == kind and scenario.name.startswith("paper + ")
    # everything but the name, the file and the fault is the paper's
    same = {"name": paper.name, "path": paper.path, "source": paper.source, "sensor_faults": ()}
    assert repr(dataclasses.replace(scenario, **same)) == repr(paper)
    # the fault and the 0.5 s after it lie in the nominal mode, before the friction fault
    (window,) = fault_windows(scenario)
    assert scenario.faults[0].mode_index == 0
    assert window.after_stop * scenario.time.sample_time <= scenario.faults[0].end + 1e-12


# --- the effect on z ------------------------------------------------------------------------------


def _noise(scenario, seed: int = 3) -> np.ndarray:
    return draw_noise(scenario, seed)[1]


@pytest.mark.parametrize("name", ["dropout", "spike", "spike_times", "bias", "drift"])
def test_additive_faults_change_the_noise_exactly_on_their_steps(name):
    fault = FAULTS[name]
    scenario = _scenario(fault)
    clean, got = _noise(scenario), rollout_inputs(scenario, 3).measurement_noise
    expected, channel = clean.copy(), ("position", "velocity", "acceleration").index(fault["channel"])
    steps = np.arange(round(fault["start"] / T), round(fault["end"] / T))
    if name == "dropout":
        expected[steps, channel] = np.nan
    elif name == "bias":
        expected[steps, channel] += fault["offset"]
    elif name == "drift":
        expected[steps, channel] += fault["rate_per_s"] * (steps * T - fault["start"])
    else:
        times = fault.get("times_s") or np.arange(fault["start"], fault["end"] - 1e-12, fault["period_s"])
        spikes = [round(t / T) for t in times]
        assert len(spikes) == (2 if name == "spike_times" else 4)
        expected[spikes, channel] += fault["amplitude"]
    assert np.array_equal(got, expected, equal_nan=True)
    assert rollout_inputs(scenario, 3).stuck == ()


@pytest.fixture(scope="module")
def stuck_run():
    scenario = _scenario(FAULTS["stuck"], FAULTS["stuck_value"])
    return scenario, simulate(scenario, 3, "reference")


def test_stuck_channel_reads_its_value_and_the_other_channels_are_untouched(stuck_run):
    scenario, run = stuck_run
    (last, given), noise = stuck_windows(scenario), _noise(scenario)
    assert (last.first, last.end, last.value) == (100, 200, None) and (given.first, given.value) == (
        300,
        0.01,
    )
    for prefix in ("smc", "smc_imm"):
        x, z = run[f"{prefix}_x"], run[f"{prefix}_z"]
        for window, c in ((last, z[last.first - 1, 1]), (given, 0.01)):
            held = z[window.first : window.end, 1]
            # x + (c - x): c to within one rounding of the sum (half an ulp of the larger magnitude)
            bound = 0.5 * np.spacing(np.maximum(np.abs(x[window.first : window.end, 1]), abs(c)))
            assert np.all(np.abs(held - c) <= bound), prefix
            assert np.array_equal(
                held, x[window.first : window.end, 1] + (c - x[window.first : window.end, 1])
            )
        outside = np.ones(STEPS, dtype=bool)
        outside[100:200] = outside[300:350] = False
        assert np.array_equal(z[outside, 1], x[outside, 1] + noise[outside, 1])
        assert np.array_equal(z[:, [0, 2]], x[:, [0, 2]] + noise[:, [0, 2]])
    assert not run["smc_imm_skipped"].any()  # a stuck reading is valid: nothing is held or skipped


def test_dropout_is_held_by_both_laws_and_skipped_by_the_imm():
    scenario = _scenario(FAULTS["dropout"])
    run = simulate(scenario, 3, "reference")
    steps = np.zeros(STEPS, dtype=bool)
    steps[200:250] = True
    assert np.array_equal(run["smc_imm_skipped"], steps)
    assert np.isnan(run["smc_z"][200:250, 0]).all() and np.isfinite(run["smc_u"]).all()


# --- backends -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def every_fault():
    faults = [FAULTS[name] for name in ("dropout", "stuck", "stuck_value", "spike_times", "drift")]
    faults.append(dict(FAULTS["bias"], channel="velocity", start=0.045, end=0.055))
    return _scenario(*faults)


def _assert_close(got: dict, expected: dict, tolerance: float) -> None:
    assert set(got) == set(expected)
    for key, value in expected.items():
        assert got[key].shape == value.shape and got[key].dtype == value.dtype, key
        if value.dtype == bool:
            assert np.array_equal(got[key], value), key
        else:
            finite = np.isfinite(value)
            assert np.array_equal(finite, np.isfinite(got[key])), key
            scale = np.maximum(np.abs(value[finite]), 1e-300)
            assert np.max(np.abs(got[key][finite] - value[finite]) / scale, initial=0.0) <= tolerance, key


@pytest.mark.parametrize("controller", ["smc", "smc_imm"])
def test_compiled_backend_agrees_with_the_reference_through_every_fault(every_fault, controller):
    from smcimm.sim.compiled import CompiledBackend

    inputs, setup = rollout_inputs(every_fault, 5), controller_setup(every_fault)
    assert len(inputs.stuck) == 2
    expected = getattr(ReferenceBackend(), f"rollout_{controller}")(inputs, setup)
    got = getattr(CompiledBackend(), f"rollout_{controller}")(inputs, setup)
    # the tolerance of the fault-free comparison (tests/sim/compiled/test_compiled_backend.py): the C and
    # numpy evaluate the same expressions in other orders
    _assert_close(got, expected, 1e-8)


def test_measured_rollout_with_additive_faults_is_the_rollout_bit_for_bit():
    from smcimm.sim.compiled import CompiledBackend

    scenario = _scenario(FAULTS["dropout"], FAULTS["spike"], FAULTS["drift"])
    backend = CompiledBackend()
    measured = simulate(scenario, 2, backend)
    assert measured.measures is not None  # the measured rollout ran: the faults are in its noise
    inputs, setup = rollout_inputs(scenario, 2), controller_setup(scenario)
    for controller in ("smc", "smc_imm"):
        plain = getattr(backend, f"rollout_{controller}")(inputs, setup)
        for key, value in plain.items():
            assert np.array_equal(measured[f"{controller}_{key}"], value, equal_nan=value.dtype != bool), key


def test_single_precision_backend_runs_stuck_sensors_block_by_block(every_fault):
    from smcimm.sim.compiled import SingleClosedLoop
    from smcimm.sim.compiled.faulted import rollout_stuck
    from smcimm.sim.compiled.rollout import ImmInit, Tuning

    inputs, setup = rollout_inputs(every_fault, 5), controller_setup(every_fault)
    imm = ImmInit(inputs.initial_estimate, setup.initial_covariance, setup.mode_probabilities0)
    args = (inputs.plant_coefficients, inputs.initial_state, imm, Tuning.from_setup(setup))
    got = rollout_stuck(SingleClosedLoop("smc_imm", *args), inputs)
    x, z = got["x"], got["z"]
    (last, given) = inputs.stuck
    for window, c in ((last, z[last.first - 1, 1]), (given, given.value)):
        held, true = z[window.first : window.end, 1], x[window.first : window.end, 1]
        assert np.all(np.abs(held - c) <= 0.5 * np.spacing(np.maximum(np.abs(true), abs(c))))
    outside = np.ones(STEPS, dtype=bool)
    outside[last.first : last.end] = outside[given.first : given.end] = False
    V = inputs.measurement_noise
    assert np.array_equal(z[outside], x[outside] + V[outside], equal_nan=True)
    assert np.array_equal(z[:, [0, 2]], x[:, [0, 2]] + V[:, [0, 2]], equal_nan=True)
    assert np.isfinite(got["u"]).all() and got["skipped"].sum() == 50  # the dropout's steps


# --- nothing diverges -----------------------------------------------------------------------------


def test_closed_loops_stay_bounded_through_every_fault(every_fault):
    run = simulate(every_fault, 5, "compiled")
    for prefix in ("smc", "smc_imm"):
        u, x = run[f"{prefix}_u"], run[f"{prefix}_x"]
        assert np.isfinite(u).all() and np.all(np.abs(u) <= every_fault.controller.u_max)
        assert np.isfinite(x).all()
        # position within 5 mm of x_d over the run (fault-free: ~0.1 mm; the 1 mm faults move it ~1 mm)
        assert np.max(np.abs(run["xd"][:, 0] - x[:, 0])) < 5e-3, prefix
    assert AFTER_FAULT_S == 0.5
