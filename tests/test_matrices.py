"""The generated matrices contract and its python-control view."""

from __future__ import annotations

import json

import control
import numpy as np
import pytest

from smcimm.matrices import DEFAULT_MATRICES_FILE, MatricesError, load_matrices, state_space


def test_json_contract_keys():
    document = json.loads(DEFAULT_MATRICES_FILE.read_text())
    assert document["sample_time"] == 0.0001
    assert document["state"] == ["position", "velocity", "acceleration"]
    assert document["input"] == "pump_speed"
    assert [m["name"] for m in document["modes"]] == ["normal", "friction", "leakage"]
    for mode in document["modes"]:
        assert np.shape(mode["F"]) == (3, 3) and np.shape(mode["G"]) == (3, 1)
    assert np.shape(document["F_tilde_max"]) == (3, 3) and document["G_tilde_max"] == [[0.0]] * 3
    assert document["coulomb_bound"] == pytest.approx(0.00948, abs=5e-6)
    assert document["source_hash"].startswith("sha256:")


def test_state_space_objects():
    matrices = load_matrices()
    systems = state_space(matrices)
    assert list(systems) == ["normal", "friction", "leakage"]
    for i, system in enumerate(systems.values()):
        assert isinstance(system, control.StateSpace) and system.dt == matrices.sample_time
        np.testing.assert_array_equal(system.A, matrices.F[i])
        np.testing.assert_array_equal(np.ravel(system.B), matrices.G[i])
        # The position integrator is a pole at z = 1; the pair (F, G) is controllable.
        assert np.min(np.abs(system.poles() - 1)) < 1e-12
        assert np.linalg.matrix_rank(control.ctrb(system.A, system.B)) == 3
        assert np.linalg.matrix_rank(control.obsv(system.A, system.C)) == 3


def test_malformed_matrices_file(tmp_path):
    bad = tmp_path / "m.json"
    bad.write_text("{}")
    with pytest.raises(MatricesError, match="m.json"):
        load_matrices(bad)
