"""smcimm.study.sliding_audit: the run-time audit of the sliding condition, in `reproduce` and from
timeseries.npz."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smcimm.cli.main import main
from smcimm.figures.sliding import SLIDING_FIGURE_FILE
from smcimm.study.sliding_audit import (
    aggregate_sliding,
    held_measurement,
    law_quantities,
    realised_uncertainty,
    run_quantities,
    sliding_audit,
)
from smcimm.study.timeseries import Timeseries
from tests.cli.test_cli_main import _write_scenario
from tests.conftest import mode_names

MODES = mode_names()  # the generated modes, index 0 nominal


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    base = tmp_path_factory.mktemp("sliding")
    out = base / "results"
    assert (
        main(
            [
                "reproduce",
                "--scenario",
                _write_scenario(base / "short.toml"),
                "--seeds",
                "2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    return out


def test_reproduce_writes_the_audit_and_its_figure(reproduced, capsys):
    metrics = json.loads((reproduced / "metrics.json").read_text())
    sliding = metrics["sliding"]
    assert set(sliding) == {"violation_fraction", "in_layer_fraction", "max_excursion", "reaching_steps"}
    for key in ("violation_fraction", "in_layer_fraction", "max_excursion"):
        assert set(sliding[key]) == {"smc", "smc_imm"}
        assert all(set(sliding[key][c]) == {*MODES, "all"} for c in sliding[key])
    assert all(set(sliding["reaching_steps"][c]) == set(MODES) for c in ("smc", "smc_imm"))
    # one switch into each fault mode (the schedule visits every mode once)
    assert all(len(sliding["reaching_steps"]["smc"][mode]) == 1 for mode in MODES[1:])
    assert 0.0 < sliding["violation_fraction"]["smc"]["all"] < 0.5  # the paper's gain is violated, rarely
    assert (reproduced / SLIDING_FIGURE_FILE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_audit_agrees_with_a_recomputation_from_timeseries_npz(reproduced):
    metrics = json.loads((reproduced / "metrics.json").read_text())
    ts = Timeseries.load(reproduced / "timeseries.npz")
    assert sliding_audit(ts, MODES) == metrics["per_seed"][0]["sliding"]
    # Independently of smcimm.study.sliding_audit: s_k, psi_k of (2.3), (2.10) from y = z, xd and the
    # recorded tuning.
    C, Ft, eps = ts["tuning_sliding_surface"], ts["tuning_F_tilde_max"], float(ts["tuning_epsilon"])
    for controller in ("smc", "smc_imm"):
        e = ts["xd"] - ts[f"{controller}_z"]
        s = e @ C
        psi = (
            (np.abs(e) + np.abs(ts["xd"])) @ (C @ Ft)
            + float(C @ ts["tuning_v_max"])
            + eps
            + float(C @ ts["tuning_G_tilde_max"]) * float(ts["tuning_u_max"])
        )
        q = run_quantities(ts, controller)
        np.testing.assert_allclose(q["s"], s, rtol=0, atol=1e3 * np.finfo(float).eps * np.max(np.abs(e) @ C))
        np.testing.assert_allclose(q["psi"], psi, rtol=1e-14)
        ratio = np.abs(s) / psi
        first = np.flatnonzero(ratio <= 1.0)[0]
        mode = ts["mode"]
        for i, name in enumerate(MODES):
            after = (mode == i) & (np.arange(len(s)) >= first)
            recorded = metrics["per_seed"][0]["sliding"]["in_layer_fraction"][controller][name]
            assert recorded == pytest.approx(np.mean(ratio[after] <= 1.0), abs=2.0 / after.sum())


def test_held_measurement_holds_invalid_components():
    z = np.array([[1.0, 2.0, 3.0], [np.nan, 2.5, 1e9], [4.0, np.inf, 5.0]])
    y = held_measurement(z, initial=np.array([9.0, 9.0, 9.0]))
    np.testing.assert_array_equal(y, [[1.0, 2.0, 3.0], [1.0, 2.5, 3.0], [4.0, 2.5, 5.0]])
    y0 = held_measurement(np.array([[np.nan, 1.0, 1.0]]), initial=np.array([7.0, 0.0, 0.0]))
    np.testing.assert_array_equal(y0, [[7.0, 1.0, 1.0]])


def test_realised_uncertainty_is_zero_for_the_law_on_its_own_model():
    """On y_{k+1} = F y_k + G u_k (no uncertainty) the audit finds C w_k = 0 and no violation."""
    rng = np.random.default_rng(1)
    C, F, G = (
        np.array([2500.0, 100.0, 1.0]),
        np.array([[1, 1e-4, 0], [0, 1, 1e-4], [0, -41.0, 0.61]]),
        np.array([0, 0, 0.0137]),
    )
    Ft, Gt, v_max, eps = np.zeros((3, 3)), np.zeros(3), np.full(3, 3e-3), 0.01
    n = 50
    xd = np.cumsum(rng.normal(size=(n + 1, 3)) * 1e-4, axis=0)
    y = np.empty((n, 3))
    y[0] = xd[0] + rng.normal(size=3) * 1e-2
    for k in range(n - 1):
        q = law_quantities(y[k : k + 1], xd[k : k + 1], xd[k + 1 : k + 2], F, G, C, Ft, Gt, 1e9, v_max, eps)
        y[k + 1] = F @ y[k] + G * q["u_law"][0]
    q = law_quantities(y, xd[:n], xd[1:], F, G, C, Ft, Gt, 1e9, v_max, eps)
    np.testing.assert_allclose(realised_uncertainty(q), 0.0, atol=1e-9)


def test_aggregate_over_seeds():
    one = {
        "violation_fraction": {"smc": {"normal": 0.1}, "smc_imm": None},
        "in_layer_fraction": {"smc": {"normal": 0.9}, "smc_imm": None},
        "max_excursion": {"smc": {"normal": 1.5}, "smc_imm": None},
        "reaching_steps": {"smc": {"normal": [3, None]}, "smc_imm": None},
    }
    two = json.loads(json.dumps(one))
    two["violation_fraction"]["smc"]["normal"], two["max_excursion"]["smc"]["normal"] = 0.3, 2.5
    two["reaching_steps"]["smc"]["normal"] = [5, 4]
    agg = aggregate_sliding([one, two])
    assert agg["violation_fraction"]["smc"]["normal"] == pytest.approx(0.2)
    assert agg["max_excursion"]["smc"]["normal"] == 2.5
    assert agg["reaching_steps"]["smc"]["normal"] == [5, None] and agg["in_layer_fraction"]["smc_imm"] is None


def _short_scenario(gain: str, steps: int = 3000):
    from smcimm.sim.scenario import parse_scenario
    from tests.sim.test_simulate import short_scenario_data

    data = short_scenario_data(steps)
    data["controller"]["gain"] = gain
    return parse_scenario(data, f"{gain}.toml")


@pytest.mark.paper  # the paper's F1-F3 in the certified bound's terms
def test_certified_bounds_of_the_paper_model():
    from smcimm.sim.simulate import controller_setup

    smc = controller_setup(_short_scenario("certified")).smc
    F = np.array(load_matrices_F())
    np.testing.assert_array_equal(smc.F_tilde_max, np.max(np.abs(F[:, None] - F[None, :]), axis=(0, 1)))
    assert smc.F_tilde_max[2, 1] == pytest.approx(32.5106, abs=1e-4)  # |F3 - F1|, covers every mode pair
    # offset = C F* v_max + max_i |C F_i| v_max + C_3 c_max + 3 T sqrt(C Q C^T): the noise at k dominates.
    C, v = smc.sliding_surface, smc.v_max
    expected = (
        C @ smc.F_tilde_max @ v
        + np.array([2500.0, 59.2241797, 0.619878368]) @ v
        + 0.0379322
        + 3 * 1e-4 * np.sqrt(1e-6 * C @ C)
    )
    assert smc.gain_offset == pytest.approx(expected, rel=1e-6)
    assert controller_setup(_short_scenario("paper")).smc.gain_offset == 0.0


def load_matrices_F():
    from smcimm.io.matrices import load_matrices

    return load_matrices().F


@pytest.mark.slow  # generates and compiles a variant tree
def test_certified_gain_is_the_same_in_both_backends_and_removes_the_violations(tmp_path, monkeypatch):
    from smcimm.sim.simulate import controller_setup, simulate
    from smcimm.sim.variant_trees import generate_variant, needs_variant

    monkeypatch.setenv("SMCIMM_BUILD_DIR", str(tmp_path))

    scenario = _short_scenario("certified")
    # the certified bounds are baked into the compiled C: the explicit variant step generates its tree
    setup = controller_setup(scenario, generate_variant(scenario))
    assert needs_variant(scenario) and setup.smc.gain_offset > 0.0
    with pytest.raises(ValueError, match="gain bounds"):  # generated/ holds the paper's gain
        simulate(scenario, 4, "compiled")
    reference, compiled = simulate(scenario, 4, "reference"), simulate(scenario, 4, "compiled", setup=setup)
    for key in ("smc_u", "smc_imm_u"):
        # as tests/sim/compiled/test_compiled_backend.py: relative 1e-10 of the input range (different
        # summation orders)
        np.testing.assert_allclose(compiled[key], reference[key], rtol=0, atol=1e-10 * 1000.0 * 50)
    certified = sliding_audit(compiled, MODES)
    paper = sliding_audit(simulate(_short_scenario("paper"), 4, "compiled"), MODES)
    for controller in ("smc", "smc_imm"):
        assert paper["violation_fraction"][controller]["all"] > 0.005
        assert (
            certified["violation_fraction"][controller]["all"]
            < paper["violation_fraction"][controller]["all"]
        )
        assert (
            certified["in_layer_fraction"][controller]["all"] >= paper["in_layer_fraction"][controller]["all"]
        )


def test_gain_is_a_checked_scenario_key():
    from smcimm.sim.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="controller.gain"):
        _short_scenario("robust")


@pytest.mark.slow  # a sweep and a report; the report stays in the quick run through tests/report
def test_report_has_the_stability_section(tmp_path):
    from smcimm.report.reproduction import write_report
    from smcimm.sweep.runner import load_grid, run_sweep
    from tests.sweep.test_sweep_runner import _grid

    variants = (
        '[[variant]]\nname = "paper-default"\nfactor = "reference"\nset = {}\n\n[[variant]]\n'
        'name = "gain-certified"\nfactor = "gain"\nset = { "controller.gain" = "certified" }\n'
    )
    grid = load_grid(_grid(tmp_path, variants))
    results = tmp_path / "results.csv"
    run_sweep(grid, results, chunk=4, backend="reference", progress=False)
    text = write_report(
        results, tmp_path / "REPRODUCTION.md", cells={v.cell for v in grid.variants}
    ).read_text()
    section = text.split("## Stability\n", 1)[1]
    assert "| certified | SMC-IMM | 4 |" in section and "| paper (2.9)-(2.10) | SMC | 4 |" in section


def test_held_measurement_of_valid_measurements_is_them():
    """Every measurement valid: y = z (a copy); one invalid: the hold takes over from it on."""
    z = np.random.default_rng(2).standard_normal((50, 3))
    y = held_measurement(z, np.zeros(3))
    assert np.array_equal(y, z) and y is not z
    z[7, 2] = np.inf
    held = held_measurement(z, np.zeros(3))
    assert held[7, 2] == z[6, 2] and np.array_equal(np.delete(held, 7, axis=0), np.delete(z, 7, axis=0))
