"""Scenario loading and validation (smcimm.sim.scenario), and the desired trajectory
(smcimm.sim.trajectory)."""

from __future__ import annotations

import copy
import math
from fractions import Fraction

import numpy as np
import pytest
import tomllib

from model import load_parameters, mode_prior
from model.errors import ModelInputError
from smcimm.sim.scenario import ScenarioError, load_scenario, parse_scenario, to_toml
from smcimm.sim.trajectory import DesiredTrajectory, desired_trajectory
from tests.conftest import mode_names, scenario_data

R = len(mode_names())


def _explicit(data: dict) -> dict:
    """``data`` with the IMM's transition and mu0 written out as arrays (r x r, r)."""
    scenario = parse_scenario(data, "explicit.toml")
    data["imm"]["transition"] = scenario.imm.transition.tolist()
    data["imm"]["mode_probabilities0"] = scenario.imm.mode_probabilities0.tolist()
    return data


@pytest.fixture(scope="module")
def paper_data() -> dict:
    """The paper scenario adapted to the generated modes (tests/conftest.py), arrays written out."""
    return _explicit(scenario_data())


@pytest.mark.paper_modes
def test_paper_scenario_loads_with_the_spec_defaults():
    scenario = load_scenario()
    assert scenario.name == "paper"
    assert scenario.time.steps == 80000 and scenario.time.sample_time == 1e-4
    assert math.isclose(scenario.time.horizon, 8.0)
    assert [(f.mode, f.start, f.end) for f in scenario.faults] == [
        ("normal", 0.0, 1.5),
        ("friction", 1.5, 3.0),
        ("leakage", 3.0, 4.5),
        ("friction", 4.5, 6.0),
        ("normal", 6.0, 8.0),
    ]
    assert scenario.trajectory == DesiredTrajectory(offset=0.071675, amplitude=0.05, period=4.0, shape="sine")
    assert dict(scenario.modelling_error.factors) == {"B": 1.2} and scenario.modelling_error.where == "plant"
    assert scenario.plant.noise_scaling == "sample_time" and scenario.plant.initial_state is None
    np.testing.assert_array_equal(scenario.plant.process_noise_covariance, 1e-6 * np.eye(3))
    np.testing.assert_array_equal(scenario.imm.mode_probabilities0, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(np.diag(scenario.imm.transition), 0.999)
    np.testing.assert_allclose(
        scenario.controller.v_max, 3 * np.sqrt(np.diag(scenario.plant.measurement_noise_covariance))
    )
    assert (scenario.controller.epsilon, scenario.controller.u_max) == (0.01, 1000.0)


def test_to_toml_round_trips(paper_data):
    assert tomllib.loads(to_toml(paper_data)) == paper_data
    compact = scenario_data()
    compact["imm"]["transition"], compact["imm"]["mode_probabilities0"] = {"stay": 0.999}, "first mode"
    assert tomllib.loads(to_toml(compact)) == compact


@pytest.mark.parametrize("stay", [0.999, 0.5, 1.0])
def test_compact_transition_and_first_mode(paper_data, stay):
    """``transition = { stay = p }``: p on the diagonal, (1 - p) / (r - 1) elsewhere (rows sum to 1);
    ``mode_probabilities0 = "first mode"``: [1, 0, ..., 0]; for any number of modes r."""
    data = copy.deepcopy(paper_data)
    data["imm"]["transition"], data["imm"]["mode_probabilities0"] = {"stay": stay}, "first mode"
    if stay == 1.0 and R > 1:  # Pi = I: no other mode reachable from the first
        with pytest.raises(ScenarioError, match="imm.mode_probabilities0"):
            parse_scenario(data, "compact.toml")
        return
    imm = parse_scenario(data, "compact.toml").imm
    # off the diagonal: (1 - p) / (r - 1) of the decimal p as written, rounded once
    other = float((1 - Fraction(str(stay))) / (R - 1)) if R > 1 else 1.0
    expected = np.full((R, R), other)
    np.fill_diagonal(expected, stay if R > 1 else 1.0)
    np.testing.assert_array_equal(imm.transition, expected)
    np.testing.assert_allclose(imm.transition.sum(axis=1), 1.0, rtol=0, atol=R * np.finfo(float).eps)
    np.testing.assert_array_equal(imm.mode_probabilities0, np.eye(1, R)[0])


@pytest.mark.parametrize(
    "value, key",
    [
        ({"stay": 1.5}, "imm.transition.stay"),
        ({"stay": 0.0}, "imm.transition.stay"),
        ({"stay": "high"}, "imm.transition.stay"),
        ({"stay": 0.9, "rest": 0.1}, "imm.transition.rest"),
        ({}, "imm.transition.stay"),
    ],
)
def test_invalid_compact_transition(paper_data, value, key):
    data = copy.deepcopy(paper_data)
    data["imm"]["transition"] = value
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "bad.toml")
    assert info.value.key == key and "\n" not in str(info.value)


