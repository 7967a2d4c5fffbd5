"""Monte Carlo sweeps of scenario variants on dask.distributed, resumable from a CSV results table.

A grid file (``model/eha/sweeps/readings.toml``) names a base scenario and variants, each a set of dotted
keys of that scenario with replacement values. Every (variant, seed) cell runs both controllers on the
compiled backend and yields one row of :func:`smcimm.study.sweep_metrics.study_row`. Rows are appended to the
results table as they finish; a cell already in the table (same variant content, same seed) is not
run again, so an interrupted sweep resumes where it stopped.

The grid file is read by :mod:`smcimm.sweep.grid`, the table written by :mod:`smcimm.sweep.table`, the
cluster started by :mod:`smcimm.sweep.cluster`; here, the tasks: what a worker runs and keeps
(:func:`run_chunk`), how the seeds are cut into tasks (:func:`plan_chunks`) and the sweep itself.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from smcimm.interrupt import Interrupted, deferred_interrupts
from smcimm.io import resources
from smcimm.io.provenance import sweep_columns
from smcimm.sim.run_setup import run_setup
from smcimm.sim.simulate import controller_setup, get_backend, simulate
from smcimm.sim.variant_trees import generate_variant, needs_variant
from smcimm.study.sweep_metrics import study_row
from smcimm.sweep.cluster import (
    WORKER_ENVIRON,
    WORKER_PRELOAD,
    close_quietly,
    cpu_seconds,
    local_cluster,
    start_forkserver,
)
from smcimm.sweep.grid import (
    DEFAULT_GRID_FILE,
    Grid,
    GridError,
    Variant,
    apply_overrides,
    load_grid,
)
from smcimm.sweep.grid import variant_scenario as _variant_scenario
from smcimm.sweep.table import KEY_COLUMNS as _KEY_COLUMNS
from smcimm.sweep.table import ResultsTable, read_results

__all__ = [
    "GridError",
    "Variant",
    "Grid",
    "Chunk",
    "load_grid",
    "apply_overrides",
    "run_chunk",
    "run_cells",
    "variant_trees",
    "run_sweep",
    "plan_chunks",
    "read_results",
    "DEFAULT_GRID_FILE",
]


#: Per-worker setup of the variants seen so far, keyed by (variant cell, backend, options, tree, build dir):
#: a worker process keeps its parsed scenario, controller setup and loaded library across chunks.
_WORKER_SETUP: dict[tuple, tuple] = {}
_WORKER_SETUP_SIZE = 8


def _worker_setup(
    base_data: dict,
    base_path: str,
    variant: Variant,
    backend: str,
    options: dict | None,
    generated_dir: str | None,
) -> tuple[tuple, bool]:
    """((scenario, controller setup, run setup, backend instance), built now) of one variant: built once
    per worker process, then reused by its later chunks."""
    key = (
        variant.cell,
        base_path,
        backend,
        repr(sorted((options or {}).items())),
        generated_dir,
        str(resources.build_dir()),
    )
    built = key not in _WORKER_SETUP
    if built:
        if len(_WORKER_SETUP) >= _WORKER_SETUP_SIZE:
            _WORKER_SETUP.pop(next(iter(_WORKER_SETUP)))
        scenario = _variant_scenario(base_data, base_path, variant)
        models = controller_setup(scenario, generated_dir)
        _WORKER_SETUP[key] = (
            scenario,
            models,
            run_setup(scenario, models),
            get_backend(backend, **(options or {})),
        )
    return _WORKER_SETUP[key], built


@dataclass(frozen=True)
class Chunk:
    """What a task sends back: its rows as values in the order of ``fields`` (the key columns, then
    the measures of ``study_row`` sorted by name), and where its time went.

    Attributes
    ----------
    fields : tuple of str
    rows : list of tuple
        One per seed.
    seed_seconds, seed_cpu_seconds : float
        Wall and CPU (the task's thread) time in ``simulate`` and ``study_row`` over the seeds [s].
    task_seconds : float
        Wall time of the whole task [s] (the seeds, the setup and the rows).
    setup_seconds : float
        Of it, building the variant's setup (0 if the worker already had it) [s].
    worker : str
        ``host:pid`` of the worker process.
    """

    fields: tuple[str, ...]
    rows: list[tuple]
    seed_seconds: float
    seed_cpu_seconds: float
    task_seconds: float
    setup_seconds: float
    worker: str


def run_chunk(
    base_data: dict,
    base_path: str,
    variant: Variant,
    seeds: list[int],
    backend: str,
    options: dict | None = None,
    generated_dir: str | None = None,
) -> Chunk:
    """Run ``seeds`` of one variant (a dask task): its :class:`Chunk`. ``options`` go to the backend's
    factory (e.g. the compiled backend's ``policy``, so ``--no-build`` holds on workers);
    ``generated_dir`` is the variant's generated tree when its modelling error is in the controller
    (:func:`smcimm.sim.variant_trees.generate_variant`, run before the tasks are submitted). The variant's
    scenario, controller setup and backend are kept by the worker for its next chunks."""
    start = time.perf_counter()
    (scenario, models, run, runner), built = _worker_setup(
        base_data, base_path, variant, backend, options, generated_dir
    )
    setup = time.perf_counter() - start if built else 0.0
    key = (variant.cell, variant.name, variant.factor)
    names, rows, seed_wall, seed_cpu = None, [], 0.0, 0.0
    for seed in seeds:
        wall, cpu = time.perf_counter(), time.thread_time()
        row = study_row(simulate(scenario, seed, runner, models, run))
        seed_cpu += time.thread_time() - cpu
        seed_wall += time.perf_counter() - wall
        if names is None:
            names = tuple(sorted(row))
        elif len(row) != len(names):
            raise ValueError(
                f"variant {variant.name!r}, seed {seed}: study_row gave other measures than seed "
                f"{seeds[0]}'s: {sorted(row)}"
            )
        rows.append((*key, seed, backend, scenario.time.steps, *(row[name] for name in names)))
    return Chunk(
        _KEY_COLUMNS + (names or ()),
        rows,
        seed_wall,
        seed_cpu,
        time.perf_counter() - start,
        setup,
        f"{socket.gethostname()}:{os.getpid()}",
    )


def run_cells(
    base_data: dict,
    base_path: str,
    variant: Variant,
    seeds: list[int],
    backend: str,
    options: dict | None = None,
    generated_dir: str | None = None,
) -> list[dict]:
    """The rows of :func:`run_chunk` as dicts (column -> value), one per seed."""
    chunk = run_chunk(base_data, base_path, variant, seeds, backend, options, generated_dir)
    return [dict(zip(chunk.fields, row)) for row in chunk.rows]


#: Work of one seed per closed-loop step [s] of each backend (both controllers and the row's measures,
#: this machine kind: 50-80 ms at 80,000 steps compiled, ~100x that in numpy): an estimate that
#: sizes the tasks.
SEED_SECONDS_PER_STEP = {"compiled": 1e-6, "reference": 1e-4}
#: Work of the largest task [s]: a Ctrl-C loses at most this much per worker.
TASK_SECONDS = 1.0
#: Work of the smallest task (but the last few seeds') [s]: a task's scheduling, transfer and row
#: writing cost 10-15 ms of CPU here (main process and worker; ``measure_sweep(chunk=1)`` against the
#: default plan), under 5 % of it.
MIN_TASK_SECONDS = 0.25
#: A task takes at most 1/(TAIL_TASKS x workers) of the work left, so that the last tasks are small and
#: the workers finish together (idle at the end: about one small task on one worker).
TAIL_TASKS = 2


def plan_chunks(
    seed_lists: list[list[int]], seconds_per_seed: list[float], workers: int
) -> list[tuple[int, list[int]]]:
    """Tasks (index into ``seed_lists``, seeds) covering every seed once, in the order they should run.

    A task holds :data:`TASK_SECONDS` of estimated work while much is left, then 1/(:data:`TAIL_TASKS` x
    ``workers``) of what is left (down to :data:`MIN_TASK_SECONDS`), and never more than that share of
    the seeds left, so that every worker gets work even if the estimate is far off.
    """
    work = sum(len(s) * c for s, c in zip(seed_lists, seconds_per_seed))
    seeds_left = sum(len(s) for s in seed_lists)
    share = TAIL_TASKS * max(workers, 1)
    tasks = []
    for index, (seeds, cost) in enumerate(zip(seed_lists, seconds_per_seed)):
        start = 0
        while start < len(seeds):
            seconds = min(TASK_SECONDS, max(MIN_TASK_SECONDS, work / share))
            size = max(1, min(math.ceil(seconds / max(cost, 1e-12)), math.ceil(seeds_left / share)))
            tasks.append((index, seeds[start : start + size]))
            size = len(tasks[-1][1])
            start, work, seeds_left = start + size, work - size * cost, seeds_left - size
    return tasks


def _todo(
    grid: Grid, seeds: int, done: set, chunk: int | None, workers: int, backend: str
) -> list[tuple[Variant, list[int]]]:
    missing = [[s for s in range(seeds) if (v.cell, s) not in done] for v in grid.variants]
    if chunk:
        return [
            (v, m[i : i + chunk]) for v, m in zip(grid.variants, missing) for i in range(0, len(m), chunk)
        ]
    base_steps = grid.base_data.get("time", {}).get("steps", 0)
    per_step = SEED_SECONDS_PER_STEP.get(backend, SEED_SECONDS_PER_STEP["compiled"])
    costs = [max(v.overrides.get("time.steps", base_steps), 1) * per_step for v in grid.variants]
    return [(grid.variants[i], s) for i, s in plan_chunks(missing, costs, workers)]


def variant_trees(grid: Grid, names: set[str]) -> dict[str, str]:
    """Generated trees of the variants among ``names`` whose compiled controller differs from
    generated/'s (modelling error in the controller, certified gain): generated here, once, before any
    task runs (``smcimm.sim.variant_trees.generate_variant``)."""
    trees = {}
    for variant in grid.variants:
        if variant.name in names:
            scenario = _variant_scenario(grid.base_data, str(grid.base_path), variant)
            if needs_variant(scenario):
                trees[variant.name] = str(generate_variant(scenario))
    return trees


def run_sweep(
    grid: Grid,
    results: str | Path,
    seeds: int | None = None,
    scheduler: str | None = None,
    workers: int = 2,
    chunk: int | None = None,
    backend: str = "compiled",
    progress: bool = True,
    max_tasks: int | None = None,
    backend_options: dict | None = None,
    command: str = "smcimm.sweep.runner.run_sweep",
    timing: dict | None = None,
) -> int:
    """Run every missing (variant, seed) cell of ``grid`` on dask and append its rows to ``results``.

    Parameters
    ----------
    grid : Grid
    results : path
        CSV results table (created if absent; existing rows are kept and their cells skipped).
    seeds : int, optional
        Seeds 0..seeds-1 per variant (default: the grid's ``seeds``).
    scheduler : str, optional
        Address of an existing dask scheduler; default a LocalCluster of ``workers`` processes.
    chunk : int, optional
        Seeds per dask task (default :func:`plan_chunks`: up to about a second of work per task,
        smaller towards the end).
    max_tasks : int, optional
        Stop after this many tasks (used by the tests to simulate an interrupted sweep).
    backend_options : dict, optional
        Passed to the backend's factory on every worker (``{"policy": LibraryPolicy(build=False)}``).
    command : str
        The command line, recorded in every row with the other provenance columns.
    timing : dict, optional
        Filled for the benchmark (:func:`smcimm.bench.sweep.measure_sweep`): ``perf_counter`` times
        ``submitted`` (before the first task is sent) and ``finished`` (last row written); from dask's
        task stream ``compute_seconds`` (the workers' time in tasks), ``start_idle_seconds``,
        ``end_idle_seconds``, ``gap_seconds`` (their waits for the first task, after the last and
        between two) and ``workers``; from
        the tasks' :class:`Chunk` the sums ``seed_seconds``, ``seed_cpu_seconds``, ``task_seconds``,
        ``setup_seconds``, ``tasks`` and ``setup_builds`` (worker -> setups built); the CPU seconds
        between submission and the last row of this process (``main_cpu_seconds``; of it the thread
        submitting and writing the rows, ``main_thread_cpu_seconds``) and of the workers
        (``worker_cpu_seconds``, summed).

    Returns
    -------
    int
        Number of rows appended.

    Raises
    ------
    smcimm.interrupt.Interrupted
        On Ctrl-C, after closing the cluster: its message says how many cells the table keeps.
    """
    results = Path(results)
    seeds = seeds or grid.seeds
    done = {(row["cell"], int(row["seed"])) for row in read_results(results)}
    tasks = _todo(grid, seeds, done, chunk, workers, backend)[:max_tasks]
    if not tasks:
        return 0
    cluster, client, bar, table = None, None, None, None
    try:
        trees, columns = _prepare(grid, tasks, results, backend, backend_options, command)
        table = ResultsTable(results, columns)
        cluster, client = _connect(scheduler, workers, progress)

        bar = tqdm(total=sum(len(s) for _, s in tasks), unit="run", disable=not progress)
        appended = _run_tasks(client, grid, tasks, (backend, backend_options, trees), table, bar, timing)
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C while closing changes nothing
        if table is not None:
            table.close()
        close_quietly(bar, client, cluster)
        kept = _kept_cells(grid, seeds, results)
        raise Interrupted(
            f"{kept} of {len(grid.variants) * seeds} cells kept in {results}, rerun to resume"
        ) from None
    table.close()
    bar.close()
    client.close()
    if cluster is not None:
        cluster.close()
    return appended


def _prepare(
    grid: Grid, tasks: list, results: Path, backend: str, backend_options: dict | None, command: str
) -> tuple[dict, dict]:
    """The library built (or refused) and the variants' trees generated here, once, before the workers
    start; the results' directory; (trees, provenance columns)."""
    runner = get_backend(backend, **(backend_options or {}))
    trees = variant_trees(grid, {variant.name for variant, _ in tasks})
    if backend == "compiled":
        for tree in trees.values():
            runner.library(tree)
    results.parent.mkdir(parents=True, exist_ok=True)
    return trees, sweep_columns(grid.base_path, command, (backend_options or {}).get("precision", "double"))


def _connect(scheduler: str | None, workers: int, progress: bool) -> tuple:
    """(LocalCluster or None, Client) of ``scheduler``, or of a new LocalCluster of ``workers``."""
    if scheduler is None:
        start_forkserver(WORKER_ENVIRON, WORKER_PRELOAD)
    # dask: loaded only when a sweep connects to its cluster
    from dask.distributed import Client

    if progress:
        print(
            f"smcimm: {'connecting to ' + scheduler if scheduler else f'starting {workers} dask worker(s)'}"
            " ...",
            file=sys.stderr,
            flush=True,
        )
    cluster = None if scheduler else local_cluster(workers)
    return cluster, Client(scheduler or cluster)


def _run_tasks(
    client, grid: Grid, tasks: list, run: tuple, table: ResultsTable, bar, timing: dict | None
) -> int:
    """Submit ``tasks`` and write each chunk's rows as it arrives (results gathered in the background;
    a finished chunk is released from its worker once written). ``run``: (backend, options, trees)."""
    # dask: loaded with the cluster
    from dask.distributed import as_completed

    backend, options, trees = run
    if timing is not None:
        client.get_task_stream(count=1)  # installs the scheduler's record of task start/stop times
        cpu, thread = cpu_seconds(client), time.thread_time()
        since, timing["submitted"] = time.time(), time.perf_counter()
    futures = [
        client.submit(
            run_chunk,
            grid.base_data,
            str(grid.base_path),
            variant,
            seed_list,
            backend,
            options,
            trees.get(variant.name),
            pure=False,
        )
        for variant, seed_list in tasks
    ]
    chunks, appended = as_completed(futures, with_results=True), 0
    futures.clear()
    stats = _ChunkStats()
    for _, chunk in chunks:
        with deferred_interrupts():  # a row is appended whole or not at all
            table.append(chunk.fields, chunk.rows)
        appended += len(chunk.rows)
        bar.update(len(chunk.rows))
        stats.add(chunk)
    if timing is not None:
        timing["finished"], until = time.perf_counter(), time.time()
        timing["main_thread_cpu_seconds"] = time.thread_time() - thread
        timing.update(_compute_seconds(client, since, until), **stats.totals(), **_cpu_since(client, cpu))
    return appended


class _ChunkStats:
    """Sums of the :class:`Chunk` timings and the setups each worker built."""

    def __init__(self):
        self.sums = dict.fromkeys(("seed_seconds", "seed_cpu_seconds", "task_seconds", "setup_seconds"), 0.0)
        self.tasks, self.builds = 0, {}

    def add(self, chunk: Chunk) -> None:
        for key in self.sums:
            self.sums[key] += getattr(chunk, key)
        self.tasks += 1
        self.builds[chunk.worker] = self.builds.get(chunk.worker, 0) + (chunk.setup_seconds > 0)

    def totals(self) -> dict:
        return {**self.sums, "tasks": self.tasks, "setup_builds": dict(self.builds)}


def _cpu_since(client, before: dict) -> dict:
    """CPU seconds of this process and of the workers (summed) since ``before`` (:func:`cpu_seconds`)."""
    after = cpu_seconds(client)
    workers = sum(
        after["workers"][w] - before["workers"][w] for w in after["workers"] if w in before["workers"]
    )
    return {"main_cpu_seconds": after["main"] - before["main"], "worker_cpu_seconds": workers}


def _compute_seconds(client, since: float, until: float) -> dict:
    """From dask's task stream of the tasks run between ``since`` and ``until`` (time.time() [s]):
    ``compute_seconds`` (the workers' time running tasks, not scheduling, transfer or the CSV, summed),
    ``start_idle_seconds`` and ``end_idle_seconds`` (each worker's wait for its first task after
    ``since`` and after its last task before ``until``, summed), ``gap_seconds`` (a worker's wait
    between two of its tasks, summed) and ``workers`` of the cluster."""
    parts = [
        (record["worker"], part["start"], part["stop"])
        for record in client.get_task_stream(start=since)
        for part in record.get("startstops", ())
        if part.get("action") == "compute"
    ]
    spans: dict = {}
    for worker, start, stop in parts:
        spans.setdefault(worker, []).append((start, stop))
    spans = {worker: sorted(s) for worker, s in spans.items()}
    return {
        "compute_seconds": sum(stop - start for _, start, stop in parts),
        "start_idle_seconds": sum(s[0][0] - since for s in spans.values()),
        "end_idle_seconds": sum(until - s[-1][1] for s in spans.values()),
        "gap_seconds": sum(b[0] - a[1] for s in spans.values() for a, b in zip(s, s[1:])),
        "workers": len(client.scheduler_info()["workers"]),
    }


def _kept_cells(grid: Grid, seeds: int, results: Path) -> int:
    cells = {v.cell for v in grid.variants}
    return len(
        {
            (row["cell"], int(row["seed"]))
            for row in read_results(results)
            if row["cell"] in cells and int(row["seed"]) < seeds
        }
    )
