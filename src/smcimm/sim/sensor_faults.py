"""Sensor faults in the loop: how a scenario's :class:`~smcimm.sim.scenario_types.SensorFault` entries
change the measurement z_k = x_k + v_k that both controllers see, the same way in every backend.

A fault acts after the noise, on the noise term, so that every backend forms z_k exactly as it does
without faults (one addition x_k + v'_k of the same doubles, in Python or in C):

- dropout, spike, bias and drift add an error e_k to the measurement noise before the run:
  v'_k = v_k + e_k (:func:`faulted_noise`); a dropout's e_k is NaN (or inf), so z_k is NaN (inf) and the
  laws hold their last valid reading while the IMM skips the update, as the firmware does;
- a stuck channel depends on the closed loop (its value is the last reading before the fault), so the
  rollouts apply it step by step (:class:`StuckWindow`): at each stuck step, v'_{k,i} = c - x_{k,i},
  which makes z_{k,i} = x_{k,i} + (c - x_{k,i}): c to within one rounding of that sum (exactly c when
  c / 2 <= x_{k,i} <= 2 c, by Sterbenz's lemma; at most half an ulp of max(|x_{k,i}|, |c|) away
  otherwise).

:func:`fault_windows` gives the steps of each fault to the metrics (``smcimm.study.metrics``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from smcimm.sim.scenario import Scenario, SensorFault, fault_step
from smcimm.study.metric_records import SensorFaultWindow

__all__ = [
    "AFTER_FAULT_S",
    "StuckWindow",
    "faulted_noise",
    "stuck_windows",
    "stuck_noise",
    "fault_windows",
    "fault_free",
]

#: Length of the interval after a sensor fault whose tracking error ``metrics.json`` reports [s]: long
#: against the closed loop's recovery from a measurement step, short enough to end before the paper
#: schedule's friction fault at 1.5 s for a fault ending by 1.0 s.
AFTER_FAULT_S = 0.5


@dataclass(frozen=True)
class StuckWindow:
    """Channel ``channel`` reads ``value`` on steps [first, end); ``value`` None: the reading of step
    first - 1 (its z, the channel's other faults included)."""

    channel: int
    first: int
    end: int
    value: float | None


def _steps(fault: SensorFault, scenario: Scenario) -> tuple[int, int]:
    """[first, end) steps of a fault, end clipped to the horizon."""
    time = scenario.time
    return fault_step(fault.start, time.sample_time), min(fault_step(fault.end, time.sample_time), time.steps)


def faulted_noise(scenario: Scenario, measurement_noise: np.ndarray) -> np.ndarray:
    """v'_k = v_k + e_k of the scenario's dropout, spike, bias and drift faults, in place.

    Parameters
    ----------
    scenario : Scenario
    measurement_noise : ndarray, shape (N, 3)
        v_k, written in place (only on the faults' steps).

    Returns
    -------
    ndarray, shape (N, 3)
        ``measurement_noise``. Drift: e_k = rate (t_k - start) with t_k = k T; spike: ``amplitude`` at
        the first step at or after each spike time.
    """
    sample_time = scenario.time.sample_time
    for fault in scenario.sensor_faults:
        first, end = _steps(fault, scenario)
        column = measurement_noise[first:end, fault.channel_index]
        if fault.kind == "dropout":
            column += fault.value
        elif fault.kind == "bias":
            column += fault.offset
        elif fault.kind == "drift":
            column += fault.rate * (np.arange(first, end) * sample_time - fault.start)
        elif fault.kind == "spike":
            steps = sorted({fault_step(t, sample_time) for t in fault.spike_times})
            measurement_noise[[k for k in steps if k < end], fault.channel_index] += fault.amplitude
    return measurement_noise


def stuck_windows(scenario: Scenario) -> tuple[StuckWindow, ...]:
    """The scenario's stuck faults as step windows, in order of their first step."""
    windows = [
        StuckWindow(fault.channel_index, *_steps(fault, scenario), fault.value)
        for fault in scenario.sensor_faults
        if fault.kind == "stuck"
    ]
    return tuple(sorted(windows, key=lambda window: window.first))


def stuck_noise(windows: tuple[StuckWindow, ...], k: int, x, noise_row, last_z, held: dict) -> None:
    """Step k's stuck channels: ``noise_row[i] = c - x[i]`` for each window holding k (in place).

    Parameters
    ----------
    windows : tuple of StuckWindow
    k : int
    x : sequence of 3 float
        x_k.
    noise_row : list of 3 float
        v'_k, written in place.
    last_z : sequence of 3 float
        z_{k-1} (read at a window's first step when its value is the last reading).
    held : dict
        The values c of the windows under way (window -> c), kept by the caller across steps.
    """
    for window in windows:
        if window.first <= k < window.end:
            if window.first == k:
                held[window] = float(last_z[window.channel]) if window.value is None else window.value
            noise_row[window.channel] = held[window] - float(x[window.channel])


def fault_windows(scenario: Scenario) -> tuple[SensorFaultWindow, ...]:
    """Each sensor fault's steps and those of the :data:`AFTER_FAULT_S` after it (clipped to the
    horizon), for the metrics."""
    time, windows = scenario.time, []
    margin = fault_step(AFTER_FAULT_S, time.sample_time)
    for fault in scenario.sensor_faults:
        first, end = _steps(fault, scenario)
        windows.append(
            SensorFaultWindow(
                fault.label,
                fault.channel,
                fault.kind,
                fault.start,
                fault.end,
                first,
                end,
                min(end + margin, time.steps),
            )
        )
    return tuple(windows)


def fault_free(scenario: Scenario) -> Scenario:
    """The scenario without its sensor faults: the reference run of the metrics' ``fault_free`` entries
    (the same noise, plant, controllers and seeds)."""
    return dataclasses.replace(scenario, sensor_faults=())
