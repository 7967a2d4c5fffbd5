"""The simulated plant (smcimm.sim.plant): step equations, fault schedule, noise."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import model
from smcimm.io.matrices import load_matrices
from smcimm.sim.plant import (
    coefficient_table,
    draw_noise,
    mode_sequence,
    noise_scale,
    plant_coefficients,
    plant_parameters,
    plant_step,
)
from smcimm.sim.scenario import parse_scenario
from tests.conftest import mode_names, model_scenario, scenario_data

MODE_NAMES = mode_names()


@pytest.fixture(scope="module")
def scenario():
    """The paper scenario, adapted to the generated modes (tests/conftest.py)."""
    return model_scenario()


def _random_states(count: int, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    states = rng.uniform([0.0, -0.1, -5.0], [0.14335, 0.1, 5.0], size=(count, 3))
    states[0, 1] = 0.0  # sign(0) = 0: no friction
    return states, rng.uniform(-1000.0, 1000.0, size=count)


@pytest.mark.parametrize("mode_index", range(len(MODE_NAMES)))
def test_step_equals_linear_model_plus_friction_term(mode_index):
    """Without modelling error the plant is F x + G u of the generated matrices plus (5.3)'s sign term."""
    matrices, parameters = load_matrices(), model.load_parameters()
    name = matrices.mode_names[mode_index]
    p = plant_parameters(parameters, name)
    coefficients = plant_coefficients(p)
    for x, u in zip(*_random_states(50)):
        expected = matrices.F[mode_index] @ x + matrices.G[mode_index] * u
        expected[2] += model.coulomb_term(list(x), p, np)
        # Both sums of terms up to ~20 m/s^2 that can cancel: atol a few eps of the terms' size.
        scale = (np.abs(matrices.F[mode_index]) @ np.abs(x) + np.abs(matrices.G[mode_index]) * abs(u)).max()
        np.testing.assert_allclose(
            plant_step(coefficients, *x, u), expected, rtol=1e-12, atol=64 * np.finfo(float).eps * scale
        )


def test_step_equals_model_eha_step_with_modelling_error(scenario):
    table = coefficient_table(scenario)
    for index, name in enumerate(scenario.matrices.mode_names):
        p = plant_parameters(scenario.parameters, name, {"B": 1.2})
        for x, u in zip(*_random_states(50, seed=index)):
            expected = model.eha_step(list(x), u, p, np)
            scale = (
                np.abs(scenario.matrices.F[index]) @ np.abs(x) + np.abs(scenario.matrices.G[index]) * abs(u)
            ).max()
            np.testing.assert_allclose(
                plant_step(tuple(table[index]), *x, u),
                expected,
                rtol=1e-13,
                atol=64 * np.finfo(float).eps * scale,
            )


def test_modelling_error_moves_to_the_controller_side(scenario):
    data = scenario_data()
    data["modelling_error"]["where"] = "controller"
    exact = coefficient_table(parse_scenario(data, "controller.toml"))
    nominal = [
        plant_coefficients(plant_parameters(scenario.parameters, n)) for n in scenario.matrices.mode_names
    ]
    np.testing.assert_array_equal(exact, np.array(nominal))
    assert not np.array_equal(exact, coefficient_table(scenario))  # paper: B x 1.2 in the plant


def test_parameters_are_mode_multipliers_times_factors(scenario):
    for name, multipliers in scenario.parameters.modes:
        for key, nominal in scenario.parameters.physical.items():
            expected = nominal * multipliers.get(key, 1.0)
            assert plant_parameters(scenario.parameters, name)[key] == pytest.approx(expected, rel=1e-15)
            assert plant_parameters(scenario.parameters, name, {key: 1.2})[key] == pytest.approx(
                expected * 1.2, rel=1e-15
            )


def test_coefficients_refuse_a_model_they_cannot_represent(monkeypatch):
    p = plant_parameters(model.load_parameters(), "normal")
    original = model.eha_step

    def with_extra_term(x, u, params, backend):
        result = original(x, u, params, backend)
        result[2] = result[2] + 1e-3 * x[0] ** 2
        return result

    monkeypatch.setattr(model, "eha_step", with_extra_term)
    with pytest.raises(RuntimeError, match="disagrees with model.eha_step"):
        plant_coefficients(p)


def test_mode_sequence_follows_the_fault_schedule(scenario):
    modes = mode_sequence(scenario.faults, scenario.time)
    assert modes.shape == (scenario.time.steps,)
    for fault in scenario.faults:
        start, end = (round(t / scenario.time.sample_time) for t in (fault.start, fault.end))
        assert np.all(modes[start:end] == fault.mode_index)


def test_noise_is_drawn_up_front_w_then_v(scenario):
    short = dataclasses.replace(scenario, time=dataclasses.replace(scenario.time, steps=500))
    w, v = draw_noise(short, 3)
    rng = np.random.default_rng(3)
    expected_w = rng.standard_normal((500, 3)) @ np.linalg.cholesky(short.plant.process_noise_covariance).T
    expected_v = (
        rng.standard_normal((500, 3)) @ np.linalg.cholesky(short.plant.measurement_noise_covariance).T
    )
    # Same draws in the same order; the products may round differently (BLAS kernel), hence 4 eps.
    eps = np.finfo(float).eps
    np.testing.assert_allclose(
        w, noise_scale(short) * expected_w, rtol=4 * eps, atol=4 * eps * np.abs(w).max()
    )
    np.testing.assert_allclose(v, expected_v, rtol=4 * eps, atol=4 * eps * np.abs(v).max())
    assert noise_scale(short) == short.time.sample_time  # "sample_time": T w_k of (5.1)-(5.3)
    w_again, v_again = draw_noise(short, 3)
    assert np.array_equal(w, w_again) and np.array_equal(v, v_again)
    assert not np.array_equal(v, draw_noise(short, 4)[1])


def test_additive_noise_scaling(scenario):
    additive = dataclasses.replace(
        scenario, plant=dataclasses.replace(scenario.plant, noise_scaling="additive")
    )
    assert noise_scale(additive) == 1.0 and noise_scale(scenario) == scenario.time.sample_time


def test_diagonal_noise_is_the_matrix_product_bit_for_bit(scenario):
    """A diagonal covariance is scaled in place: every product's other terms are exact zeros, so the
    numbers are those of ``normals @ chol(cov).T`` exactly, on any IEEE-754 machine."""
    short = dataclasses.replace(scenario, time=dataclasses.replace(scenario.time, steps=700))
    assert not np.count_nonzero(
        short.plant.process_noise_covariance - np.diag(np.diag(short.plant.process_noise_covariance))
    )
    w, v = draw_noise(short, 5)
    rng = np.random.default_rng(5)
    expected_w = rng.standard_normal((700, 3)) @ np.linalg.cholesky(short.plant.process_noise_covariance).T
    expected_v = (
        rng.standard_normal((700, 3)) @ np.linalg.cholesky(short.plant.measurement_noise_covariance).T
    )
    assert np.array_equal(w, noise_scale(short) * expected_w) and np.array_equal(v, expected_v)
    assert w.flags.c_contiguous and v.flags.c_contiguous and w.shape == v.shape == (700, 3)
