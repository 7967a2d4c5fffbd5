"""The CasADi graphs of codegen.design.controller_graph / codegen.design.closed_loop_graph in the CasADi VM
(no C compiler needed).

The compiled code is tested in tests/sim/compiled/test_compiled_backend.py (the NaN policy in particular:
SX may fold expressions such as ``x == x``, so only the compiled code is authoritative there).
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

import model
from codegen.design import closed_loop_graph as cl
from codegen.design import controller_graph as ctl
from codegen.design.controller_graph import ControllerConstants, tuning_layout, tuning_size
from codegen.emit.firmware_api import controller_outputs
from smcimm.io.matrices import load_matrices
from smcimm.sim.plant import coefficient_table, plant_coefficients, plant_parameters, plant_step
from tests.conftest import model_scenario
from tests.controller_cases import (
    IMM_INPUTS,
    SMC_INPUTS,
    columns,
    output_floor,
    random_cases,
    reference_smc,
    reference_smc_imm,
    relative_error,
)

TOLERANCE = 1e-10
IMM_OUTPUTS = ("xs_next", "Ps_next", "mu_next", "xhat", "u", "y_hold_next", "measurement_skipped")


@pytest.fixture(scope="module")
def cmodel() -> ControllerConstants:
    return ControllerConstants.from_document(load_matrices())


def test_tuning_layout_is_contiguous():
    layout = tuning_layout(3)
    stops = [s.start for s in layout.values()][1:] + [tuning_size(3)]
    assert [s.stop for s in layout.values()] == stops
    assert tuning_size(3) == 8 + 9 + 18  # 8 scalars (z_limit included), Pi 3x3, Q and R
    assert tuning_size(2) == 8 + 4 + 18


def test_model_from_document_and_matrices_agree(cmodel):
    import json

    from smcimm.io.matrices import DEFAULT_MATRICES_FILE

    other = ControllerConstants.from_document(json.loads(DEFAULT_MATRICES_FILE.read_text()))
    for name in ("F", "G", "C", "F_tilde_max", "G_tilde_max"):
        assert np.array_equal(getattr(other, name), getattr(cmodel, name))


def test_zero_cg_is_rejected(cmodel):
    bad = dataclasses.replace(cmodel, G=np.zeros_like(cmodel.G))
    with pytest.raises(ValueError, match="C G is zero"):
        ctl.smc_step_function(bad)


def _vm_outputs(function: ca.Function, cases, names) -> dict[str, np.ndarray]:
    outs = function.map(len(cases))(*columns(cases, names))
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    return {n: np.array(o).T for n, o in zip(function.name_out(), outs)}


def test_vm_smc_imm_step_matches_reference(cmodel):
    cases = random_cases(40, cmodel, seed=11)
    got = _vm_outputs(ctl.smc_imm_step_function(cmodel), cases, IMM_INPUTS)
    for i, case in enumerate(cases):
        outputs = reference_smc_imm(case, cmodel)
        for name, expected in outputs.items():  # u: relative to its terms (it can cancel)
            floor = output_floor(name, case, outputs, cmodel)
            assert relative_error(got[name][i], expected, floor) <= TOLERANCE, (case.category, name)


def test_vm_smc_step_matches_reference(cmodel):
    cases = random_cases(40, cmodel, seed=12)
    got = _vm_outputs(ctl.smc_step_function(cmodel), cases, SMC_INPUTS)
    for i, case in enumerate(cases):
        outputs = reference_smc(case, cmodel)
        for name, expected in outputs.items():
            floor = output_floor(name, case, outputs, cmodel)
            assert relative_error(got[name][i], expected, floor) <= TOLERANCE, (case.category, name)


def test_specialised_steps_compute_only_their_branch(cmodel):
    """The update-only and prediction-only steps are smaller graphs than the spec's step, with no
    measurement test and no exp in the prediction-only one; an unknown specialisation is an error."""
    sizes = {m: ctl.smc_imm_step_function(cmodel, measurement=m).n_instructions() for m in ctl.MEASUREMENTS}
    assert sizes["held"] < sizes["valid"] < sizes["any"]
    held = ctl.smc_imm_step_function(cmodel, measurement="held")
    assert not any(held.instruction_id(k) == ca.OP_EXP for k in range(held.n_instructions()))
    case = random_cases(1, cmodel, seed=5)[0]
    case.z[0] = np.nan
    args = [a[:, 0] for a in columns([case], IMM_INPUTS)]
    general = dict(zip(IMM_OUTPUTS, ctl.smc_imm_step_function(cmodel)(*args)))
    valid = dict(zip(IMM_OUTPUTS, ctl.smc_imm_step_function(cmodel, measurement="valid")(*args)))
    assert float(general["y_hold_next"][0]) == case.y_hold[0] and float(general["measurement_skipped"]) == 1
    assert np.isnan(float(valid["y_hold_next"][0])) and float(valid["measurement_skipped"]) == 0  # no test
    with pytest.raises(ValueError, match="measurement: expected one of"):
        ctl.smc_imm_step_function(cmodel, measurement="sometimes")


def test_first_step_uses_mu0_without_cycle(cmodel):
    from smcimm.control import SMCConfig, hold_measurement, smc_imm_control

    f = ctl.smc_imm_first_function(cmodel)
    for case in random_cases(5, cmodel, seed=13):
        u, y, xhat = f(case.z, case.xd, case.xd_next, case.mu, case.xs.ravel(), case.y_hold, case.tuning)
        held = hold_measurement(case.z, case.y_hold)
        expected_xhat = case.mu @ case.xs
        target = expected_xhat if case.fields["use_estimate"] else held
        smc = SMCConfig(
            cmodel.C,
            cmodel.F_tilde_max,
            cmodel.G_tilde_max,
            case.fields["u_max"],
            case.fields["v_max"],
            case.fields["epsilon"],
        )
        expected = smc_imm_control(target, case.xd, case.xd_next, case.mu, cmodel.F, cmodel.G, smc)
        assert relative_error(np.array(u), expected, 1e-9) <= TOLERANCE
        assert np.array_equal(np.array(y).ravel(), held)
        assert relative_error(np.array(xhat), expected_xhat) <= 1e-14


def test_plant_step_matches_model_eha_step_casadi_backend():
    """The coefficient-form plant graph against model.eha_step evaluated with the casadi backend."""
    params = model.load_parameters()
    f = cl.plant_step_function()
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u")
    rng = np.random.default_rng(3)
    for mode in params.mode_names:
        p = plant_parameters(params, mode, {"B": 1.2})
        reference = ca.Function("eha", [x, u], [ca.vertcat(*model.eha_step([x[0], x[1], x[2]], u, p, ca))])
        coefficients = np.array(plant_coefficients(p))
        for _ in range(50):
            xv = rng.normal(size=3) * [0.05, 0.1, 2.0]
            xv[1] = rng.choice([xv[1], 0.0, 1e-12])
            uv = rng.uniform(-1000, 1000)
            got = np.array(f(xv, uv, coefficients)).ravel()
            assert relative_error(got, np.array(reference(xv, uv)).ravel()) <= 1e-12
            assert np.array_equal(got, plant_step(tuple(coefficients), *xv, uv))  # same arithmetic


def test_vm_rollout_first_step_and_ordering(cmodel):
    """mu[0] = mu0 and skipped[0] = 0; x[k+1] from the plant with u[k] and W[k]."""
    scenario = model_scenario()
    table = coefficient_table(scenario)
    r = scenario.matrices.n_modes
    n = 12
    rng = np.random.default_rng(4)
    xd = np.linspace([0.07, 0.01, 0.0], [0.0701, 0.01, 0.0], n + 1)
    W, V = rng.normal(size=(n, 3)) * 1e-7, rng.normal(size=(n, 3)) * 1e-3
    V[5, 1] = np.nan
    mode = np.array([0] * 6 + [min(1, r - 1)] * 6, dtype=float)
    from smcimm.io.generated_manifest import load_manifest
    from smcimm.sim.compiled.rollout import ImmInit, Tuning, closed_loop_state

    mu0 = np.arange(r, 0.0, -1.0) / np.arange(r, 0.0, -1.0).sum()  # unequal weights, sum 1
    state = closed_loop_state(load_manifest(), "smc_imm", xd[0], ImmInit(xd[0], mu0=mu0))
    f = cl.vm_rollout_function(cmodel, "smc_imm", n)
    x, u, mu, skipped, _ = (
        np.array(v).T for v in f(state, Tuning().vector(), table.ravel(), xd.T, W.T, V.T, mode[None, :])
    )
    eps = np.finfo(float).eps  # the graph may sum mu0 and evaluate the plant in another order
    np.testing.assert_allclose(mu[0], mu0 / mu0.sum(), rtol=4 * r * eps, atol=0)
    assert skipped[0, 0] == 0.0 and skipped[5, 0] == 1.0 and skipped.sum() == 1.0
    x_next = np.array(plant_step(tuple(table[0]), *x[3], u[3, 0])) + W[3]
    np.testing.assert_allclose(x[4], x_next, rtol=8 * eps, atol=8 * eps * np.abs(x_next).max())


def test_generated_controller_files_are_deterministic_and_location_free():
    import json

    from smcimm.io.matrices import DEFAULT_MATRICES_FILE

    document = json.loads(DEFAULT_MATRICES_FILE.read_text())
    first = controller_outputs(document, document["source_hash"])
    assert first == controller_outputs(document, document["source_hash"])
    assert {
        "smcimm_step.c",
        "smcimm_step.h",
        "smcimm_rollout.c",
        "smcimm_embedded.c",
        "smcimm_embedded.h",
        "smcimm_embedded_f32.c",
        "smcimm_embedded_f32.h",
        "example_main.c",
        "smcimm.mk",
        "smcimm.cmake",
    } <= set(first)
    for name, content in first.items():
        text = content.decode()
        comment = "#" if name.endswith((".mk", ".cmake")) else "//"
        assert (
            text.startswith(f"{comment} DO NOT EDIT") and document["source_hash"] in text.splitlines()[1]
        ), name
        assert "/tmp" not in text and "/work" not in text, name
