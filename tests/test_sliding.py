"""smcimm.sliding: the run-time audit of the sliding condition, in `reproduce` and from timeseries.npz."""

from __future__ import annotations

import json

import numpy as np
import pytest

from smcimm.cli import main
from smcimm.sliding import (aggregate_sliding, held_measurement, law_quantities, realised_uncertainty,
                            run_quantities, sliding_audit)
from smcimm.sliding_figure import SLIDING_FIGURE_FILE
from test_cli import _write_scenario

MODES = ("normal", "friction", "leakage")


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    base = tmp_path_factory.mktemp("sliding")
    out = base / "results"
    assert main(["reproduce", "--scenario", _write_scenario(base / "short.toml"), "--seeds", "2",
                 "--out", str(out)]) == 0
    return out


def test_reproduce_writes_the_audit_and_its_figure(reproduced, capsys):
    metrics = json.loads((reproduced / "metrics.json").read_text())
    sliding = metrics["sliding"]
    assert set(sliding) == {"violation_fraction", "in_layer_fraction", "max_excursion", "reaching_steps"}
    for key in ("violation_fraction", "in_layer_fraction", "max_excursion"):
        assert set(sliding[key]) == {"smc", "smc_imm"}
        assert all(set(sliding[key][c]) == {*MODES, "all"} for c in sliding[key])
    assert all(set(sliding["reaching_steps"][c]) == set(MODES) for c in ("smc", "smc_imm"))
    assert len(sliding["reaching_steps"]["smc"]["friction"]) == 1        # one switch into each fault mode
    assert 0.0 < sliding["violation_fraction"]["smc"]["all"] < 0.5     # the paper's gain is violated, rarely
    assert (reproduced / SLIDING_FIGURE_FILE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_audit_agrees_with_a_recomputation_from_timeseries_npz(reproduced):
    metrics = json.loads((reproduced / "metrics.json").read_text())
    with np.load(reproduced / "timeseries.npz") as data:
        ts = {key: data[key] for key in data.files}
    assert sliding_audit(ts, MODES) == metrics["per_seed"][0]["sliding"]
    # Independently of smcimm.sliding: s_k, psi_k of (2.3), (2.10) from y = z, xd and the recorded tuning.
    C, Ft, eps = ts["tuning_sliding_surface"], ts["tuning_F_tilde_max"], float(ts["tuning_epsilon"])
    for controller in ("smc", "smc_imm"):
        e = ts["xd"] - ts[f"{controller}_z"]
        s = e @ C
        psi = (np.abs(e) + np.abs(ts["xd"])) @ (C @ Ft) + float(C @ ts["tuning_v_max"]) + eps \
            + float(C @ ts["tuning_G_tilde_max"]) * float(ts["tuning_u_max"])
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
    C, F, G = np.array([2500.0, 100.0, 1.0]), np.array([[1, 1e-4, 0], [0, 1, 1e-4], [0, -41.0, 0.61]]), np.array([0, 0, 0.0137])
    Ft, Gt, v_max, eps = np.zeros((3, 3)), np.zeros(3), np.full(3, 3e-3), 0.01
    n = 50
    xd = np.cumsum(rng.normal(size=(n + 1, 3)) * 1e-4, axis=0)
    y = np.empty((n, 3))
    y[0] = xd[0] + rng.normal(size=3) * 1e-2
    for k in range(n - 1):
        q = law_quantities(y[k:k + 1], xd[k:k + 1], xd[k + 1:k + 2], F, G, C, Ft, Gt, 1e9, v_max, eps)
        y[k + 1] = F @ y[k] + G * q["u_law"][0]
    q = law_quantities(y, xd[:n], xd[1:], F, G, C, Ft, Gt, 1e9, v_max, eps)
    np.testing.assert_allclose(realised_uncertainty(q), 0.0, atol=1e-9)


def test_aggregate_over_seeds():
    one = {"violation_fraction": {"smc": {"normal": 0.1}, "smc_imm": None},
           "in_layer_fraction": {"smc": {"normal": 0.9}, "smc_imm": None},
           "max_excursion": {"smc": {"normal": 1.5}, "smc_imm": None},
           "reaching_steps": {"smc": {"normal": [3, None]}, "smc_imm": None}}
    two = json.loads(json.dumps(one))
    two["violation_fraction"]["smc"]["normal"], two["max_excursion"]["smc"]["normal"] = 0.3, 2.5
    two["reaching_steps"]["smc"]["normal"] = [5, 4]
    agg = aggregate_sliding([one, two])
    assert agg["violation_fraction"]["smc"]["normal"] == pytest.approx(0.2)
    assert agg["max_excursion"]["smc"]["normal"] == 2.5
    assert agg["reaching_steps"]["smc"]["normal"] == [5, None] and agg["in_layer_fraction"]["smc_imm"] is None
