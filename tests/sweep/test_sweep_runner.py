"""Reproduction sweep on a 2-worker dask LocalCluster: rows, resume after interruption, report."""

from __future__ import annotations

import numpy as np
import pytest

from smcimm.sim.scenario import to_toml
from smcimm.sweep.runner import GridError, load_grid, read_results, run_sweep
from tests.conftest import scenario_data

STEPS = 600


def _short_base(tmp_path):
    data = scenario_data(STEPS, intervals=2)  # the generated modes, two intervals
    path = tmp_path / "short.toml"
    path.write_text(to_toml(data))
    return path


def _grid(tmp_path, variants: str) -> object:
    _short_base(tmp_path)
    path = tmp_path / "grid.toml"
    path.write_text(f'name = "test"\nbase = "short.toml"\nseeds = 4\n{variants}')
    return path


VARIANTS = """
[[variant]]
name = "paper-default"
factor = "reference"
set = {}

[[variant]]
name = "epsilon-1"
factor = "epsilon"
set = { "controller.epsilon" = 1.0 }
"""


def test_interrupted_sweep_resumes_without_redoing_cells(tmp_path):
    grid = load_grid(_grid(tmp_path, VARIANTS))
    results = tmp_path / "results.csv"
    first = run_sweep(grid, results, chunk=2, backend="reference", progress=False, max_tasks=2)
    assert first == 4
    text_before = results.read_text()
    second = run_sweep(grid, results, chunk=2, backend="reference", progress=False)
    assert second == 4
    rows = read_results(results)
    cells = [(r["variant"], int(r["seed"])) for r in rows]
    assert len(cells) == len(set(cells)) == 8
    assert results.read_text().startswith(text_before)  # finished cells kept as written, not recomputed
    assert run_sweep(grid, results, chunk=2, backend="reference", progress=False) == 0
    by_variant = {v: [r for r in rows if r["variant"] == v] for v in ("paper-default", "epsilon-1")}
    assert all(len(v) == 4 for v in by_variant.values())
    for row in rows:
        assert row["steps"] == STEPS and np.isfinite(row["improvement_position"])
        assert 0.0 <= row["mode_accuracy"] <= 1.0


def test_changed_variant_is_a_new_cell(tmp_path):
    grid = load_grid(_grid(tmp_path, VARIANTS))
    changed = load_grid(_grid(tmp_path, VARIANTS.replace('epsilon" = 1.0', 'epsilon" = 2.0')))
    assert grid.variants[0].cell == changed.variants[0].cell
    assert grid.variants[1].cell != changed.variants[1].cell


@pytest.mark.parametrize(
    "variants,key",
    [
        ('[[variant]]\nname = "x"\nset = { "controller.nope" = 1 }\n', "controller.nope"),
        ('[[variant]]\nname = "x"\nset = { "controller.epsilon" = -1.0 }\n', "controller.epsilon"),
    ],
)
def test_bad_variant_is_rejected_before_running(tmp_path, variants, key):
    with pytest.raises(Exception, match=key.split(".")[-1]) as info:
        load_grid(_grid(tmp_path, variants))
    assert "grid.toml" in str(info.value) or "short.toml" in str(info.value)
    assert isinstance(info.value, (GridError, ValueError))


@pytest.mark.paper_modes  # the report's claims table reads F1-F3 of the paper's three modes
def test_report_from_results(tmp_path):
    from smcimm.report.reproduction import write_report

    grid = load_grid(_grid(tmp_path, VARIANTS))
    results = tmp_path / "results.csv"
    run_sweep(grid, results, chunk=4, backend="reference", progress=False)
    first_row = results.read_text().splitlines()[1]
    stale = "0" * 16 + first_row[16:]  # the same row under a cell hash of no current variant
    with results.open("a") as handle:  # a row of an older cell must not be counted
        handle.write(stale + "\n")
    report = write_report(results, tmp_path / "REPRODUCTION.md", cells={v.cell for v in grid.variants})
    text = report.read_text()
    for needle in (
        "## Claims of the paper",
        "nearly 4 times",
        "over 4 times",
        "F1 third row",
        "G (5.7)",
        "misclassified",
        "## Sensitivity",
        "epsilon-1",
        "## Beyond the paper",
    ):
        assert needle in text, needle
    assert (tmp_path / "reproduction" / "sensitivity.png").stat().st_size > 1000
    assert str(tmp_path) not in text
    assert "(8 runs)" in text


