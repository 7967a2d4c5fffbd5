"""Benchmark row of the main job: wall time of ``python -m smcimm reproduce`` split into its phases.

The job runs as a user runs it, in a fresh interpreter (``python -m smcimm reproduce --seeds N --out
TMP --no-build``, warm: the library of the current sources already built), with
:data:`smcimm.phase_times.PHASE_TIMES_VARIABLE` set so that it prints its phase times. The split:

* ``imports``: interpreter start, module imports, argument parsing and exit (``total`` minus the time
  inside the command) plus the imports the command does itself;
* ``simulation``: the seeds loop (simulations and per-seed metrics). Seed 0's figures are drawn by a
  second process meanwhile (:mod:`smcimm.figure_job`): on a machine whose cores are busy with other
  work the loop is slowed by it, and the target below loosens with it;
* ``figures``: the wait for the figures after the seeds loop (the part not hidden behind it);
* ``total``: wall time of the process, measured here; the rest (scenario, library load, summary,
  metrics.json, timeseries.npz, moves) is ``total`` minus the three.

Target: ``total <= 2 x simulation + 1 s``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from smcimm.phase_times import PHASE_TIMES_PREFIX, PHASE_TIMES_VARIABLE

__all__ = ["main_job_seconds", "main_job_target", "format_main_job"]


def main_job_seconds(seeds: int = 20, scenario: str | Path | None = None, precision: str = "double") -> dict:
    """Run ``reproduce`` once in a subprocess; its wall time per phase [s].

    Parameters
    ----------
    seeds : int
        ``--seeds`` of the job (the default job: 20).
    scenario : path, optional
        ``--scenario`` (default: the job's default scenario).
    precision : {"double", "single"}

    Returns
    -------
    dict
        ``imports``, ``simulation``, ``figures``, ``total`` [s].
    """
    env = {**os.environ, PHASE_TIMES_VARIABLE: "1"}
    # the checkout's sources first, as in the parent (the project may run uninstalled)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (*sys.path, env.get("PYTHONPATH", "")) if p)
    with tempfile.TemporaryDirectory(prefix="smcimm-main-job-") as tmp:
        command = [sys.executable, "-m", "smcimm", "reproduce", "--seeds", str(seeds), "--out", str(Path(tmp) / "out"),
                   "--no-build", "--precision", precision]
        if scenario is not None:
            command += ["--scenario", str(scenario)]
        start = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
        total = time.perf_counter() - start
    lines = [line for line in done.stderr.splitlines() if line.startswith(PHASE_TIMES_PREFIX)]
    if done.returncode != 0 or not lines:
        raise RuntimeError(f"{' '.join(command)}: exit status {done.returncode}: {done.stderr.strip()[-500:]}")
    phases = json.loads(lines[-1][len(PHASE_TIMES_PREFIX):])
    return {"imports": total - phases["command"] + phases["imports"], "simulation": phases["simulation"],
            "figures": phases["figures"], "total": total}


def main_job_target(seconds: dict) -> float:
    """The target of the main job's wall time: 2 x its simulation time + 1 s."""
    return 2.0 * seconds["simulation"] + 1.0


def format_main_job(seconds: dict) -> str:
    """One line of the benchmark's table: the split and the target."""
    target = main_job_target(seconds)
    other = seconds["total"] - seconds["imports"] - seconds["simulation"] - seconds["figures"]
    return (f"main job (warm reproduce, wall): total {seconds['total']:.2f} s = imports {seconds['imports']:.2f} + "
            f"simulation {seconds['simulation']:.2f} + figures {seconds['figures']:.2f} + other {other:.2f}; "
            f"target <= 2 x simulation + 1 s = {target:.2f} s: {'met' if seconds['total'] <= target else 'MISSED'}")
