"""A run's metrics from the sums the measured C rollout accumulates while it runs.

The compiled backend's ``smcimm_measured_rollout`` (``codegen/emit/templates/rollout_measured.c``) runs a
controller over a whole horizon and accumulates, per step, what :mod:`smcimm.study.metrics`,
:mod:`smcimm.study.sliding_audit` and :mod:`smcimm.study.sweep_metrics` compute from the logged arrays: sums
of squared tracking errors (sequential per state, numpy's order for ``mean(axis=0)``), maxima, the pairwise
sums of the squared input increments and of the normal-mode probability error (numpy's 1-D order), per-mode
counts of the sliding audit (its law quantities in :func:`smcimm.study.sliding_audit.law_quantities`'s order)
and the peaks after fault switches. The functions here turn those sums into the same dicts as the numpy
functions, number for number; the numpy functions stay the reference and recompute any run from its
``timeseries.npz``.

Layouts (doubles; ``r`` plant modes, ``n_s`` switches):

* audit constants (:func:`audit_vector`, 12): C (3), C F~ (3), epsilon, the hold bound, y_0 (3),
  audited (1 or 0); and per step the gain terms (:func:`smcimm.study.sliding_audit.trajectory_gain`, N);
* marks (int64, :class:`RunMarks`): n_s, switch window, [near_first, near_end), the switch steps;
* measures (:data:`HEAD` + 3 r + 4 n_s, written by the rollout): squares (3), max |e| (3), du^2 sum,
  correct-mode steps, correct steps near 3 s, normal-probability error sum, first step in the layer
  (-1: never), the sum of every mu (non-finite if one is); per mode: violations, steps in the layer
  and max |s|/psi after the first entry; the reaching step of each switch (-1: never); the peaks |e|
  (n_s x 3). The steps each fraction is over are counted here from the mode sequence.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from smcimm.io.matrices import state_names
from smcimm.study.metric_records import ControllerMetrics
from smcimm.study.sliding_audit import CONTROLLERS, SlidingAudit, gain_terms, trajectory_gain
from smcimm.study.timeseries import RunMarks, RunMeasures

__all__ = [
    "SWITCH_WINDOW_S",
    "NEAR_3S",
    "AUDIT_OFFSETS",
    "MEASURE_OFFSETS",
    "AUDIT_SIZE",
    "HEAD",
    "PER_MODE",
    "fault_switch_steps",
    "RunMarks",
    "run_marks",
    "audit_vector",
    "measures_size",
    "finite",
    "RunMeasures",
    "measured_rollouts",
    "controller_metrics_of",
    "sliding_audit_of",
    "seed_metrics_of",
    "study_measures_of",
]

#: Window after each fault switch in which the peak tracking error is taken [s].
SWITCH_WINDOW_S = 0.2
#: Window around the 3 s fault switch in which the paper reports misclassification [s].
NEAR_3S = (2.8, 3.3)
#: Offsets of the audit constants and of the measures' head, as the measured rollout's C names them
#: (``SMCIMM_A_<name>`` and ``SMCIMM_M_<name>`` in ``generated/smcimm_rollout.c``; a test compares).
AUDIT_OFFSETS = {"C": 0, "CFT": 3, "EPSILON": 6, "HOLD_LIMIT": 7, "Y0": 8, "AUDITED": 11}
#: ``MODES`` is where the per-mode blocks start; ``PER_MODE`` is not an offset but the length of one.
MEASURE_OFFSETS = {
    "SQUARES": 0,
    "MAX_ABS": 3,
    "DU": 6,
    "CORRECT": 7,
    "NEAR_CORRECT": 8,
    "NORMAL_ERROR": 9,
    "ENTERED": 10,
    "MU_SUM": 11,
    "MODES": 12,
    "PER_MODE": 3,
}
AUDIT_SIZE = AUDIT_OFFSETS["AUDITED"] + 1
#: Measures before the per-mode blocks, and the length of one block.
HEAD, PER_MODE = MEASURE_OFFSETS["MODES"], MEASURE_OFFSETS["PER_MODE"]
_M = MEASURE_OFFSETS
#: The sums a non-finite x, u or mu makes non-finite: squares (3), du^2, normal-probability error, mu.
_SUMS = (_M["SQUARES"], _M["SQUARES"] + 1, _M["SQUARES"] + 2, _M["DU"], _M["NORMAL_ERROR"], _M["MU_SUM"])
_AUDIT_KEYS = ("violation_fraction", "in_layer_fraction", "max_excursion", "reaching_steps")


def fault_switch_steps(mode: np.ndarray) -> np.ndarray:
    """Steps k at which the true mode changes (mode[k] != mode[k-1])."""
    return np.flatnonzero(np.diff(mode) != 0) + 1


def run_marks(mode: np.ndarray, t: np.ndarray) -> RunMarks:
    """:class:`RunMarks` of the true modes ``mode`` (N,) on the times ``t`` (N,) [s], N >= 2."""
    switches = fault_switch_steps(mode)
    sample_time = float(t[1] - t[0])
    near = np.flatnonzero((t >= NEAR_3S[0]) & (t < NEAR_3S[1]))
    return RunMarks(
        switches=switches.astype(np.int64),
        switch_modes=tuple(int(mode[k]) for k in switches),
        window=int(round(SWITCH_WINDOW_S / sample_time)),
        near=(int(near[0]), int(near[-1]) + 1) if near.size else (0, 0),
        steps=len(mode),
        first_mode=int(mode[0]),
    )


def audit_vector(
    tuning: Mapping[str, Any], initial_estimate: np.ndarray, audited: bool, hold_limit: float
) -> np.ndarray:
    """The audit constants of one controller: ``tuning`` as :func:`smcimm.study.sliding_audit.tuning_of`
    returns it, the IMM's initial estimate (the hold's start), whether the law's input is recorded, and the
    run's measurement validity bound ``z_limit`` (the hold's)."""
    C = np.asarray(tuning["sliding_surface"], dtype=float)
    C_Ft = gain_terms(C, tuning["F_tilde_max"], tuning["G_tilde_max"], tuning["u_max"], tuning["v_max"])[0]
    vector, a = np.full(AUDIT_SIZE, np.nan), AUDIT_OFFSETS
    vector[a["C"] : a["C"] + 3] = C
    vector[a["CFT"] : a["CFT"] + 3] = C_Ft
    vector[a["EPSILON"]], vector[a["HOLD_LIMIT"]] = float(tuning["epsilon"]), float(hold_limit)
    vector[a["Y0"] : a["Y0"] + 3] = np.asarray(initial_estimate, dtype=float).reshape(3)
    vector[a["AUDITED"]] = float(audited)
    return vector


def measures_size(n_modes: int, n_switches: int) -> int:
    """Length of a run's measures."""
    return HEAD + PER_MODE * n_modes + 4 * n_switches


