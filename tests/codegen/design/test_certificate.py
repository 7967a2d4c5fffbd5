"""codegen.design.certificate: the symbolic sliding recursion, checked against the simulated closed loop."""

from __future__ import annotations

import numpy as np
import pytest
import sympy

from codegen.design.certificate import TERM_NAMES, derive_recursion, evaluate_terms
from model.parameters import PHYSICAL_SCHEMA
from smcimm.sim.plant import plant_parameters
from smcimm.sim.scenario import parse_scenario
from smcimm.sim.simulate import controller_setup, rollout_inputs, simulate
from smcimm.study.sliding_audit import controller_matrices, law_quantities
from tests.sim.test_simulate import short_scenario_data

STEPS = 600


@pytest.mark.parametrize("controller, r", [("smc", 1), ("smc_imm", 3), ("smc_imm", 4)])
def test_lumped_uncertainty_is_the_sum_of_its_terms(controller, r):
    rec = derive_recursion(controller, r)
    assert tuple(rec.terms) == TERM_NAMES
    assert sympy.expand(sympy.cancel(rec.lumped - sum(rec.terms.values()))) == 0
    # The recursion: s_{k+1} = s_k - K_c sat - C w_k, with s_{k+1} from the plant step of model.eha_step.
    assert sympy.expand(rec.s_next - (rec.s_k - rec.symbols["K_c"] * rec.symbols["sat"] - rec.lumped)) == 0


def test_mode_mixing_vanishes_when_the_model_is_the_true_mode():
    rec = derive_recursion("smc_imm", 3)
    F = rec.symbols["F"]
    mixing = rec.terms["mode_mixing"].subs(dict(zip(rec.symbols["F_m"], F[1])))
    one_hot = {rec.symbols["mu"][0]: 0, rec.symbols["mu"][1]: 1}
    assert sympy.expand(mixing.subs(one_hot)) == 0
    assert sympy.expand(mixing.subs({rec.symbols["mu"][0]: 1, rec.symbols["mu"][1]: 0})) != 0


@pytest.fixture(scope="module")
def closed_loop():
    scenario = parse_scenario(short_scenario_data(STEPS), "short.toml")
    return scenario, simulate(scenario, seed=3), rollout_inputs(scenario, 3), controller_setup(scenario)


def _plant_parameters_per_step(scenario, modes):
    error = scenario.modelling_error
    factors = error.factors if error.where == "plant" else None
    table = [plant_parameters(scenario.parameters, name, factors) for name in scenario.matrices.mode_names]
    return {name: np.array([table[m][name] for m in modes]) for name in [*PHYSICAL_SCHEMA, "T"]}


@pytest.mark.parametrize("controller", ["smc", "smc_imm"])
def test_recursion_matches_the_simulated_closed_loop(closed_loop, controller):
    scenario, run, inputs, models = closed_loop
    m = scenario.matrices
    n = STEPS - 1  # s_{k+1} needs y_{k+1}: steps 0..N-2
    x, y, u = run[f"{controller}_x"], run[f"{controller}_z"], run[f"{controller}_u"]
    xd = inputs.desired
    mu = run["smc_imm_mu"] if controller == "smc_imm" else None
    F_hat, G_hat = controller_matrices(models.F, models.G, mu)
    q = law_quantities(
        y,
        xd[:STEPS],
        xd[1 : STEPS + 1],
        F_hat,
        G_hat,
        m.sliding_surface,
        m.F_tilde_max,
        m.G_tilde_max,
        models.smc.u_max,
        models.smc.v_max,
        models.smc.epsilon,
    )
    modes = run["mode"][:n]
    values = {
        "x": x[:n],
        "u": u[:n],
        "xd_k": xd[:n],
        "xd_next": xd[1 : n + 1],
        "y_k": y[:n],
        "y_next": y[1 : n + 1],
        "w": inputs.process_noise[:n],
        "C": m.sliding_surface,
        "K_c": q["K_c"][:n],
        "sat": q["sat"][:n],
        "F": models.F if controller == "smc_imm" else models.F[:1],
        "G": models.G if controller == "smc_imm" else models.G[:1],
        "F_m": models.F[modes],
        "G_m": models.G[modes],
        "p": _plant_parameters_per_step(scenario, modes),
    }
    if mu is not None:
        values["mu"] = mu[:n]
    terms = evaluate_terms(controller, values)
    recursion = q["s"][:n] - q["K_c"][:n] * q["sat"][:n] - sum(terms.values())
    # Rounding: every quantity is a sum of products of C (|C| <= 2500) with states, F entries (<= 74) and
    # u G (<= 14); the largest such partial sum bounds the absolute rounding. 1e3 eps of it is generous
    # for the ~50 operations involved and still 1e6 times smaller than the terms checked.
    C = np.abs(m.sliding_surface)
    scale = (
        np.abs(x[:n]) + np.abs(y[:n]) + np.abs(x[1 : n + 1]) + np.abs(y[1 : n + 1]) + np.abs(xd[1 : n + 1])
    ) @ C
    scale = 100.0 * scale + np.abs(q["K_c"][:n]) + np.abs(u[:n]) * 0.014 * C[2]
    np.testing.assert_array_less(np.abs(recursion - q["s"][1 : n + 1]), 1e3 * np.finfo(float).eps * scale)
    # The check is not vacuous: the terms are large against the tolerance, and the noise terms are the
    # largest.
    assert np.max(np.abs(sum(terms.values()))) > 1e6 * np.max(1e3 * np.finfo(float).eps * scale)
    assert np.mean(np.abs(terms["noise_k"])) > np.mean(np.abs(terms["coulomb"]))


