"""The sweep's dask cluster: a LocalCluster of single-threaded worker processes that ignore Ctrl-C, or
an existing scheduler; its shutdown after Ctrl-C; the CPU time its processes spend.
"""

from __future__ import annotations

import logging
import multiprocessing.forkserver
import os
import signal
import sys
import threading
import time
import warnings

__all__ = [
    "WORKER_ENVIRON",
    "CLUSTER_CONFIG",
    "WORKER_PRELOAD",
    "start_forkserver",
    "local_cluster",
    "close_quietly",
    "cpu_seconds",
]

#: Environment of the LocalCluster's worker processes (read by glibc and the BLAS at start).
WORKER_ENVIRON = {
    "MALLOC_TRIM_THRESHOLD_": 1 << 28,
    "MALLOC_MMAP_THRESHOLD_": 1 << 28,
    "OMP_NUM_THREADS": 1,
    "MKL_NUM_THREADS": 1,
    "OPENBLAS_NUM_THREADS": 1,
}
#: dask settings of the LocalCluster (its scheduler, nannies and workers). dask's defaults are made for
#: the dashboard: a sampling profiler in every worker (every 10 ms), the event loops' tick (20 ms),
#: the memory monitor (100 ms) and the system monitor (500 ms). Idle, those cost here 7 % of a core in
#: the main process and 5 % in each worker; with these settings about 1 % and 0.4 %. Nothing the
#: sweep needs is lost: a worker beyond its memory limit is still stopped, within a second.
CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
}
#: Modules the forkserver imports before forking the workers, beside dask's own: a worker's first task
#: then finds the simulation imported, and the imports run once, while this process starts the
#: scheduler, instead of in every worker once the cluster is up.
WORKER_PRELOAD = (
    "smcimm.sweep.runner",
    "smcimm.sim.simulate",
    "smcimm.study.sweep_metrics",
    "smcimm.sim.compiled",
)


def start_forkserver(environ: dict, preload: tuple[str, ...] = ()) -> None:
    """Workers forked from a forkserver started here with SIGINT ignored, so that they ignore it too.

    A terminal's Ctrl-C reaches the whole process group; only this process should act on it (it
    closes the cluster, which stops the workers). Python installs no KeyboardInterrupt handler in a
    process started with SIGINT ignored, the forkserver restores that disposition in every child it
    forks, and asyncio (the workers' event loop) then leaves SIGINT alone. SIGINT is ignored here only
    while the forkserver is launched (milliseconds), with the workers' environment (``environ``,
    e.g. the malloc thresholds, read by glibc at start) set. Without effect on SIGINT if the
    forkserver already runs. Sets dask's ``distributed.worker.multiprocessing-method`` to
    ``forkserver`` for the rest of the process. The forkserver imports dask's packages and ``preload``.
    """
    # dask: loaded only when a sweep starts its cluster (seconds), not by the CLI's other commands
    import dask

    if threading.current_thread() is not threading.main_thread():
        return
    dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"})  # for this process
    # dask: with the cluster
    from distributed.utils import get_mp_context

    get_mp_context()  # sets the forkserver's preload (distributed and its dependencies) ...
    if preload:  # ... to which ours are added (the same list, those packages now imported)
        # dask: with the cluster
        from distributed.versions import optional_packages, required_packages

        dask_packages = [p for p in (*required_packages, *optional_packages) if p in sys.modules]
        multiprocessing.get_context("forkserver").set_forkserver_preload(
            ["distributed", *dask_packages, *preload]
        )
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


def local_cluster(workers: int):
    """A LocalCluster of single-threaded worker processes.

    With dask's default ``MALLOC_TRIM_THRESHOLD_ = 65536`` (and glibc's dynamic mmap threshold in the
    worker's executor thread) every run-sized array is returned to the kernel when freed and
    page-faulted back in by the next run: ~25 ms of system time per run here, about a quarter of it.
    Larger thresholds keep the memory in the process.
    """
    # dask: loaded only when a sweep starts its cluster
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set({"distributed.nanny.pre-spawn-environ": WORKER_ENVIRON, **CLUSTER_CONFIG}):
        # Workers' own logs only at CRITICAL: a task's error reaches the parent through its future, and
        # the heartbeat errors of workers outliving a scheduler closed by Ctrl-C are noise.
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            dashboard_address=":0",
            processes=True,
            silence_logs=logging.CRITICAL,
        )


def cpu_seconds(client) -> dict:
    """CPU time [s] used so far by this process (``main``: with a LocalCluster, also its scheduler and
    nannies) and by each worker process (``workers``: address -> seconds, all threads)."""
    return {"main": time.process_time(), "workers": client.run(time.process_time)}


def close_quietly(bar, client, cluster) -> None:
    """Close the progress bar, client and cluster after Ctrl-C, with dask's shutdown logging off."""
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
