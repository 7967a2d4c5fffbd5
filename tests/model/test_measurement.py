"""The plant's measurement z = H x + v ([measurement], model.measurement): its two forms, the checks
of the loader and of the generator, and what the generated matrices record."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from codegen.cli import main
from model.errors import ParameterError
from model.parameters import load_parameters


def _measurement(text: str, table: str | None) -> str:
    """The parameter file ``text`` with its [measurement] table replaced by ``table`` (None: removed)."""
    new, count = re.subn(
        r"^\[measurement\]\n(?:[^\[\n][^\n]*\n|\n)*",
        "" if table is None else table + "\n\n",
        text,
        flags=re.M,
    )
    assert count == 1
    return new


def test_the_eha_measures_every_state(default_params_text, write_params):
    """The committed file lists the three states (H = I); without the table the same holds."""
    parameters = load_parameters()
    n = len(parameters.states)
    assert np.array_equal(parameters.measurement.H, np.eye(n))
    assert parameters.measurement.names == tuple(s.name for s in parameters.states)
    assert parameters.measurement.units == tuple(s.unit for s in parameters.states)
    absent = load_parameters(write_params(_measurement(default_params_text, None)))
    assert absent.measurement == parameters.measurement


def test_the_generated_matrices_record_H(default_params_text):
    from smcimm.io.matrices import DEFAULT_MATRICES_FILE

    document = json.loads(DEFAULT_MATRICES_FILE.read_text())
    parameters = load_parameters()
    assert document["H"] == [list(row) for row in parameters.measurement.H]
    assert document["measurement"] == list(parameters.measurement.names)
    assert document["measurement_units"] == list(parameters.measurement.units)


def test_measured_states_and_a_matrix_with_names_and_units(default_params_text, write_params):
    states = [s.name for s in load_parameters().states]
    picked = load_parameters(
        write_params(
            _measurement(default_params_text, f'[measurement]\nmeasured = ["{states[-1]}", "{states[0]}"]')
        )
    ).measurement
    assert picked.H == ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)) and picked.names == (states[-1], states[0])
    matrix = load_parameters(
        write_params(
            _measurement(
                default_params_text,
                '[measurement]\nH = [[1.0, 0.5, 0.0]]\nnames = ["blend"]\nunits = ["m"]',
            )
        )
    ).measurement
    assert matrix.H == ((1.0, 0.5, 0.0),) and matrix.names == ("blend",) and matrix.units == ("m",)


@pytest.mark.parametrize(
    "table, key",
    [
        ('[measurement]\nmeasured = ["postion"]', "measurement.measured[0]"),
        ("[measurement]\nmeasured = []", "measurement.measured"),
        ('[measurement]\nmeasured = ["FIRST", "FIRST"]', "measurement.measured[1]"),
        ('[measurement]\nmeasured = ["FIRST"]\nH = [[1.0, 0.0, 0.0]]', "measurement"),
        ("[measurement]\nsensors = 3", "measurement.sensors"),
        ('[measurement]\nH = [[1.0, 0.0]]\nnames = ["a"]\nunits = ["m"]', "measurement.H"),
        (
            '[measurement]\nH = [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]\nnames = ["a", "b"]\nunits = ["m", "m"]',
            "measurement.H",
        ),
        ('[measurement]\nH = [[1.0, nan, 0.0]]\nnames = ["a"]\nunits = ["m"]', "measurement.H[0][1]"),
        ('[measurement]\nH = [[1.0, 0.0, 0.0]]\nunits = ["m"]', "measurement.names"),
        ('[measurement]\nH = [[1.0, 0.0, 0.0]]\nnames = ["a", "b"]\nunits = ["m"]', "measurement.names"),
    ],
)
def test_bad_measurement_is_one_line_error_exit_2(
    default_params_text, write_params, table, key, tmp_path, capsys
):
    first = load_parameters().states[0].name
    params = write_params(_measurement(default_params_text, table.replace("FIRST", first)))
    with pytest.raises(ParameterError) as info:
        load_parameters(params)
    assert info.value.key == key and "\n" not in str(info.value)
    assert main(["--params", str(params), "--out", str(tmp_path / "gen")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"key '{key}'" in err and str(params) in err
    assert not (tmp_path / "gen").exists()


def test_an_unobservable_measurement_is_refused_naming_the_mode(
    default_params_text, write_params, tmp_path, capsys
):
    """Acceleration alone: the position enters no other state's equation (x1' = x1 + T x2), so no
    measurement of the others reveals it: (F, H) unobservable in every mode, the first named."""
    last = load_parameters().states[-1].name
    params = write_params(_measurement(default_params_text, f'[measurement]\nmeasured = ["{last}"]'))
    assert main(["--params", str(params), "--out", str(tmp_path / "gen")]) == 2
    err = capsys.readouterr().err
    mode = load_parameters().mode_names[0]
    assert err.count("\n") == 1 and "key 'measurement'" in err and "observable" in err and f"'{mode}'" in err
    assert not (tmp_path / "gen").exists()


def test_a_valid_partial_measurement_is_refused_until_the_controller_estimates(
    default_params_text, write_params, tmp_path, capsys
):
    """Position alone observes the EHA (x1 -> x2 -> x3 by the kinematic rows), but the generated
    controller still takes the whole state: one line saying so, nothing written."""
    first = load_parameters().states[0].name
    params = write_params(_measurement(default_params_text, f'[measurement]\nmeasured = ["{first}"]'))
    assert main(["--params", str(params), "--out", str(tmp_path / "gen")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "key 'measurement'" in err and "partial measurement" in err, err