@pytest.mark.paper  # the coverage ratios of the paper's F1-F3 and (5.9)
def test_paper_model_bound_coverage_in_the_committed_json():
    import json

    from codegen.settings import DEFAULT_OUT_DIR

    coverage = {
        c["mode"]: c
        for c in json.loads((DEFAULT_OUT_DIR / "eha_matrices.json").read_text())["bound_coverage"]
    }
    assert list(coverage) == ["normal", "friction", "leakage"]
    assert coverage["normal"] == {"mode": "normal", "covered": True, "worst_ratio": 0.0, "entry": None}
    # F_tilde_max = 0.8 |F2 - F1|: the friction mode itself deviates by 1 / 0.8 of the bound.
    assert not coverage["friction"]["covered"] and coverage["friction"]["worst_ratio"] == pytest.approx(
        1.25, rel=1e-12
    )
    # |F3 - F1| at [3,2] = 32.51 against 8.67.
    assert coverage["leakage"] == {
        "mode": "leakage",
        "covered": False,
        "entry": "F[3,2]",
        "worst_ratio": pytest.approx(32.5106 / 8.66948, rel=1e-5),
    }


@pytest.mark.slow  # three generations of user models
@pytest.mark.paper  # adds a mode to the paper's parameters and checks its deviation from the paper's F1
def test_codegen_warns_naming_an_uncovered_user_mode(tmp_path, default_params_text, capsys):
    import json

    from codegen.cli import main

    params = tmp_path / "combined.toml"
    params.write_text(
        default_params_text.replace(
            "[modes.leakage]\nL = 4.0\n", "[modes.leakage]\nL = 4.0\n\n[modes.combined]\nB = 2.0\nL = 4.0\n"
        )
    )
    assert main(["--params", str(params), "--out", str(tmp_path / "gen")]) == 0  # a warning, not an error
    err = [line for line in capsys.readouterr().err.splitlines() if line]
    assert (
        len(err) == 1
        and err[0].startswith("codegen: warning: ")
        and "combined" in err[0]
        and "leakage" in err[0]
    ), err
    document = json.loads((tmp_path / "gen" / "eha_matrices.json").read_text())
    F = {m["name"]: np.array(m["F"]) for m in document["modes"]}
    assert abs(F["combined"] - F["normal"])[2, 1] == pytest.approx(
        75.9, abs=0.05
    )  # friction x2 and leakage x4
    combined = document["bound_coverage"][3]
    assert combined["mode"] == "combined" and not combined["covered"] and combined["entry"] == "F[3,2]"
    assert combined["worst_ratio"] == pytest.approx(75.9 / 8.669, rel=1e-3)
    # --quiet silences it; a model whose bound covers every mode gives no warning.
    assert main(["--params", str(params), "--out", str(tmp_path / "gen"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    covering = default_params_text.replace(
        'rule = "mode_deviation"\nmode = "friction"', 'rule = "max_deviation"'
    ).replace("factor = 0.8", "factor = 1.0")
    params.write_text(covering)
    assert main(["--params", str(params), "--out", str(tmp_path / "gen2")]) == 0
    assert capsys.readouterr().err == ""
