"""The sweep's runs/s beside its limit (workers / intrinsic seconds per seed), on a short horizon."""

from __future__ import annotations

import math
import shutil

import pytest

from conftest import scenario_data
from smcimm.bench import _sweep_lines
from smcimm.scenario import to_toml
from smcimm.sweep_bench import measure_sweep


def test_measure_sweep_reports_rate_and_limit(tmp_path, monkeypatch):
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("SMCIMM_BUILD_DIR", str(tmp_path / "build"))
    scenario = tmp_path / "short.toml"
    scenario.write_text(to_toml(scenario_data(400, intervals=2)))
    row = measure_sweep(seeds=6, workers=2, chunk=3, scenario_path=scenario)
    assert row["sweep_seeds"] == 6 and row["sweep_workers"] == 2
    assert 0 < row["sweep_compute_fraction"] <= 1.0
    assert row["sweep_runs_per_second"] > 0 and math.isfinite(row["sweep_runs_per_second"])
    assert math.isclose(row["sweep_limit_runs_per_second"], 2 / row["sweep_intrinsic_seconds_per_seed"])
    # A seed with its metrics: a positive, finite time. Not ordered against the intrinsic time here: on
    # 400 steps the worker's one measured C call per controller can beat the Python of the chunked
    # rollouts that the intrinsic time includes.
    assert 0 < row["sweep_worker_seconds_per_seed"] < math.inf
    line = _sweep_lines(row)[0]
    assert "runs/s" in line and ("met" in line or "MISSED" in line)


def test_sweep_line_absent_without_sweep():
    assert _sweep_lines({}) == []
