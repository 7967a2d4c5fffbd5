"""Benchmark row of the main job: wall time of ``python -m smcimm reproduce`` split into its phases.

The job runs as a user runs it, in a fresh interpreter (``python -m smcimm reproduce --seeds N --out
TMP --no-build``, warm: the library of the current sources already built), with
:data:`smcimm.bench.phase_times.PHASE_TIMES_VARIABLE` set so that it prints its phase times; twice: once
with the figures drawn after the seeds loop (:data:`smcimm.figures.background.INLINE_VARIABLE`), which times
each phase alone, and once as the user runs it, seed 0's figures drawn by a second process while the
other seeds run, which gives the total. The split:

* ``imports``: interpreter start, module imports, argument parsing and exit (the process's wall time
  minus the time inside the command, which imports nothing itself);
* ``simulation``: the seeds loop alone (simulations and per-seed metrics);
* ``figures``: drawing and saving the PNGs alone;
* ``total``: wall time of the job as the user runs it (figures overlapped), measured here.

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

from smcimm.bench.phase_times import PHASE_TIMES_PREFIX, PHASE_TIMES_VARIABLE
from smcimm.figures.background import INLINE_VARIABLE

__all__ = ["main_job_seconds", "main_job_target", "format_main_job"]


def main_job_seconds(seeds: int = 20, scenario: str | Path | None = None, precision: str = "double") -> dict:
    """Run ``reproduce`` in subprocesses (figures inline, then overlapped); its wall time per phase [s].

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
    inline, total = (_timed_job(seeds, scenario, precision, inline=flag) for flag in (True, False))
    return {
        "imports": inline["process"] - inline["command"],
        "simulation": inline["simulation"],
        "figures": inline["figures"],
        "total": total["process"],
    }


def _timed_job(seeds: int, scenario, precision: str, inline: bool) -> dict:
    """One ``reproduce`` run: its phase times and ``process``, its wall time measured here [s]."""
    env = {**os.environ, PHASE_TIMES_VARIABLE: "1"}
    env.pop(INLINE_VARIABLE, None)
    if inline:
        env[INLINE_VARIABLE] = "1"
    # the checkout's sources first, as in the parent (the project may run uninstalled)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (*sys.path, env.get("PYTHONPATH", "")) if p)
    with tempfile.TemporaryDirectory(prefix="smcimm-main-job-") as tmp:
        command = [
            sys.executable,
            "-m",
            "smcimm",
            "reproduce",
            "--seeds",
            str(seeds),
            "--out",
            str(Path(tmp) / "out"),
            "--no-build",
            "--precision",
            precision,
        ]
        if scenario is not None:
            command += ["--scenario", str(scenario)]
        start = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, env=env, check=False)
        process = time.perf_counter() - start
    lines = [line for line in done.stderr.splitlines() if line.startswith(PHASE_TIMES_PREFIX)]
    if done.returncode != 0 or not lines:
        raise RuntimeError(
            f"{' '.join(command)}: exit status {done.returncode}: {done.stderr.strip()[-500:]}"
        )
    return {**json.loads(lines[-1][len(PHASE_TIMES_PREFIX) :]), "process": process}


def main_job_target(seconds: dict) -> float:
    """The target of the main job's wall time: 2 x its simulation time + 1 s."""
    return 2.0 * seconds["simulation"] + 1.0


def format_main_job(seconds: dict) -> str:
    """One line of the benchmark's table: the split and the target."""
    target = main_job_target(seconds)
    return (
        f"main job (warm reproduce, wall): total {seconds['total']:.2f} s with the figures drawn beside the "
        f"seeds; alone: imports {seconds['imports']:.2f}, simulation {seconds['simulation']:.2f}, figures "
        f"{seconds['figures']:.2f}; "
        f"target <= 2 x simulation + 1 s = {target:.2f} s: "
        f"{'met' if seconds['total'] <= target else 'MISSED'}"
    )
