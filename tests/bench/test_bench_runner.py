"""The benchmark runs end to end on a short horizon and writes bench.json in the agreed format."""

from __future__ import annotations

import json
import shutil

import pytest

from smcimm.bench.counts import cpu_runs_x86_64_v3
from smcimm.bench.runner import run_bench
from tests.conftest import compiler_contracts_by_default, model_scenario, scenario_data

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"
)


def test_x86_64_v3_gate_reads_the_cpu_flags(tmp_path):
    """-march=x86-64-v3 binaries run only where /proc/cpuinfo lists every x86-64-v3 flag."""
    import platform

    full = tmp_path / "v3"
    full.write_text("processor : 0\nflags : fpu sse2 avx avx2 bmi1 bmi2 f16c fma abm movbe xsave\n")
    short = tmp_path / "v2"
    short.write_text("processor : 0\nflags : fpu sse2 sse4_2 popcnt\n")
    assert cpu_runs_x86_64_v3(full) == (platform.machine() == "x86_64")
    assert not cpu_runs_x86_64_v3(short) and not cpu_runs_x86_64_v3(tmp_path / "missing")


@pytest.mark.slow  # a whole bench run (main job, reference and VM timings)
def test_run_bench_writes_bench_json(tmp_path, monkeypatch):
    import smcimm.bench.per_seed
    import smcimm.bench.runner
    import smcimm.bench.sweep

    # The benchmark's default scenario (model/eha/scenarios/paper.toml) needs the paper's three modes;
    # here it runs on that scenario adapted to the generated modes.
    for module in (smcimm.bench.per_seed, smcimm.bench.runner, smcimm.bench.sweep):  # where it loads one
        monkeypatch.setattr(module, "load_scenario", lambda *args, **kwargs: model_scenario())
    from smcimm.sim.scenario import to_toml

    short = tmp_path / "short.toml"  # the main job, on a short horizon
    short.write_text(to_toml(scenario_data(steps=2_000)))
    result = run_bench(
        steps=300,
        out_dir=tmp_path,
        reference_steps=50,
        vm_steps=50,
        repeats=1,
        main_job_seeds=2,
        main_job_scenario=short,
    )
    written = json.loads((tmp_path / "bench.json").read_text())
    # The benchmark's keys, plus the x86-64-v3 counts and the compiler flags of each measurement.
    assert set(written) == {
        "per_step_seconds",
        "instructions_per_step",
        "instructions_per_step_x86_64_v3",
        "steps",
        "compile_flags",
        "provenance",
        "per_seed_seconds",
        "per_seed_c_seconds",
        "main_job_seconds",
        "monte_carlo_runs",
        "spread",
    }
    assert (
        written["monte_carlo_runs"] == 1
        and written["spread"]["per_seed_seconds"]["median"] == written["per_seed_seconds"]
    )
    assert 0 < written["per_seed_c_seconds"] and 0 < written["per_seed_seconds"]
    assert "per seed (simulate + metrics)" in result["table"] and "(target <= 1.15x)" in result["table"]
    job = written["main_job_seconds"]
    assert set(job) == {"imports", "simulation", "figures", "total"} and all(v > 0 for v in job.values())
    assert "main job (warm reproduce, wall): total" in result["table"]
    assert written["provenance"]["precision"] == "double" and written["provenance"]["backend"] == "compiled"
    assert written["provenance"]["generated_source_hash"].startswith("sha256:")
    assert written["steps"] == 300
    assert set(written["per_step_seconds"]) == {
        "reference",
        "casadi_vm",
        "compiled_rollout",
        "plain_c",
        "plain_c_portable",
    }
    assert all(v > 0 for v in written["per_step_seconds"].values())
    assert set(written["instructions_per_step"]) == {"smc_imm", "smc_imm_held", "smc"}
    if not cpu_runs_x86_64_v3():  # no -march=x86-64-v3 binary is run here
        assert set(written["instructions_per_step_x86_64_v3"].values()) == {None}
    assert written["compile_flags"] == {
        "library_and_plain_c": ["-O2", "-march=native", "-mtune=generic"],
        "plain_c_portable": ["-O2"],
        "instructions": ["-O2"],
    }
    if shutil.which("valgrind"):
        counts = written["instructions_per_step"]
        assert 0 < counts["smc"] < counts["smc_imm"] < 20_000
        # a held measurement takes the prediction-only step: no update, no likelihoods
        assert counts["smc"] < counts["smc_imm_held"] < counts["smc_imm"]
        if cpu_runs_x86_64_v3():  # three-operand AVX code: fewer register copies
            v3 = written["instructions_per_step_x86_64_v3"]
            assert 0 < v3["smc_imm"] < counts["smc_imm"]
    if compiler_contracts_by_default():  # e.g. clang: FMA may differ between builds
        assert result["check"] <= 1e-9 * 1000.0 and result["check_portable"] <= 1e-9 * 1000.0
    else:  # GCC with -std=c99 does not contract, -O2 does not reassociate: the same IEEE operations
        assert result["check"] == 0.0  # compiled rollout == plain C loop, bit for bit
        assert result["check_portable"] == 0.0  # host flags change no number (HOST_FLAGS)
    assert "target: compiled >= 500x reference" in result["table"]


