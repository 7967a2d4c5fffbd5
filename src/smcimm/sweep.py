"""Monte Carlo sweeps of scenario variants on dask.distributed, resumable from a CSV results table.

A grid file (``model/sweeps/readings.toml``) names a base scenario and variants, each a set of dotted
keys of that scenario with replacement values. Every (variant, seed) cell runs both controllers on the
compiled backend and yields one row of :func:`smcimm.study_metrics.study_row`. Rows are appended to the
results table as they finish; a cell already in the table (same variant content, same seed) is not
run again, so an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import io
import json
import logging
import math
import signal
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from model.errors import ModelInputError, read_toml
from smcimm import resources
from smcimm.interrupt import Interrupted, deferred_interrupts
from smcimm.provenance import CSV_COLUMNS, sweep_columns

__all__ = ["GridError", "Variant", "Grid", "load_grid", "apply_overrides", "run_cells", "variant_trees", "run_sweep",
           "auto_chunk", "read_results", "DEFAULT_GRID_FILE"]

DEFAULT_GRID_FILE = resources.sweeps_dir() / "readings.toml"
_KEY_COLUMNS = ("cell", "variant", "factor", "seed", "backend", "steps")


class GridError(ModelInputError):
    """The sweep grid file is invalid (one line: file, key, expectation)."""


@dataclass(frozen=True)
class Variant:
    """One scenario variant: ``overrides`` maps dotted scenario keys to values."""

    name: str
    factor: str
    overrides: dict
    cell: str  # content hash: base scenario + overrides (+ generated matrices)


@dataclass(frozen=True)
class Grid:
    """A validated grid file."""

    path: Path
    name: str
    base_path: Path
    base_data: dict
    seeds: int
    variants: tuple[Variant, ...]


def apply_overrides(data: dict, overrides: dict, path: Path, key_prefix: str = "") -> dict:
    """A deep copy of scenario ``data`` with each dotted key of ``overrides`` replaced.

    Raises
    ------
    GridError
        If a dotted key does not exist in the base scenario.
    """
    result = copy.deepcopy(data)
    for dotted, value in overrides.items():
        *parents, leaf = dotted.split(".")
        table = result
        for part in parents:
            table = table.get(part) if isinstance(table, dict) else None
        if not isinstance(table, dict) or leaf not in table:
            raise GridError(path, f"{key_prefix}{dotted}", "a key of the base scenario")
        table[leaf] = copy.deepcopy(value)
    return result


def _cell_hash(base_source: bytes, overrides: dict, matrices_hash: str) -> str:
    digest = hashlib.sha256(base_source + json.dumps(overrides, sort_keys=True).encode() + matrices_hash.encode())
    return digest.hexdigest()[:16]


def _variant(path: Path, index: int, entry: Any, base_source: bytes, matrices_hash: str) -> Variant:
    key = f"variant[{index}]"
    if not isinstance(entry, dict) or set(entry) - {"name", "factor", "set"} or "name" not in entry:
        raise GridError(path, key, "a table with name, factor and set", entry)
    overrides = entry.get("set", {})
    if not isinstance(overrides, dict):
        raise GridError(path, f"{key}.set", "a table of dotted scenario keys", overrides)
    return Variant(str(entry["name"]), str(entry.get("factor", "other")), overrides,
                   _cell_hash(base_source, overrides, matrices_hash))


def load_grid(path: str | Path = DEFAULT_GRID_FILE) -> Grid:
    """Read a grid file and validate every variant's scenario (so nothing runs on bad input).

    Raises
    ------
    GridError, ScenarioError
    """
    from smcimm.matrices import load_matrices
    from smcimm.scenario import parse_scenario

    path = Path(path)
    _, data = read_toml(path, GridError)
    unknown = set(data) - {"name", "base", "seeds", "variant"}
    if unknown or "base" not in data or "variant" not in data:
        raise GridError(path, ", ".join(sorted(unknown)) or "base/variant", "keys name, base, seeds, variant")
    seeds = data.get("seeds", 100)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise GridError(path, "seeds", "a positive integer", seeds)
    base_path = (path.parent / data["base"]).resolve()
    try:
        base_source = base_path.read_bytes()
    except OSError:
        raise GridError(path, "base", "an existing scenario file", str(base_path)) from None
    base_data = tomllib.loads(base_source.decode("utf-8"))
    matrices = load_matrices()
    variants = tuple(_variant(path, i, v, base_source, matrices.source_hash) for i, v in enumerate(data["variant"]))
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        raise GridError(path, "variant.name", "unique variant names", names)
    for i, variant in enumerate(variants):
        parse_scenario(apply_overrides(base_data, variant.overrides, path, f"variant[{i}].set."), base_path,
                       matrices)
    return Grid(path, str(data.get("name", path.stem)), base_path, base_data, seeds, variants)


def _variant_scenario(base_data: dict, base_path: str, variant: Variant):
    from smcimm.scenario import parse_scenario

    return parse_scenario(apply_overrides(base_data, variant.overrides, Path(base_path)), base_path)


#: Per-worker setup of the variants seen so far, keyed by (variant cell, backend, options, tree, build dir):
#: a worker process keeps its parsed scenario, controller setup and loaded library across chunks.
_WORKER_SETUP: dict[tuple, tuple] = {}
_WORKER_SETUP_SIZE = 8


def _worker_setup(base_data: dict, base_path: str, variant: Variant, backend: str, options: dict | None,
                  generated_dir: str | None) -> tuple:
    """(scenario, controller setup, backend instance) of one variant, built once per worker process."""
    from smcimm.simulate import controller_setup, get_backend

    key = (variant.cell, base_path, backend, repr(sorted((options or {}).items())), generated_dir,
           str(resources.build_dir()))
    if key not in _WORKER_SETUP:
        if len(_WORKER_SETUP) >= _WORKER_SETUP_SIZE:
            _WORKER_SETUP.pop(next(iter(_WORKER_SETUP)))
        scenario = _variant_scenario(base_data, base_path, variant)
        _WORKER_SETUP[key] = (scenario, controller_setup(scenario, generated_dir),
                              get_backend(backend, **(options or {})))
    return _WORKER_SETUP[key]


def run_cells(base_data: dict, base_path: str, variant: Variant, seeds: list[int], backend: str,
              options: dict | None = None, generated_dir: str | None = None) -> list[dict]:
    """Run ``seeds`` of one variant (a dask task); returns one row per seed. ``options`` go to the
    backend's factory (e.g. the compiled backend's ``policy``, so ``--no-build`` holds on workers);
    ``generated_dir`` is the variant's generated tree when its modelling error is in the controller
    (:func:`smcimm.variants.generate_variant`, run before the tasks are submitted). The variant's
    scenario, controller setup and backend are kept by the worker for its next chunks."""
    from smcimm.simulate import simulate
    from smcimm.study_metrics import study_row

    scenario, models, runner = _worker_setup(base_data, base_path, variant, backend, options, generated_dir)
    rows = []
    for seed in seeds:
        row = {"cell": variant.cell, "variant": variant.name, "factor": variant.factor, "seed": seed,
               "backend": backend, "steps": scenario.time.steps}
        row.update(study_row(simulate(scenario, seed, runner, models)))
        rows.append(row)
    return rows


def read_results(path: str | Path) -> list[dict]:
    """Rows of a results table (numbers as float; key and provenance columns as written)."""
    path = Path(path)
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    text = {"cell", "variant", "factor", "backend", *CSV_COLUMNS}
    for row in rows:
        for key, value in row.items():
            if key not in text:
                row[key] = float(value)
    return rows


def _append(path: Path, rows: Iterable[dict], columns: dict | None = None) -> None:
    """Append ``rows`` (each with the provenance ``columns``); a table written before a column
    existed is first rewritten, atomically, with that column empty in its old rows."""
    rows = [{**row, **(columns or {})} for row in rows]
    if not rows:
        return
    fields = list(_KEY_COLUMNS) + sorted(k for k in rows[0] if k not in _KEY_COLUMNS and k not in CSV_COLUMNS)
    fields += [k for k in CSV_COLUMNS if k in rows[0]]
    new = not path.exists() or path.stat().st_size == 0
    if not new:
        with path.open(newline="") as handle:
            header = next(csv.reader(handle), [])
        if set(fields) - set(header):
            _rewrite_with_columns(path, header + [f for f in fields if f not in header])
        fields = header + [f for f in fields if f not in header]
    with path.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields, restval="")
        if new:
            writer.writeheader()
        writer.writerows(rows)
        handle.flush()


def _rewrite_with_columns(path: Path, fields: list[str]) -> None:
    from smcimm.outputs import write_file_atomically

    with path.open(newline="") as handle:
        old = list(csv.DictReader(handle))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=fields, restval="")
    writer.writeheader()
    writer.writerows(old)
    write_file_atomically(path, buffer.getvalue())


#: Work of one seed per closed-loop step [s] (both controllers and the row's metrics, this machine
#: kind: ~75 ms at 80,000 steps) and the work a task is sized for: a task's scheduling and transfer
#: (~10 ms) are then ~1 % of it.
SEED_SECONDS_PER_STEP = 1e-6
TASK_SECONDS = 1.0


def auto_chunk(steps: int, seeds: int, workers: int) -> int:
    """Seeds per task: about :data:`TASK_SECONDS` of work, and at least two tasks per worker."""
    by_time = math.ceil(TASK_SECONDS / (max(steps, 1) * SEED_SECONDS_PER_STEP))
    return max(1, min(by_time, math.ceil(seeds / (2 * workers))))


def _todo(grid: Grid, seeds: int, done: set, chunk: int | None, workers: int) -> list[tuple[Variant, list[int]]]:
    tasks = []
    base_steps = grid.base_data.get("time", {}).get("steps", 0)
    for variant in grid.variants:
        missing = [s for s in range(seeds) if (variant.cell, s) not in done]
        size = chunk or auto_chunk(variant.overrides.get("time.steps", base_steps), len(missing), workers)
        tasks += [(variant, missing[i:i + size]) for i in range(0, len(missing), size)]
    return tasks


_WORKER_ENVIRON = {"MALLOC_TRIM_THRESHOLD_": 1 << 28, "MALLOC_MMAP_THRESHOLD_": 1 << 28, "OMP_NUM_THREADS": 1,
                   "MKL_NUM_THREADS": 1, "OPENBLAS_NUM_THREADS": 1}


def _start_forkserver(environ: dict) -> None:
    """Workers forked from a forkserver started here with SIGINT ignored, so that they ignore it too.

    A terminal's Ctrl-C reaches the whole process group; only this process should act on it (it
    closes the cluster, which stops the workers). Python installs no KeyboardInterrupt handler in a
    process started with SIGINT ignored, the forkserver restores that disposition in every child it
    forks, and asyncio (the workers' event loop) then leaves SIGINT alone. SIGINT is ignored here only
    while the forkserver is launched (milliseconds), with the workers' environment (``environ``,
    e.g. the malloc thresholds, read by glibc at start) set. Without effect on SIGINT if the
    forkserver already runs. Sets dask's ``distributed.worker.multiprocessing-method`` to
    ``forkserver`` for the rest of the process.
    """
    import multiprocessing.forkserver
    import os
    import threading

    import dask

    if threading.current_thread() is not threading.main_thread():
        return
    dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"})  # for this process
    from distributed.utils import get_mp_context

    get_mp_context()  # sets the forkserver's preload (distributed and its dependencies)
    # The resource tracker (started with the forkserver) removes the semaphores of a cluster stopped
    # by Ctrl-C while it starts; its warning that it did so is noise on the command's stderr.
    environ = {**environ, "PYTHONWARNINGS": "ignore:resource_tracker:UserWarning"}
    saved = {key: os.environ.get(key) for key in environ}
    os.environ.update({key: str(value) for key, value in environ.items()})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        multiprocessing.forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, previous)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _local_cluster(workers: int):
    """A LocalCluster of single-threaded worker processes.

    With dask's default ``MALLOC_TRIM_THRESHOLD_ = 65536`` (and glibc's dynamic mmap threshold in the
    worker's executor thread) every run-sized array is returned to the kernel when freed and
    page-faulted back in by the next run: ~25 ms of system time per run here, about a quarter of it.
    Larger thresholds keep the memory in the process.
    """
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ": _WORKER_ENVIRON}):
        # Workers' own logs only at CRITICAL: a task's error reaches the parent through its future, and
        # the heartbeat errors of workers outliving a scheduler closed by Ctrl-C are noise.
        return LocalCluster(n_workers=workers, threads_per_worker=1, dashboard_address=":0", processes=True,
                            silence_logs=logging.CRITICAL)


def variant_trees(grid: Grid, names: set[str]) -> dict[str, str]:
    """Generated trees of the variants among ``names`` whose compiled controller differs from
    generated/'s (modelling error in the controller, certified gain): generated here, once, before any
    task runs (``smcimm.variants.generate_variant``)."""
    from smcimm.variants import generate_variant, needs_variant

    trees = {}
    for variant in grid.variants:
        if variant.name in names:
            scenario = _variant_scenario(grid.base_data, str(grid.base_path), variant)
            if needs_variant(scenario):
                trees[variant.name] = str(generate_variant(scenario))
    return trees


def run_sweep(grid: Grid, results: str | Path, seeds: int | None = None, scheduler: str | None = None,
              workers: int = 2, chunk: int | None = None, backend: str = "compiled", progress: bool = True,
              max_tasks: int | None = None, backend_options: dict | None = None,
              command: str = "smcimm.sweep.run_sweep", timing: dict | None = None) -> int:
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
        Seeds per dask task (default :func:`auto_chunk`: about a second of work per task).
    max_tasks : int, optional
        Stop after this many tasks (used by the tests to simulate an interrupted sweep).
    backend_options : dict, optional
        Passed to the backend's factory on every worker (``{"policy": LibraryPolicy(build=False)}``).
    command : str
        The command line, recorded in every row with the other provenance columns.
    timing : dict, optional
        Filled with ``perf_counter`` times ``submitted`` (tasks sent to the workers) and ``finished``
        (last row appended), the tasks' ``compute_seconds`` and the cluster's ``workers``, for the
        benchmark's runs per second.

    Returns
    -------
    int
        Number of rows appended.

    Raises
    ------
    smcimm.interrupt.Interrupted
        On Ctrl-C, after closing the cluster: its message says how many cells the table keeps.
    """
    from tqdm import tqdm

    from smcimm.simulate import get_backend

    results = Path(results)
    seeds = seeds or grid.seeds
    done = {(row["cell"], int(row["seed"])) for row in read_results(results)}
    tasks = _todo(grid, seeds, done, chunk, workers)[:max_tasks]
    if not tasks:
        return 0
    appended, cluster, client, bar = 0, None, None, None
    try:
        runner = get_backend(backend, **(backend_options or {}))  # build (or refuse) once, before the workers start
        trees = variant_trees(grid, {variant.name for variant, _ in tasks})
        if backend == "compiled":
            for tree in trees.values():                               # and the variants' libraries
                runner.library(tree)
        results.parent.mkdir(parents=True, exist_ok=True)
        columns = sweep_columns(grid.base_path, command, (backend_options or {}).get("precision", "double"))
        if scheduler is None:
            _start_forkserver(_WORKER_ENVIRON)
        from dask.distributed import Client, as_completed

        if progress:
            print(f"smcimm: {'connecting to ' + scheduler if scheduler else f'starting {workers} dask worker(s)'}"
                  " ...", file=sys.stderr, flush=True)
        cluster = None if scheduler else _local_cluster(workers)
        client = Client(scheduler or cluster)
        if timing is not None:
            client.get_task_stream(count=1)  # installs the scheduler's record of task start/stop times
            since = time.time()
        futures = [client.submit(run_cells, grid.base_data, str(grid.base_path), variant, seed_list, backend,
                                 backend_options, trees.get(variant.name), pure=False)
                   for variant, seed_list in tasks]
        if timing is not None:
            timing["submitted"] = time.perf_counter()
        bar = tqdm(total=sum(len(s) for _, s in tasks), unit="run", disable=not progress)
        for future in as_completed(futures):
            rows = future.result()
            with deferred_interrupts():  # a row is appended whole or not at all
                _append(results, rows, columns)
            appended += len(rows)
            bar.update(len(rows))
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C while closing changes nothing
        _close_quietly(bar, client, cluster)
        kept = _kept_cells(grid, seeds, results)
        raise Interrupted(f"{kept} of {len(grid.variants) * seeds} cells kept in {results}, rerun to resume") \
            from None
    if timing is not None:
        timing["finished"] = time.perf_counter()
        timing.update(_compute_seconds(client, since))
    if bar is not None:
        bar.close()
    client.close()
    if cluster is not None:
        cluster.close()
    return appended


def _compute_seconds(client, since: float) -> dict:
    """``compute_seconds`` (summed over the tasks run since ``since``, time.time() [s]: time in
    :func:`run_cells`, not in scheduling, transfer or the CSV) and ``workers`` of the cluster."""
    records = client.get_task_stream(start=since)
    compute = sum(part["stop"] - part["start"] for record in records for part in record.get("startstops", ())
                  if part.get("action") == "compute")
    return {"compute_seconds": compute, "workers": len(client.scheduler_info()["workers"])}


def _kept_cells(grid: Grid, seeds: int, results: Path) -> int:
    cells = {v.cell for v in grid.variants}
    return len({(row["cell"], int(row["seed"])) for row in read_results(results)
                if row["cell"] in cells and int(row["seed"]) < seeds})


def _close_quietly(bar, client, cluster) -> None:
    """Close the progress bar, client and cluster after Ctrl-C, with dask's shutdown logging off."""
    import warnings

    if bar is not None:
        bar.close()
    for name in ("distributed", "tornado", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for closable in (client, cluster):
            if closable is not None:
                try:
                    closable.close(timeout=10)
                except Exception:  # noqa: BLE001  (already shutting down: nothing more to report)
                    pass
