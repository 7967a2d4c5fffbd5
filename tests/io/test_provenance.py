"""Provenance: every result says which model, inputs, code, backend and command it came from."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest
import tomllib

import model
from model.parameters import DEFAULT_PARAMETER_FILE, load_parameters
from smcimm.cli.main import main
from smcimm.io.provenance import CSV_COLUMNS, package_version, provenance_markdown, sha256_of, sweep_columns
from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, to_toml
from smcimm.sweep.runner import read_results
from smcimm.sweep.table import ResultsTable
from tests.conftest import set_parameter

STEPS = 1000


def _short_scenario(path, **controller) -> str:
    data = tomllib.loads(DEFAULT_SCENARIO_FILE.read_text(encoding="utf-8"))
    data["time"]["steps"] = STEPS
    data["faults"] = [{"mode": "normal", "start": 0.0, "end": STEPS * 1e-4}]
    data["controller"].update(controller)
    path.write_text(to_toml(data), encoding="utf-8")
    return str(path)


def _reproduce(tmp_path, name: str, scenario: str) -> dict:
    out = tmp_path / name
    argv = ["reproduce", "--scenario", scenario, "--seeds", "1", "--backend", "reference", "--out", str(out)]
    assert main(argv) == 0
    return json.loads((out / "metrics.json").read_text())


def test_two_runs_with_different_parameters_say_which_model_each_came_from(
    tmp_path, monkeypatch, without_figures
):
    scenario = _short_scenario(tmp_path / "short.toml")
    first = _reproduce(tmp_path, "default", scenario)["provenance"]
    changed = tmp_path / "eha_M9.toml"
    mass = load_parameters().physical["M"]
    changed.write_text(set_parameter(DEFAULT_PARAMETER_FILE.read_text(), "M", repr(1.2 * mass)))
    assert load_parameters(changed).physical["M"] != load_parameters().physical["M"]
    monkeypatch.setattr(model, "load_parameters", lambda path=changed: load_parameters(path))
    second = _reproduce(tmp_path, "heavier", scenario)["provenance"]
    assert first["parameters"]["sha256"] == sha256_of(DEFAULT_PARAMETER_FILE.read_bytes())
    assert second["parameters"] == {"path": str(changed.resolve()), "sha256": sha256_of(changed.read_bytes())}
    assert first["scenario"] == second["scenario"]
    assert first["parameters"]["sha256"] != second["parameters"]["sha256"]  # the model each came from
    for record in (first, second):
        assert record["package_version"] == package_version() != "unknown"
        assert (
            record["generated_source_hash"].startswith("sha256:")
            and len(record["generated_source_hash"]) == 71
        )
        assert (record["backend"], record["precision"]) == ("reference", "double")
        assert record["command"].startswith("python -m smcimm reproduce --scenario ")


def test_a_changed_scenario_changes_its_hash(tmp_path, without_figures):
    a = _reproduce(tmp_path, "a", _short_scenario(tmp_path / "a.toml"))["provenance"]
    b = _reproduce(tmp_path, "b", _short_scenario(tmp_path / "b.toml", epsilon=0.02))["provenance"]
    assert a["scenario"]["sha256"] != b["scenario"]["sha256"]


def test_version_option():
    result = subprocess.run([sys.executable, "-m", "smcimm", "--version"], capture_output=True, text=True)
    assert result.returncode == 0 and result.stdout.strip() == f"smcimm {package_version()}"


def test_sweep_rows_carry_provenance_and_an_old_table_gains_the_columns(tmp_path):
    table = tmp_path / "sweep.csv"
    table.write_text(
        "cell,variant,factor,seed,backend,steps,x\nabc,v,f,0,compiled,10,1.5\n"
    )  # before provenance
    columns = sweep_columns(DEFAULT_SCENARIO_FILE, "python -m smcimm sweep --seeds 1")
    results = ResultsTable(table, columns)
    results.append(
        ("cell", "variant", "factor", "seed", "backend", "steps", "x"),
        [("abc", "v", "f", 1, "compiled", 10, 2.5)],
    )
    results.close()
    with table.open(newline="") as handle:
        header = next(csv.reader(handle))
    assert header[-len(CSV_COLUMNS) :] == list(CSV_COLUMNS)
    old, new = read_results(table)
    assert (old["x"], new["x"]) == (1.5, 2.5)
    assert (
        old["generated_source_hash"] == ""
        and new["generated_source_hash"] == columns["generated_source_hash"]
    )
    assert new["scenario_sha256"] == sha256_of(DEFAULT_SCENARIO_FILE.read_bytes())
    assert new["command"] == "python -m smcimm sweep --seeds 1" and new["precision"] == "double"
    section = provenance_markdown([old, new], "python -m smcimm report")
    assert (
        "## Provenance" in section
        and columns["generated_source_hash"] in section
        and "(not recorded)" in section
    )


@pytest.mark.parametrize("key", ["package_version", "generated_source_hash", "parameters_sha256"])
def test_sweep_columns_are_filled(key):
    assert sweep_columns(DEFAULT_SCENARIO_FILE, "cmd")[key] not in ("", None, "unknown")