def test_external_scheduler_gets_a_portable_library():
    """A dask cluster may span other machines: its library carries no host-CPU flags."""
    import argparse

    from smcimm.cli.commands import backend_options
    from smcimm.sim.compiled.toolchain import HOST_FLAGS

    local = backend_options("compiled", argparse.Namespace(no_build=False, scheduler=None))["policy"]
    remote = backend_options("compiled", argparse.Namespace(no_build=True, scheduler="tcp://10.0.0.1:8786"))[
        "policy"
    ]
    assert set(HOST_FLAGS) <= set(local.settings.flags) and local.build
    assert not set(HOST_FLAGS) & set(remote.settings.flags) and not remote.build
    assert backend_options("reference", argparse.Namespace(scheduler="tcp://x:1")) == {}


@pytest.mark.slow  # generates and compiles a variant tree
def test_controller_side_error_variant_runs_on_its_generated_tree(tmp_path, monkeypatch):
    """A variant with modelling_error.where = "controller" is generated once, before the tasks, and its
    compiled rows equal the reference's (the workers run that tree's library, not generated/'s)."""
    import shutil

    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("SMCIMM_BUILD_DIR", str(tmp_path / "build"))
    variants = """
[[variant]]
name = "error-controller"
factor = "modelling_error"
set = { "modelling_error.where" = "controller", "modelling_error.factors" = { B = 1.3 } }
"""
    grid = load_grid(_grid(tmp_path, variants))
    rows = {}
    for backend in ("compiled", "reference"):
        results = tmp_path / f"{backend}.csv"
        assert run_sweep(grid, results, seeds=1, backend=backend, progress=False) == 1
        rows[backend] = read_results(results)[0]
    assert len(list((tmp_path / "build" / "variants").iterdir())) == 1
    assert rows["compiled"]["improvement_position"] == pytest.approx(
        rows["reference"]["improvement_position"], rel=1e-8
    )


_EXISTING_CLUSTER = """
import logging, sys
import dask
from dask.distributed import LocalCluster
if __name__ == "__main__":
    # workers forked from one interpreter that has imported dask (faster to start than spawned ones)
    dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"})
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.CRITICAL)
    print(cluster.scheduler_address, flush=True)
    sys.stdin.read()                      # runs until the test closes its stdin
    cluster.close()
"""


