"""The generated matrices contract and its python-control view."""

from __future__ import annotations

import json

import control
import numpy as np
import pytest

from model import load_parameters
from smcimm.io.matrices import DEFAULT_MATRICES_FILE, MatricesError, load_matrices, state_space


def test_json_contract_keys():
    document = json.loads(DEFAULT_MATRICES_FILE.read_text())
    assert document["sample_time"] == load_parameters().sample_time  # copied, not computed
    assert document["state"] == ["position", "velocity", "acceleration"]
    assert document["input"] == "pump_speed"
    assert [m["name"] for m in document["modes"]] == list(load_parameters().mode_names)
    for mode in document["modes"]:
        assert np.shape(mode["F"]) == (3, 3) and np.shape(mode["G"]) == (3, 1)
    assert np.shape(document["F_tilde_max"]) == (3, 3) and document["G_tilde_max"] == [[0.0]] * 3
    assert document["coulomb_bound"] >= 0.0
    assert document["source_hash"].startswith("sha256:")


@pytest.mark.paper
def test_json_holds_the_papers_coulomb_bound():
    assert json.loads(DEFAULT_MATRICES_FILE.read_text())["coulomb_bound"] == pytest.approx(0.00948, abs=5e-6)


def test_state_space_objects():
    matrices = load_matrices()
    systems = state_space(matrices)
    assert list(systems) == list(matrices.mode_names)
    for i, system in enumerate(systems.values()):
        assert isinstance(system, control.StateSpace) and system.dt == matrices.sample_time
        np.testing.assert_array_equal(system.A, matrices.F[i])
        np.testing.assert_array_equal(np.ravel(system.B), matrices.G[i])
        # The position integrator x1' = x1 + T x2 (first column e1, exactly as generated) is a pole at
        # z = 1; its computed value may move by eps ||F|| / (gap to the next pole), hence 1e-9.
        np.testing.assert_array_equal(system.A[:, 0], [1.0, 0.0, 0.0])
        assert np.min(np.abs(system.poles() - 1)) < 1e-9
        # The pair (F, G) is controllable and observable.
        assert np.linalg.matrix_rank(control.ctrb(system.A, system.B)) == 3
        assert np.linalg.matrix_rank(control.obsv(system.A, system.C)) == 3


def test_malformed_matrices_file(tmp_path):
    bad = tmp_path / "m.json"
    bad.write_text("{}")
    with pytest.raises(MatricesError, match="m.json"):
        load_matrices(bad)