def test_stay_form_gives_the_written_matrix_bit_for_bit(paper_data):
    """``{ stay = 0.999 }`` with three modes is the matrix with 0.0005 written out, to the bit: the
    off-diagonal entries come from the decimal 0.999 (binary arithmetic gives 0.0005000000000000004)."""
    written = [[0.999 if i == j else 0.0005 for j in range(3)] for i in range(3)]
    assert mode_prior.stay_transition([0.999] * 3) == written
    assert (1.0 - 0.999) / 2 != 0.0005  # the rounding the decimal computation avoids
    data = copy.deepcopy(paper_data)
    data["imm"]["transition"] = {"stay": 0.999}
    if R == 3:
        assert parse_scenario(data, "compact.toml").imm.transition.tolist() == written


def test_stay_per_mode_and_named_initial_mode(paper_data):
    """``{ stay = { MODE = p } }``: row i has p_i on its diagonal, (1 - p_i) / (r - 1) elsewhere;
    ``mode_probabilities0`` as a mode name or a table of some modes (the others 0)."""
    names = mode_names()
    data = copy.deepcopy(paper_data)
    stays = {name: 0.999 - 0.001 * i for i, name in enumerate(names)}
    data["imm"]["transition"] = {"stay": stays}
    data["imm"]["mode_probabilities0"] = names[-1]
    imm = parse_scenario(data, "per-mode.toml").imm
    if R > 1:
        np.testing.assert_array_equal(np.diag(imm.transition), list(stays.values()))
        for i, p in enumerate(stays.values()):
            others = np.delete(imm.transition[i], i)
            np.testing.assert_array_equal(others, float((1 - Fraction(str(p))) / (R - 1)))
    np.testing.assert_array_equal(imm.mode_probabilities0, np.eye(R)[R - 1])
    data["imm"]["mode_probabilities0"] = {names[0]: 1.0}
    np.testing.assert_array_equal(parse_scenario(data, "t.toml").imm.mode_probabilities0, np.eye(1, R)[0])


def _first(value, first: str):
    """``value`` with the key FIRST, at any depth, renamed to the nominal mode ``first``."""
    if not isinstance(value, dict):
        return value
    return {(first if k == "FIRST" else k): _first(v, first) for k, v in value.items()}


@pytest.mark.parametrize(
    "transition, mu0, key",
    [
        ({"stay": {"nosuchmode": 0.99}}, "first mode", "imm.transition.stay.nosuchmode"),
        ({"stay": {"FIRST": 1.5}}, "first mode", "imm.transition.stay.FIRST"),
        ({"stay": {}}, "first mode", "imm.transition.stay.FIRST"),
        ({"stay": 0.999}, "nosuchmode", "imm.mode_probabilities0"),
        ({"stay": 0.999}, {"nosuchmode": 1.0}, "imm.mode_probabilities0.nosuchmode"),
        ({"stay": 0.999}, {"FIRST": 0.5}, "imm.mode_probabilities0"),
        ({"stay": 0.999}, {"FIRST": -0.5}, "imm.mode_probabilities0.FIRST"),
    ],
)
def test_invalid_per_mode_prior(paper_data, transition, mu0, key):
    """Unknown mode names, a probability outside [0, 1], a mode without a stay probability and a mu0
    not summing to 1 are one-line errors naming the key (FIRST: the nominal mode's name)."""
    first = mode_names()[0]
    data = copy.deepcopy(paper_data)
    data["imm"]["transition"], data["imm"]["mode_probabilities0"] = (
        _first(transition, first),
        _first(mu0, first),
    )
    key = key.replace("FIRST", first)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "bad.toml")
    assert info.value.key == key and "\n" not in str(info.value)


