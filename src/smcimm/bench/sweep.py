"""The sweep's throughput against its limit, measured side by side in one run.

The limit of ``workers`` worker processes is ``workers / t_seed``, where ``t_seed`` is the intrinsic work
of one seed measured here in this process: its two compiled rollouts (SMC, SMC-IMM) and its noise draws,
measured before and after the sweep and averaged (a change of the machine's speed during the
measurement then moves the sweep and its limit alike).
Everything else a sweep does (input tables, metrics, scheduling, transfer, the CSV) is overhead on it.
The sweep's rate is that of :func:`smcimm.sweep.runner.run_sweep` on a one-variant grid of the base scenario,
from the tasks' submission to the last row appended (cluster start-up excluded, worker warm-up included).
Beside it, where the workers' time went (:func:`sweep_split`): the part of it inside ``simulate`` and
``study_row`` is what a cheaper seed speeds up; the rest is the sweep's own overhead.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from smcimm.io import resources
from smcimm.sim.plant import draw_noise
from smcimm.sim.run_setup import run_setup
from smcimm.sim.scenario import load_scenario
from smcimm.sim.simulate import controller_setup, get_backend, rollout_inputs, simulate
from smcimm.study.sweep_metrics import study_row
from smcimm.sweep.runner import load_grid, run_sweep

__all__ = ["intrinsic_seconds_per_seed", "worker_seconds_per_seed", "measure_sweep", "sweep_split"]


def intrinsic_seconds_per_seed(scenario, backend, seeds: int = 5) -> float:
    """Median over ``seeds`` seeds of the time [s] of one seed's two C rollouts plus its noise draws."""
    models = controller_setup(scenario)
    run = run_setup(scenario)
    backend.rollout_smc_imm(rollout_inputs(scenario, 0, run), models)  # library loaded, caches warm
    times = []
    for seed in range(seeds):
        inputs = rollout_inputs(scenario, seed, run)
        start = time.perf_counter()
        draw_noise(scenario, seed)
        backend.rollout_smc(inputs, models)
        backend.rollout_smc_imm(inputs, models)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def worker_seconds_per_seed(scenario, backend, seeds: int = 3) -> float:
    """Median over ``seeds`` seeds of the time [s] a worker spends on one seed in this process:
    :func:`smcimm.sim.simulate.simulate` and :func:`smcimm.study.sweep_metrics.study_row`, nothing of dask."""
    models = controller_setup(scenario)
    run = run_setup(scenario, models)
    times = []
    for seed in range(seeds):
        start = time.perf_counter()
        study_row(simulate(scenario, seed, backend, models, run))
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _one_variant_grid(directory: Path, scenario_path: Path, seeds: int) -> Path:
    path = directory / "grid.toml"
    path.write_text(
        f'name = "bench"\nbase = "{scenario_path.as_posix()}"\nseeds = {seeds}\n\n'
        '[[variant]]\nname = "base"\nfactor = "reference"\nset = {}\n'
    )
    return path


def measure_sweep(
    seeds: int = 200,
    workers: int = 2,
    chunk: int | None = None,
    scenario_path: str | Path | None = None,
    scheduler: str | None = None,
    backend_options: dict | None = None,
) -> dict[str, float]:
    """Runs per second of a ``seeds``-seed one-variant sweep on ``workers`` workers, beside its limit,
    and where the workers' time went.

    Returns
    -------
    dict
        ``sweep_runs_per_second``, ``sweep_limit_runs_per_second`` (``workers`` / intrinsic seconds per
        seed), ``sweep_fraction_of_limit``, ``sweep_intrinsic_seconds_per_seed`` [s] (the mean of its
        measurements before and after the sweep), ``sweep_worker_seconds_per_seed`` [s] (a seed with its
        metrics, alone in this process), and :func:`sweep_split` of the sweep's timing; ``sweep_seeds``,
        ``sweep_workers``.
    """
    scenario_path = Path(scenario_path or resources.scenarios_dir() / "paper.toml").resolve()
    scenario, backend = load_scenario(scenario_path), get_backend("compiled", **(backend_options or {}))
    intrinsic_before = intrinsic_seconds_per_seed(scenario, backend)
    worker = worker_seconds_per_seed(scenario, backend)
    with tempfile.TemporaryDirectory(prefix="smcimm-sweep-bench-") as tmp:
        grid = load_grid(_one_variant_grid(Path(tmp), scenario_path, seeds))
        timing: dict = {}
        runs = run_sweep(
            grid,
            Path(tmp) / "sweep.csv",
            scheduler=scheduler,
            workers=workers,
            chunk=chunk,
            progress=False,
            backend_options=backend_options,
            timing=timing,
            command="smcimm.bench.sweep.measure_sweep",
        )
    rate = runs / (timing["finished"] - timing["submitted"])
    intrinsic = 0.5 * (intrinsic_before + intrinsic_seconds_per_seed(scenario, backend))
    limit = workers / intrinsic
    return {
        "sweep_runs_per_second": rate,
        "sweep_limit_runs_per_second": limit,
        "sweep_fraction_of_limit": rate / limit,
        "sweep_intrinsic_seconds_per_seed": intrinsic,
        "sweep_worker_seconds_per_seed": worker,
        "sweep_fraction_of_workers": rate * worker / workers,
        **sweep_split(timing, runs),
        "sweep_seeds": seeds,
        "sweep_workers": workers,
    }


