"""The benchmark's Monte Carlo rows: one seed against its C work, the sweep against its limit, the main
job against its target, each measured ``runs`` times with its spread.

The rows are measured in turn within each run (one seed, the sweep, the main job, then again), so that
a change of the machine's load between runs touches every row alike. ``bench.json`` keeps the keys of
one run, each the median over the runs, and gains ``spread``: min, median and max over the runs of
every number, and of each row's ratio to its target's reference (``per_seed_ratio``: seed / C work,
``sweep_fraction_of_limit``, ``main_job_ratio``: total / (2 x simulation + 1 s)).
"""

from __future__ import annotations

import statistics

from smcimm.bench.main_job import format_main_job, main_job_seconds, main_job_target
from smcimm.bench.sweep import measure_sweep

__all__ = ["monte_carlo_rows", "spread_of", "format_monte_carlo", "format_per_seed"]

#: Keys of a run's sweep row that count things (the same in every run): kept as measured, no spread.
_COUNTS = ("sweep_seeds", "sweep_workers", "sweep_tasks", "sweep_setup_builds")


def _one_run(per_seed, sweep_seeds: int, main_job_seeds: int, main_job_scenario, precision: str) -> dict:
    """Every number of one run, flat: per-seed keys (and ``per_seed_split_*``), sweep keys, ``main_job_*``."""
    row = per_seed()
    sample = {
        "per_seed_seconds": row["per_seed_seconds"],
        "per_seed_c_seconds": row["per_seed_c_seconds"],
        "per_seed_ratio": row["per_seed_seconds"] / row["per_seed_c_seconds"],
        **{f"per_seed_split_{k}": v for k, v in row["per_seed_split"].items()},
    }
    if sweep_seeds > 0:
        sample.update(measure_sweep(sweep_seeds))
    if main_job_seeds:
        job = main_job_seconds(main_job_seeds, main_job_scenario, precision)
        sample.update({f"main_job_{k}": v for k, v in job.items()})
        sample["main_job_ratio"] = job["total"] / main_job_target(job)
    return sample


def spread_of(values: list[float]) -> dict[str, float]:
    """``min``, ``median`` and ``max`` of ``values``."""
    return {"min": min(values), "median": statistics.median(values), "max": max(values)}


def monte_carlo_rows(
    per_seed,
    *,
    sweep_seeds: int = 0,
    main_job_seeds: int = 20,
    main_job_scenario=None,
    precision: str = "double",
    runs: int = 1,
    stage=None,
) -> dict:
    """The Monte Carlo rows of ``bench.json``, measured ``runs`` times.

    Parameters
    ----------
    per_seed : callable
        ``per_seed()``: the per-seed row of one run (:func:`smcimm.bench.per_seed.per_seed_row`: keys
        ``per_seed_seconds``, ``per_seed_c_seconds``, ``per_seed_split``).
    sweep_seeds : int
        Seeds of :func:`smcimm.bench.sweep.measure_sweep` (0: no sweep row).
    main_job_seeds : int
        ``--seeds`` of :func:`smcimm.bench.main_job.main_job_seconds` (0: no main-job row), on
        ``main_job_scenario``, at ``precision``.
    runs : int
        Repetitions of the three rows.
    stage : callable, optional
        ``stage(name)`` of the benchmark's progress bar, called at the start of each run.

    Returns
    -------
    dict
        ``per_seed_seconds``, ``per_seed_c_seconds``, the sweep's keys, ``main_job_seconds``
        {imports, simulation, figures, total} (medians over the runs), ``monte_carlo_runs``,
        ``spread`` (key -> :func:`spread_of`) and ``per_seed_split`` (medians of the parts of a seed,
        for the table).
    """
    samples = []
    for index in range(runs):
        if stage is not None:
            stage(f"per seed, sweep, main job (run {index + 1}/{runs})")
        samples.append(_one_run(per_seed, sweep_seeds, main_job_seeds, main_job_scenario, precision))
    spread = {key: spread_of([s[key] for s in samples]) for key in samples[0] if key not in _COUNTS}
    result = {
        key: value["median"]
        for key, value in spread.items()
        if not key.startswith(("main_job_", "per_seed_"))
    }
    result.update({key: samples[0][key] for key in _COUNTS if key in samples[0]})
    result.update(
        per_seed_seconds=spread["per_seed_seconds"]["median"],
        per_seed_c_seconds=spread["per_seed_c_seconds"]["median"],
        per_seed_split={
            key[len("per_seed_split_") :]: value["median"]
            for key, value in spread.items()
            if key.startswith("per_seed_split_")
        },
    )
    if main_job_seeds:
        result["main_job_seconds"] = {
            k: spread[f"main_job_{k}"]["median"] for k in ("imports", "simulation", "figures", "total")
        }
    result["monte_carlo_runs"] = runs
    result["spread"] = {key: value for key, value in spread.items() if not key.startswith("per_seed_split_")}
    return result