def finite(values: np.ndarray) -> bool:
    """Whether the run's x, u and mu were finite (its sums are): else its measures are not used (the
    maxima ignore NaN, numpy's propagate it)."""
    return bool(np.isfinite(values[list(_SUMS)]).all())


def measured_rollouts(
    runner, inputs, models, run, law: Mapping[str, Any], hold_limit: float
) -> tuple[dict, RunMeasures | None] | None:
    """Both rollouts of a run and their measures, from a backend that accumulates them while it runs
    (``runner.measured_rollouts``: the compiled double backend), or None (the caller runs the rollouts).

    Parameters
    ----------
    runner : smcimm.sim.simulate.Backend
    inputs : smcimm.sim.simulate.RolloutInputs
    models : smcimm.sim.run_setup.ControllerSetup
    run : smcimm.sim.run_setup.RunSetup
        What the scenario's runs share: the marks (None for N < 2) and the gain terms along x_d of
        ``models``' law (computed from ``law`` here when the record has none).
    law : dict
        :func:`smcimm.study.sliding_audit.tuning_of` of the run's tuning.
    hold_limit : float
        The run's measurement validity bound as its controller applies it
        (:func:`smcimm.study.sliding_audit.hold_limit_of` of the same tuning record).

    Returns
    -------
    (outputs per controller, measures) or None
        The measures are None for a run with a non-finite x, u or mu (numpy's metrics then, on the logs).
    """
    rollouts, marks = getattr(runner, "measured_rollouts", None), run.marks
    if rollouts is None or marks is None:
        return None
    audited = {"smc": True, "smc_imm": models.controller_input != "estimate"}
    audits = {c: audit_vector(law, inputs.initial_estimate, audited[c], hold_limit) for c in audited}
    gain = run.gain if run.gain is not None else _gain(inputs.desired, law)
    result = rollouts(inputs, models, audits, gain, marks)
    if result is None:
        return None
    values = {c: result[c][1] for c in result}
    measures = (
        RunMeasures(
            steps=inputs.steps,
            n_modes=len(inputs.plant_coefficients),
            marks=marks,
            values=values,
            audited=audited,
        )
        if all(finite(v) for v in values.values())
        else None
    )
    return {c: result[c][0] for c in result}, measures