def _set(data: dict, dotted: str, value) -> None:
    """Set (or, with value=DELETE, remove) a dotted key; list indices are written [i]."""
    *parents, last = dotted.replace("[", ".").replace("]", "").split(".")
    node = data
    for part in parents:
        node = node[int(part)] if part.isdigit() else node[part]
    key = int(last) if last.isdigit() else last
    if value is DELETE:
        del node[key]
    else:
        node[key] = value


DELETE = object()
_EYE = [[1e-6, 0.0, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 1e-6]]

# (case id, dotted key to change, new value, key expected in the message)
INVALID_CASES = [
    ("missing-section", "imm", DELETE, "imm"),
    ("unknown-section", "extra", 1, "extra"),
    ("missing-key", "controller.epsilon", DELETE, "controller.epsilon"),
    ("unknown-key", "plant.colour", "red", "plant.colour"),
    ("empty-name", "name", "", "name"),
    ("non-numeric", "controller.epsilon", "small", "controller.epsilon"),
    ("boolean-is-not-a-number", "trajectory.period_s", True, "trajectory.period_s"),
    ("non-finite-scalar", "trajectory.amplitude_m", math.nan, "trajectory.amplitude_m"),
    (
        "non-finite-matrix-entry",
        "plant.process_noise_covariance[0][0]",
        math.inf,
        "plant.process_noise_covariance[0][0]",
    ),
    (
        "matrix-wrong-shape",
        "imm.process_noise_covariance",
        [[1e-6, 0.0], [0.0, 1e-6]],
        "imm.process_noise_covariance",
    ),
    # The IMM's arrays, written for the generated number of modes r (None: the case needs r >= 2).
    (
        "transition-negative-entry",
        "imm.transition[0]",
        [1.1] + [-0.1 / (R - 1)] * (R - 1) if R > 1 else None,
        "imm.transition[0][1]",
    ),
    ("transition-row-sum", "imm.transition[0]", [0.99] + [0.0] * (R - 1), "imm.transition[0]"),
    (
        "transition-wrong-size",
        "imm.transition",
        np.full((R + 1, R + 1), 1 / (R + 1)).tolist(),
        "imm.transition",
    ),
    (
        "mode-unreachable",
        "imm.transition",
        [[1 / (R - 1)] * (R - 1) + [0.0]] * R if R > 1 else None,
        f"imm.transition[*][{R - 1}]",
    ),
    (
        "mode-unreachable-from-mu0",
        "imm.transition",
        (0.5 * (np.eye(R)[0] + np.eye(R))).tolist() if R > 1 else None,
        "imm.mode_probabilities0",
    ),
    ("mu0-not-summing-to-1", "imm.mode_probabilities0", [0.9] + [0.0] * (R - 1), "imm.mode_probabilities0"),
    (
        "mu0-negative",
        "imm.mode_probabilities0",
        [1.2, -0.2] + [0.0] * (R - 2) if R > 1 else None,
        "imm.mode_probabilities0[1]",
    ),
    ("mu0-wrong-length", "imm.mode_probabilities0", [1.0] + [0.0] * R, "imm.mode_probabilities0"),
    (
        "covariance-not-symmetric",
        "plant.measurement_noise_covariance",
        [[1e-6, 1e-7, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 1e-6]],
        "plant.measurement_noise_covariance",
    ),
    (
        "covariance-not-positive-definite",
        "imm.initial_covariance",
        [[1e-6, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1e-6]],
        "imm.initial_covariance",
    ),
    (
        "covariance-indefinite",
        "imm.measurement_noise_covariance",
        [[1e-6, 2e-6, 0.0], [2e-6, 1e-6, 0.0], [0.0, 0.0, 1e-6]],
        "imm.measurement_noise_covariance",
    ),
    ("faults-empty", "faults", [], "faults"),
    ("fault-missing-key", "faults[1].end", DELETE, "faults[1].end"),
    ("fault-unknown-mode", "faults[1].mode", "overheating", "faults[1].mode"),
    ("fault-not-starting-at-0", "faults[0].start", 0.1, "faults[0].start"),
    ("fault-not-ordered", "faults[1].end", 1.0, "faults[1].end"),
    ("fault-not-contiguous", "faults[2].start", 3.1, "faults[2].start"),
    ("fault-beyond-horizon", "faults[4].end", 9.0, "faults[4].end"),
    ("fault-schedule-short-of-horizon", "faults[4].end", 7.0, "faults[4].end"),
    ("trajectory-above-stroke", "trajectory.amplitude_m", load_parameters().physical["stroke"], "trajectory"),
    ("trajectory-below-zero", "trajectory.offset_m", 0.03, "trajectory"),
    ("trajectory-non-positive-period", "trajectory.period_s", 0.0, "trajectory.period_s"),
    ("trajectory-unknown-shape", "trajectory.shape", "zigzag", "trajectory.shape"),
    ("z-limit-zero", "controller.z_limit", 0.0, "controller.z_limit"),
    ("z-limit-above-max", "controller.z_limit", 1e11, "controller.z_limit"),
    ("sample-time-zero", "time.sample_time_s", 0.0, "time.sample_time_s"),
    ("sample-time-negative", "time.sample_time_s", -1e-4, "time.sample_time_s"),
    ("sample-time-not-the-matrices", "time.sample_time_s", 2e-4, "time.sample_time_s"),
    ("horizon-zero-steps", "time.steps", 0, "time.steps"),
    ("horizon-negative-steps", "time.steps", -5, "time.steps"),
    ("horizon-fractional-steps", "time.steps", 80000.5, "time.steps"),
    ("epsilon-zero", "controller.epsilon", 0.0, "controller.epsilon"),
    ("epsilon-negative", "controller.epsilon", -0.01, "controller.epsilon"),
    ("u-max-zero", "controller.u_max_rad_s", 0.0, "controller.u_max_rad_s"),
    ("u-max-negative", "controller.u_max_rad_s", -1000.0, "controller.u_max_rad_s"),
    ("v-max-negative", "controller.v_max", [3e-3, -1e-3, 3e-3], "controller.v_max[1]"),
    ("v-max-wrong-length", "controller.v_max", [3e-3, 3e-3], "controller.v_max"),
    ("unknown-noise-scaling", "plant.noise_scaling", "per_second", "plant.noise_scaling"),
    ("unknown-controller-input", "controller.input", "oracle", "controller.input"),
    ("unknown-error-location", "modelling_error.where", "everywhere", "modelling_error.where"),
    (
        "unknown-error-parameter",
        "modelling_error.factors",
        {"friction": 1.2},
        "modelling_error.factors.friction",
    ),
    ("non-positive-error-factor", "modelling_error.factors", {"B": 0.0}, "modelling_error.factors.B"),
    ("initial-state-wrong-shape", "plant.initial_state", [0.07, 0.0], "plant.initial_state"),
    ("initial-estimate-not-desired", "imm.initial_estimate", "xd", "imm.initial_estimate"),
    ("mu-floor-zero", "imm.mu_floor", 0.0, "imm.mu_floor"),
    ("mu-floor-too-large", "imm.mu_floor", 1.0 / R, "imm.mu_floor"),
]


