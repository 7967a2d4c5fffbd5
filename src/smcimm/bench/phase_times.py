"""Wall time of the phases of ``reproduce`` (simulation, figures), for the benchmark.

With the environment variable :data:`PHASE_TIMES_VARIABLE` set (to anything but empty), ``reproduce``
prints one line to stderr, ``phase times [s]: {...}`` (JSON), that
:func:`smcimm.bench.main_job.main_job_seconds` reads. Without it nothing is printed.
"""

from __future__ import annotations

import json
import os
import sys
import time
from contextlib import contextmanager

__all__ = ["PHASE_TIMES_VARIABLE", "PHASE_TIMES_PREFIX", "PhaseTimes"]

PHASE_TIMES_VARIABLE = "SMCIMM_PHASE_TIMES"
PHASE_TIMES_PREFIX = "phase times [s]: "


class PhaseTimes:
    """Accumulated wall time per named phase [s]; ``command`` the time since creation, at the report."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._start = time.perf_counter()

    @contextmanager
    def phase(self, name: str):
        """Add the wall time of the ``with`` block to phase ``name``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start

    def report(self) -> None:
        """Print the phases to stderr if :data:`PHASE_TIMES_VARIABLE` is set."""
        if os.environ.get(PHASE_TIMES_VARIABLE):
            seconds = {**self.seconds, "command": time.perf_counter() - self._start}
            print(PHASE_TIMES_PREFIX + json.dumps(seconds), file=sys.stderr, flush=True)