def _range(spread: dict, key: str, runs: int, met, unit: str = "") -> str:
    """``"; N runs: min-max unit, met in every run"`` of ``key`` (a ratio to a target: ``met(value)``)
    if it was measured more than once, else ""."""
    if runs < 2 or key not in spread:
        return ""
    low, high = spread[key]["min"], spread[key]["max"]
    verdict = (
        "met in every run"
        if met(low) and met(high)
        else "missed in every run"
        if not (met(low) or met(high))
        else "met in some runs"
    )
    return f"; {runs} runs: {low:.2f}-{high:.2f}{unit}, {verdict}"


def format_monte_carlo(result: dict) -> list[str]:
    """The table's lines of the Monte Carlo rows (with each row's range over the runs, if several)."""
    spread, runs = result.get("spread", {}), result.get("monte_carlo_runs", 1)
    lines = []
    if "main_job_seconds" in result:
        lines.append(
            format_main_job(result["main_job_seconds"])
            + _range(spread, "main_job_ratio", runs, lambda r: r <= 1.0, " of the target")
        )
    sweep = _sweep_lines(result)
    if sweep:
        sweep[0] += _range(spread, "sweep_fraction_of_limit", runs, lambda f: f >= 0.85)
    lines += sweep
    if "per_seed_split" in result:
        ratio = spread["per_seed_ratio"]["median"] if "per_seed_ratio" in spread else None
        lines.append(
            format_per_seed(result, _range(spread, "per_seed_ratio", runs, lambda r: r <= 1.15, "x"), ratio)
        )
    return lines


def format_per_seed(row: dict, runs: str = "", ratio: float | None = None) -> str:
    """The per-seed row of the table: its cost, its intrinsic work, the ratio (``ratio``, e.g. the
    median of the runs' ratios, else that of the two times) and the target (then ``runs``, the range
    over the runs), and the parts of the seed."""
    split = ", ".join(f"{name} {1e3 * value:.1f} ms" for name, value in row["per_seed_split"].items())
    ratio = row["per_seed_seconds"] / row["per_seed_c_seconds"] if ratio is None else ratio
    return (
        f"per seed (simulate + metrics): {1e3 * row['per_seed_seconds']:.1f} ms vs C rollouts + noise draws "
        f"{1e3 * row['per_seed_c_seconds']:.1f} ms: {ratio:.2f}x (target <= 1.15x{runs})  [{split}]"
    )


def _sweep_lines(result: dict) -> list[str]:
    """The sweep's row of the table (none if it was not run)."""
    if "sweep_runs_per_second" not in result:
        return []
    rate, limit = result["sweep_runs_per_second"], result["sweep_limit_runs_per_second"]
    workers = result["sweep_workers"]
    ok = "met" if rate >= 0.85 * limit else "MISSED"
    intrinsic_ms, alone_ms, in_worker_ms = (
        result[f"sweep_{k}_seconds_per_seed"] * 1e3 for k in ("intrinsic", "worker", "in_worker")
    )
    return [
        f"sweep, {result['sweep_seeds']} seeds on {workers} workers ({result['sweep_tasks']} tasks): "
        f"{rate:.1f} runs/s, limit {limit:.1f} ({workers} / {intrinsic_ms:.1f} ms of C rollouts + noise "
        f"per seed); "
        f"target >= 0.85 of the limit: {rate / limit:.2f} ({ok})",
        f"  a seed with its metrics: {alone_ms:.1f} ms alone, {in_worker_ms:.1f} ms in a worker; "
        f"the workers' time in seeds {result['sweep_seed_fraction']:.3f}, the sweep's own overhead "
        f"{1 - result['sweep_seed_fraction']:.3f} of it (idle at start and end, scheduling, transfer, setup "
        f"{result['sweep_setup_fraction']:.3f}, rows); CPU beside the seeds "
        f"{result['sweep_own_cpu_fraction']:.3f} of the cores (this process "
        f"{result['sweep_main_cpu_fraction']:.3f}); scheduling and transfer "
        f"{result['sweep_chunk_overhead_fraction']:.3f} of a task's "
        f"{result['sweep_task_seconds'] * 1e3:.0f} ms "
        f"(target < 0.05); setups built per worker: {result['sweep_setup_builds']}",
    ]