@pytest.mark.parametrize(
    "dotted, value, key", [case[1:] for case in INVALID_CASES], ids=[case[0] for case in INVALID_CASES]
)
def test_invalid_scenario_raises_one_line_error(paper_data, dotted, value, key):
    if value is None:
        pytest.skip("the case needs at least two modes")
    data = copy.deepcopy(paper_data)
    _set(data, dotted, value)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "bad.toml")
    message = str(info.value)
    assert isinstance(info.value, ModelInputError)
    assert "\n" not in message and message.startswith("bad.toml: ")
    assert info.value.key == key, message
    assert f"key '{key}': expected " in message


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ScenarioError, match=r"key '\(file\)': expected a readable TOML file"):
        load_scenario(tmp_path / "missing.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("name = [unclosed\n")
    with pytest.raises(
        ScenarioError, match=r"broken.toml, line 1, column \d+: key 'name': expected valid TOML"
    ):
        load_scenario(broken)


def test_explicit_initial_states_are_accepted(paper_data):
    data = copy.deepcopy(paper_data)
    data["plant"]["initial_state"] = [0.07, 0.0, 0.0]
    data["imm"]["initial_estimate"] = [0.071, 0.0, 0.0]
    scenario = parse_scenario(data, "ok.toml")
    np.testing.assert_array_equal(scenario.plant.initial_state, [0.07, 0.0, 0.0])
    np.testing.assert_array_equal(scenario.imm.initial_estimate, [0.071, 0.0, 0.0])


def test_desired_trajectory_shape_and_exact_derivatives():
    trajectory = DesiredTrajectory(offset=0.071675, amplitude=0.05, period=4.0)
    xd = desired_trajectory(trajectory, 1e-4, 80000)
    assert xd.shape == (80001, 3)
    omega = 2 * math.pi / 4.0
    t = np.arange(80001) * 1e-4
    np.testing.assert_allclose(xd[:, 0], 0.071675 + 0.05 * np.sin(omega * t), rtol=0, atol=1e-15)
    np.testing.assert_allclose(xd[:, 1], 0.05 * omega * np.cos(omega * t), rtol=0, atol=1e-15)
    np.testing.assert_allclose(xd[:, 2], -(omega**2) * (xd[:, 0] - 0.071675), rtol=0, atol=1e-14)
    # numerical derivatives agree to O(T^2) (central differences)
    np.testing.assert_allclose(np.gradient(xd[:, 0], 1e-4)[1:-1], xd[1:-1, 1], atol=1e-9)
    np.testing.assert_allclose(np.gradient(xd[:, 1], 1e-4)[1:-1], xd[1:-1, 2], atol=1e-8)
    assert abs(xd[10000, 1]) < 1e-15 and abs(xd[30000, 1]) < 1e-15  # velocity zero at t = 1 s, 3 s


def test_quintic_trajectory_is_consistent_and_turns_where_the_sine_does():
    trajectory = DesiredTrajectory(offset=0.071675, amplitude=0.05, period=4.0, shape="quintic")
    T, n = 1e-4, 80000
    xd = desired_trajectory(trajectory, T, n)
    # Exact derivatives: the finite differences of position and velocity match velocity and acceleration.
    np.testing.assert_allclose(np.diff(xd[:, 0]) / T, 0.5 * (xd[1:, 1] + xd[:-1, 1]), atol=2e-6)
    np.testing.assert_allclose(np.diff(xd[:, 1]) / T, 0.5 * (xd[1:, 2] + xd[:-1, 2]), atol=2e-4)
    for turn in (1.0, 3.0, 5.0, 7.0):  # rests with zero velocity and acceleration at the turning points
        k = int(round(turn / T))
        assert abs(xd[k, 1]) < 1e-9 and abs(xd[k, 2]) < 1e-6
        assert abs(abs(xd[k, 0] - 0.071675) - 0.05) < 1e-12
    assert xd[:, 0].min() >= 0.071675 - 0.05 - 1e-12 and xd[:, 0].max() <= 0.071675 + 0.05 + 1e-12
    np.testing.assert_allclose(xd[0], [0.071675, 0.05 * 2 * 1.875 / 2.0, 0.0], atol=1e-12)
