"""Will a run fit in memory? Estimated from N, the modes, the backend and how many runs are held.

The bytes per closed-loop step were measured with ``tracemalloc`` (peak of one
:func:`smcimm.sim.simulate.simulate` call of both controllers, 3 modes): 241 B on the compiled backend
(inputs, both rollouts' outputs and the timeseries' copies), 1,090 B on the numpy reference (Python
lists per step), and 185 B kept afterwards (the timeseries ``reproduce`` holds for its figures). The
constants below round those up; each further mode adds one ``mu`` column to the outputs and its copy.
"""

from __future__ import annotations

import os

__all__ = [
    "PEAK_BYTES_PER_STEP",
    "KEPT_BYTES_PER_STEP",
    "available_memory",
    "run_bytes",
    "memory_problem",
    "format_bytes",
]

#: Peak bytes per step of one run (both controllers), by backend, with 3 modes.
PEAK_BYTES_PER_STEP = {"compiled": 260, "reference": 1100}
#: Bytes per step of a finished run's timeseries (3 modes).
KEPT_BYTES_PER_STEP = 190
_PER_EXTRA_MODE = 16  # [B/step] a mu column and its copy


def available_memory() -> int | None:
    """MemAvailable of /proc/meminfo [B], else free physical pages (``os.sysconf``), else None."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def run_bytes(steps: int, n_modes: int = 3, backend: str = "compiled", runs: int = 1, kept: int = 0) -> int:
    """Estimated peak bytes of ``runs`` concurrent runs of ``steps`` steps plus ``kept`` finished
    timeseries."""
    extra = _PER_EXTRA_MODE * max(0, n_modes - 3)
    peak = PEAK_BYTES_PER_STEP.get(backend, max(PEAK_BYTES_PER_STEP.values())) + extra
    return int(steps) * (runs * peak + kept * (KEPT_BYTES_PER_STEP + extra))


def format_bytes(count: float) -> str:
    """``count`` bytes in binary units, three significant digits (``74.5 GiB``)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if count < 1024 or unit == "PiB":
            return f"{count:.3g} {unit}" if unit != "B" else f"{int(count)} B"
        count /= 1024
    raise AssertionError("unreachable")


def memory_problem(steps: int, needed: int, what: str = "") -> str | None:
    """What a message should say when ``needed`` bytes exceed the available memory, else None.

    Parameters
    ----------
    steps : int
        The horizon, quoted in the message.
    needed : int
        :func:`run_bytes` of the command.
    what : str
        How the estimate was formed, e.g. ``"2 workers x 1 run"``, quoted in the message.

    Returns
    -------
    str or None
        ``"a horizon whose arrays fit in memory: N steps need about X (what); Y available"``.
    """
    available = available_memory()
    if available is None or needed <= available:
        return None
    detail = f" ({what})" if what else ""
    return (
        f"a horizon whose arrays fit in memory: {steps} steps need about {format_bytes(needed)}{detail}; "
        f"{format_bytes(available)} available"
    )