@pytest.mark.slow  # starts a dask cluster of worker processes
def test_sweep_runs_on_an_existing_cluster(tmp_path):
    """`sweep --scheduler ADDRESS` on a cluster started separately (its own process, 2 worker processes):
    the same code path as the LocalCluster's writes every cell's row, once. (The portable library
    `--scheduler` uses is built in build/ on the first run, then reused.)"""
    import os
    import shutil
    import subprocess
    import sys

    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    env = dict(os.environ)
    (tmp_path / "cluster.py").write_text(_EXISTING_CLUSTER)
    cluster = subprocess.Popen(
        [sys.executable, str(tmp_path / "cluster.py")],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        address = cluster.stdout.readline().strip()
        assert address.startswith("tcp://"), address
        grid, results = _grid(tmp_path, VARIANTS), tmp_path / "results.csv"
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "smcimm",
                "sweep",
                "--grid",
                str(grid),
                "--results",
                str(results),
                "--scheduler",
                address,
                "--chunk",
                "3",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        assert done.returncode == 0, done.stderr
    finally:
        cluster.stdin.close()
        cluster.wait(timeout=60)
    rows = read_results(results)
    assert sorted((r["variant"], int(r["seed"])) for r in rows) == sorted(
        (v, s) for v in ("paper-default", "epsilon-1") for s in range(4)
    )
    assert all(r["backend"] == "compiled" and r["steps"] == STEPS for r in rows)


def _task_seconds(tasks, costs):
    return [len(seeds) * costs[index] for index, seeds in tasks]


def test_plan_covers_every_seed_once_with_small_tasks_at_the_end():
    """A second of work per task while much is left, then shrinking to MIN_TASK_SECONDS (to single
    seeds for the last few): the workers finish within about one seed of each other."""
    from smcimm.sweep.runner import MIN_TASK_SECONDS, TAIL_TASKS, TASK_SECONDS, plan_chunks

    seeds, costs = [list(range(200)), list(range(7, 107))], [0.08, 0.04]  # two variants [s per seed]
    tasks = plan_chunks(seeds, costs, workers=2)
    for index in (0, 1):  # every seed once, each variant's in order
        assert [s for i, chunk in tasks if i == index for s in chunk] == seeds[index]
    work = _task_seconds(tasks, costs)
    assert max(work) <= TASK_SECONDS + max(costs) and work[0] >= TASK_SECONDS
    assert len(seeds[1]) == 100 and tasks[-1] == (1, [106])  # the last task: one seed
    small = [seconds for seconds in work if seconds < MIN_TASK_SECONDS]  # only the last seeds' tasks
    assert sum(small) <= TAIL_TASKS * 2 * MIN_TASK_SECONDS and work.index(small[0]) > len(work) // 2
    left = sum(work)
    for seconds in work:  # never more than a quarter of what is left
        assert seconds <= max(left / 4, MIN_TASK_SECONDS) + max(costs) + 1e-12  # + the seed rounded up
        left -= seconds


def test_plan_spreads_few_seeds_over_the_workers():
    """Short runs (or a far-off estimate): never more than 1/(2 x workers) of the seeds left per task."""
    from smcimm.sweep.runner import plan_chunks

    assert [len(s) for _, s in plan_chunks([list(range(4))], [1e-4], 2)] == [1, 1, 1, 1]
    assert [len(s) for _, s in plan_chunks([list(range(8))], [1e-4], 2)] == [2, 2, 1, 1, 1, 1]
    assert plan_chunks([[3]], [100.0], 2) == [(0, [3])]
    assert plan_chunks([[], [0, 1]], [0.1, 0.1], 1) == [(1, [0]), (1, [1])]


def test_worker_keeps_a_variants_setup_across_chunks(tmp_path, monkeypatch):
    """The second chunk of a variant reuses the first's scenario, controller setup and backend; its
    rows equal those of a fresh setup."""
    from smcimm.sweep import runner as sweep

    grid = load_grid(_grid(tmp_path, VARIANTS))
    calls = []
    original = sweep.controller_setup
    monkeypatch.setattr(sweep, "controller_setup", lambda *a: calls.append(a) or original(*a))
    monkeypatch.setattr(sweep, "_WORKER_SETUP", {})
    args = (grid.base_data, str(grid.base_path), grid.variants[0])
    first = sweep.run_cells(*args, [0], "reference")
    second = sweep.run_cells(*args, [1], "reference")
    assert len(calls) == 1
    sweep.run_cells(grid.base_data, str(grid.base_path), grid.variants[1], [0], "reference")
    assert len(calls) == 2  # another variant: its own setup
    monkeypatch.setattr(sweep, "_WORKER_SETUP", {})
    fresh = sweep.run_cells(*args, [1], "reference")
    assert len(calls) == 3 and repr(fresh) == repr(second) and first[0]["seed"] == 0  # repr: NaN == NaN


def test_a_chunk_says_whether_it_built_the_setup_and_where_its_time_went(tmp_path, monkeypatch):
    """A worker's first chunk of a variant builds its setup (setup_seconds > 0), the next does not; the
    seeds' time is part of the task's; the rows are the key columns then the sorted measures."""
    from smcimm.sweep import runner as sweep

    grid = load_grid(_grid(tmp_path, VARIANTS))
    monkeypatch.setattr(sweep, "_WORKER_SETUP", {})
    args = (grid.base_data, str(grid.base_path), grid.variants[0])
    first, second = (sweep.run_chunk(*args, seeds, "reference") for seeds in ([0, 1], [2]))
    assert first.setup_seconds > 0 and second.setup_seconds == 0 and first.worker == second.worker
    for chunk in (first, second):
        assert 0 < chunk.seed_seconds <= chunk.task_seconds - chunk.setup_seconds
        assert 0 < chunk.seed_cpu_seconds
    names = first.fields[6:]
    assert first.fields[:6] == ("cell", "variant", "factor", "seed", "backend", "steps")
    assert list(names) == sorted(names) and "improvement_position" in names
    assert [row[3] for row in first.rows] == [0, 1] and all(
        len(row) == len(first.fields) for row in first.rows
    )


def test_results_table_writes_in_the_tables_column_order_and_adds_missing_columns(tmp_path):
    """Rows arriving as value tuples land under the right headers of an existing table (its own column
    order), and a column the table lacks is added, empty in its old rows."""
    from smcimm.sweep.table import ResultsTable

    path = tmp_path / "results.csv"
    path.write_text("cell,variant,factor,seed,backend,steps,b,a\nc0,v,f,0,compiled,10,2.0,1.0\n")
    table = ResultsTable(path, {"command": "cmd"})
    fields = ("cell", "variant", "factor", "seed", "backend", "steps", "a", "b")
    table.append(fields, [("c0", "v", "f", 1, "compiled", 10, 1.5, 2.5)])
    table.append(fields, [("c0", "v", "f", 2, "compiled", 10, 0.1, float("nan"))])
    table.close()
    rows = read_results(path)
    assert path.read_text().splitlines()[0] == "cell,variant,factor,seed,backend,steps,b,a,command"
    assert [(r["seed"], r["a"], r["b"], r["command"]) for r in rows[:2]] == [
        (0.0, 1.0, 2.0, ""),
        (1.0, 1.5, 2.5, "cmd"),
    ]
    assert rows[2]["a"] == 0.1 and np.isnan(rows[2]["b"])