def _gain(desired: np.ndarray, law: Mapping[str, Any]) -> np.ndarray:
    """:func:`smcimm.study.sliding_audit.trajectory_gain` of the run's x_d under ``law``."""
    return trajectory_gain(
        desired[:-1],
        law["sliding_surface"],
        law["F_tilde_max"],
        law["G_tilde_max"],
        law["u_max"],
        law["v_max"],
        law["gain_offset"],
    )


def controller_metrics_of(measures: RunMeasures, controller: str) -> ControllerMetrics:
    """:func:`smcimm.study.metrics.controller_metrics` of one controller."""
    v, n = measures.values[controller], measures.steps
    return ControllerMetrics(
        rmse={s: math.sqrt(v[_M["SQUARES"] + i] / n) for i, s in enumerate(state_names())},
        max_abs={s: float(v[_M["MAX_ABS"] + i]) for i, s in enumerate(state_names())},
        du_rms=math.sqrt(v[_M["DU"]] / (n - 1)) if n > 1 else 0.0,
    )


def sliding_audit_of(measures: RunMeasures, mode_names: Sequence[str]) -> SlidingAudit:
    """:func:`smcimm.study.sliding_audit.sliding_audit` of the run."""
    out: dict[str, dict] = {key: {} for key in _AUDIT_KEYS}
    r, marks, n = measures.n_modes, measures.marks, measures.steps
    audited_steps = marks.mode_steps(0, n - 1, r)  # C w_k: k = 0..N-2
    for controller in CONTROLLERS:
        if not measures.audited[controller]:
            for key in out:
                out[key][controller] = None
            continue
        v = measures.values[controller]
        entered = int(v[_M["ENTERED"]])
        after = marks.mode_steps(entered, n, r) if entered >= 0 else [0] * r
        blocks = v[HEAD : HEAD + PER_MODE * r].reshape(r, PER_MODE)
        reach = v[HEAD + PER_MODE * r :][: len(marks.switches)]
        for key in out:
            out[key][controller] = {}
        for i, name in enumerate(mode_names):
            violations, in_layer, excursion = blocks[i]
            out["violation_fraction"][controller][name] = (
                float(violations / audited_steps[i]) if audited_steps[i] else None
            )
            out["in_layer_fraction"][controller][name] = float(in_layer / after[i]) if after[i] else None
            out["max_excursion"][controller][name] = float(excursion) if after[i] else None
            out["reaching_steps"][controller][name] = [
                None if steps < 0 else int(steps)
                for steps, mode in zip(reach, marks.switch_modes)
                if mode == i
            ]
        total_after = sum(after)
        out["violation_fraction"][controller]["all"] = float(blocks[:, 0].sum() / (n - 1))
        out["in_layer_fraction"][controller]["all"] = (
            float(blocks[:, 1].sum() / total_after) if total_after else None
        )
        out["max_excursion"][controller]["all"] = float(blocks[:, 2].max()) if total_after else None
    return SlidingAudit(**out)


def seed_metrics_of(measures: RunMeasures) -> tuple[ControllerMetrics, ControllerMetrics]:
    """The per-controller part of :func:`smcimm.study.metrics.seed_metrics` (which adds the seed, the
    improvement ratios and the sliding audit): SMC's and SMC-IMM's (with ``mode_accuracy``)."""
    smc, smc_imm = (controller_metrics_of(measures, name) for name in CONTROLLERS)
    accuracy = float(measures.values["smc_imm"][_M["CORRECT"]] / measures.steps)
    return smc, dataclasses.replace(smc_imm, mode_accuracy=accuracy)


def study_measures_of(measures: RunMeasures, controller: str) -> dict[str, float]:
    """Mean peak |e| per state over the switches' windows (NaN without switches); for SMC-IMM also
    the misclassified fraction near 3 s and the normal-probability error (``smcimm.study.sweep_metrics``)."""
    v, marks, r = measures.values[controller], measures.marks, measures.n_modes
    n_switches = len(marks.switches)
    peaks = v[HEAD + PER_MODE * r + n_switches :].reshape(n_switches, 3)
    row = {
        f"switch_peak_{s}": float(np.mean(list(peaks[:, i]))) if n_switches else float("nan")
        for i, s in enumerate(state_names())
    }
    if controller == "smc_imm":
        first, end = marks.near
        row["misclassified_near_3s"] = (
            float(1.0 - v[_M["NEAR_CORRECT"]] / (end - first)) if end > first else float("nan")
        )
        row["normal_probability_mae"] = float(v[_M["NORMAL_ERROR"]] / measures.steps)
    return row