def sweep_split(timing: dict, runs: int) -> dict:
    """Where a sweep's time went, from :func:`smcimm.sweep.runner.run_sweep`'s ``timing``: as fractions of the
    workers' capacity (``workers`` x wall time from submission to the last row written).

    Returns
    -------
    dict
        ``sweep_seed_fraction``: the workers' time inside ``simulate`` and ``study_row``; 1 minus it is
        the sweep's own overhead (idle at the start and end, scheduling, transfer, the variant's setup,
        the rows), what stays of it if the seeds get cheaper. ``sweep_compute_fraction``: the workers'
        time in tasks (dask's task stream); ``sweep_start_idle_fraction``, ``sweep_end_idle_fraction``:
        the workers waiting for their first task and after their last. ``sweep_setup_fraction``: building
        the variant's setup (in the first task of each worker).
        ``sweep_own_cpu_fraction``: CPU time of everything but the seeds (the workers' event loops and
        task handling, this process's scheduler, nannies and row writing), competing with the seeds
        for the cores; ``sweep_main_cpu_fraction``: this process's part of it.
        ``sweep_in_worker_seconds_per_seed`` [s]: a seed's wall time in the workers (against
        ``sweep_worker_seconds_per_seed`` alone: what sharing the cores costs it).
        ``sweep_tasks``, ``sweep_task_seconds`` [s] (a task's mean time in its seeds),
        ``sweep_chunk_overhead_fraction``: scheduling and transfer against that, per task: the workers'
        waits between two tasks and dask's handling of a task around :func:`smcimm.sweep.runner.run_chunk`
        (its time in the task stream beyond the function's own); ``sweep_setup_builds`` (the most
        setups one worker built: 1 for a one-variant sweep).
    """
    capacity = timing["workers"] * (timing["finished"] - timing["submitted"])
    own_cpu = timing["worker_cpu_seconds"] - timing["seed_cpu_seconds"] + timing["main_cpu_seconds"]
    return {
        "sweep_seed_fraction": timing["seed_seconds"] / capacity,
        "sweep_compute_fraction": timing["compute_seconds"] / capacity,
        "sweep_start_idle_fraction": timing["start_idle_seconds"] / capacity,
        "sweep_end_idle_fraction": timing["end_idle_seconds"] / capacity,
        "sweep_setup_fraction": timing["setup_seconds"] / capacity,
        "sweep_own_cpu_fraction": own_cpu / capacity,
        "sweep_main_cpu_fraction": timing["main_cpu_seconds"] / capacity,
        "sweep_in_worker_seconds_per_seed": timing["seed_seconds"] / runs,
        "sweep_tasks": timing["tasks"],
        "sweep_task_seconds": timing["seed_seconds"] / timing["tasks"],
        "sweep_chunk_overhead_fraction": (
            timing["gap_seconds"] + timing["compute_seconds"] - timing["task_seconds"]
        )
        / timing["seed_seconds"],
        "sweep_setup_builds": max(timing["setup_builds"].values()),
    }
