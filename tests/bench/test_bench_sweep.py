"""The sweep's runs/s beside its limit (workers / intrinsic seconds per seed), on a short horizon."""

from __future__ import annotations

import math
import shutil

import pytest

from smcimm.bench.monte_carlo import _sweep_lines
from smcimm.bench.sweep import measure_sweep
from smcimm.sim.scenario import to_toml
from tests.conftest import scenario_data


@pytest.mark.slow  # a timed sweep
def test_measure_sweep_reports_rate_and_limit(tmp_path):
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    scenario = tmp_path / "short.toml"
    scenario.write_text(to_toml(scenario_data(400, intervals=2)))
    row = measure_sweep(seeds=6, workers=2, chunk=2, scenario_path=scenario)
    assert row["sweep_seeds"] == 6 and row["sweep_workers"] == 2 and row["sweep_tasks"] == 3
    # the workers' time: in seeds <= in tasks <= all of it; the setup is part of the tasks' time
    assert 0 < row["sweep_seed_fraction"] < row["sweep_compute_fraction"] <= 1.0
    assert 0 < row["sweep_setup_fraction"] < row["sweep_compute_fraction"] - row["sweep_seed_fraction"] + 1e-9
    assert 0 < row["sweep_main_cpu_fraction"] < row["sweep_own_cpu_fraction"]
    assert row["sweep_setup_builds"] == 1  # each worker builds the variant's setup once, at most
    idle = row["sweep_start_idle_fraction"] + row["sweep_end_idle_fraction"]  # before, after the tasks
    assert 0 <= idle < 1 - row["sweep_compute_fraction"] + 1e-6
    assert 0 < row["sweep_chunk_overhead_fraction"] and row["sweep_task_seconds"] > 0
    assert row["sweep_runs_per_second"] > 0 and math.isfinite(row["sweep_runs_per_second"])
    assert math.isclose(row["sweep_limit_runs_per_second"], 2 / row["sweep_intrinsic_seconds_per_seed"])
    # A seed with its metrics: a positive, finite time. Not ordered against the intrinsic time here: on
    # 400 steps the worker's one measured C call per controller can beat the Python of the chunked
    # rollouts that the intrinsic time includes.
    assert 0 < row["sweep_worker_seconds_per_seed"] < math.inf
    line = "\n".join(_sweep_lines(row))
    assert "runs/s" in line and ("met" in line or "MISSED" in line) and "the sweep's own overhead" in line


def test_sweep_line_absent_without_sweep():
    assert _sweep_lines({}) == []