@pytest.mark.slow  # timed runs of a seed
def test_per_seed_row_times_the_seed_and_its_c_work(monkeypatch):
    """Both keys, positive; the seed's whole cost includes its C rollouts and draws (>= their parts)."""
    import smcimm.bench.per_seed
    import smcimm.bench.runner
    import smcimm.bench.sweep
    from smcimm.bench.monte_carlo import format_per_seed
    from smcimm.bench.per_seed import per_seed_row
    from smcimm.sim.simulate import get_backend

    for module in (smcimm.bench.per_seed, smcimm.bench.runner, smcimm.bench.sweep):  # where it loads one
        monkeypatch.setattr(module, "load_scenario", lambda *args, **kwargs: model_scenario())
    row = per_seed_row(400, 1, get_backend("compiled"), repeats=2)
    assert set(row) == {"per_seed_seconds", "per_seed_c_seconds", "per_seed_split"}
    split = row["per_seed_split"]
    assert set(split) == {"draws", "c_rollouts", "simulate", "metrics"} and min(split.values()) > 0
    assert row["per_seed_c_seconds"] == split["draws"] + split["c_rollouts"]
    assert "target <= 1.15x" in format_per_seed(row)


@pytest.mark.slow  # timed Monte Carlo runs
def test_monte_carlo_rows_report_the_spread_of_their_runs(monkeypatch):
    """Each number over the runs: min <= median <= max, the median in the keys of one run; the table
    gives each row's range and whether every run met the target."""
    import smcimm.bench.per_seed
    import smcimm.bench.runner
    import smcimm.bench.sweep
    from smcimm.bench.monte_carlo import format_monte_carlo, monte_carlo_rows
    from smcimm.sim.simulate import get_backend

    for module in (smcimm.bench.per_seed, smcimm.bench.runner, smcimm.bench.sweep):  # where it loads one
        monkeypatch.setattr(module, "load_scenario", lambda *args, **kwargs: model_scenario())
    stages = []
    from smcimm.bench.per_seed import per_seed_row

    backend = get_backend("compiled")
    rows = monte_carlo_rows(
        lambda: per_seed_row(400, 1, backend, repeats=1), main_job_seeds=0, runs=3, stage=stages.append
    )
    assert stages == [f"per seed, sweep, main job (run {i}/3)" for i in (1, 2, 3)]
    assert rows["monte_carlo_runs"] == 3 and "main_job_seconds" not in rows and "sweep_tasks" not in rows
    spread = rows["spread"]
    assert set(spread) == {"per_seed_seconds", "per_seed_c_seconds", "per_seed_ratio"}
    for key, value in spread.items():
        assert value["min"] <= value["median"] <= value["max"], key
    assert rows["per_seed_seconds"] == spread["per_seed_seconds"]["median"]
    assert set(rows["per_seed_split"]) == {"draws", "c_rollouts", "simulate", "metrics"}
    line = format_monte_carlo(rows)[-1]
    assert line.startswith("per seed (simulate + metrics)") and "; 3 runs: " in line
    assert any(verdict in line for verdict in ("met in every run", "missed in every run", "met in some runs"))


def test_interleaved_best_times_take_turns_and_keep_each_minimum(monkeypatch):
    from smcimm.bench import per_seed as bench_per_seed

    clock = iter([0.0, 3.0, 3.0, 4.0, 10.0, 11.0, 11.0, 13.0])  # a: 3 then 1; b: 1 then 2
    monkeypatch.setattr(bench_per_seed.time, "perf_counter", lambda: next(clock))
    calls = []
    best = bench_per_seed.best_times_interleaved(
        {"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, 2
    )
    assert calls == ["a", "b", "a", "b"] and best == {"a": 1.0, "b": 1.0}
