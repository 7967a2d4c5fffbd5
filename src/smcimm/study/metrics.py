"""Tracking metrics of the closed-loop runs and their aggregation over seeds (``metrics.json``).

Per seed and controller, on the TRUE state (not the measurement): the tracking error
``e_k = x_{d,k} - x_k`` (the error of (2.3)), its RMS and maximum magnitude per state, the RMS of the
input increments ``u_k - u_{k-1}`` (a smoothness measure, the paper's "smoother controller motion"),
and for SMC-IMM the fraction of steps whose most probable mode is the true one. Over seeds: means,
and the improvement ratio SMC rmse / SMC-IMM rmse (the paper's "nearly 4 times") with a 95%
t-interval over the per-seed ratios. A scenario with sensor faults adds, per fault, what each controller
did through it (:func:`sensor_fault_metrics`): held measurements, the tracking error before, during and
after it, and how often the IMM took it for a plant fault.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from smcimm.io.matrices import state_names
from smcimm.study.metric_records import (
    ControllerMetrics,
    ImprovementInterval,
    RunMetrics,
    SeedMetrics,
    SensorFaultControllerMetrics,
    SensorFaultMetrics,
    SensorFaultWindow,
)
from smcimm.study.metrics_in_c import seed_metrics_of, sliding_audit_of
from smcimm.study.sliding_audit import CONTROLLERS, SlidingAudit, aggregate_sliding, sliding_audit

if TYPE_CHECKING:
    from smcimm.study.timeseries import Timeseries

__all__ = [
    "student_t_quantile",
    "CONTROLLERS",
    "ControllerMetrics",
    "SeedMetrics",
    "ImprovementInterval",
    "RunMetrics",
    "controller_metrics",
    "sensor_fault_metrics",
    "seed_metrics",
    "improvement_interval",
    "aggregate_metrics",
    "dump_metrics",
]


def _per_state(values: np.ndarray) -> dict[str, float]:
    return {name: float(value) for name, value in zip(state_names(), values)}


def controller_metrics(xd: np.ndarray, x: np.ndarray, u: np.ndarray) -> ControllerMetrics:
    """RMSE, max |e| per state and du_rms of one controller run.

    Parameters
    ----------
    xd, x : ndarray, shape (N, 3)
        Desired and true state [m, m/s, m/s^2].
    u : ndarray, shape (N,)
        Applied input [rad/s].

    Returns
    -------
    ControllerMetrics
        Without ``mode_accuracy``.
    """
    # One temporary, overwritten in place: |e| (max per column, a strided 1-D pass each), then e^2 (= |e|^2
    # exactly), summed over axis 0 as ``np.mean(error**2, axis=0)`` sums it.
    error = np.subtract(xd, x)
    np.abs(error, out=error)
    max_abs = [error[:, i].max() for i in range(error.shape[1])] if len(error) else np.max(error, axis=0)
    np.square(error, out=error)
    increments = np.diff(u)
    np.square(increments, out=increments)
    return ControllerMetrics(
        rmse=_per_state(np.sqrt(np.mean(error, axis=0))),
        max_abs=_per_state(max_abs),
        du_rms=float(np.sqrt(np.mean(increments))) if increments.size else 0.0,
    )


def _rmse(xd: np.ndarray, x: np.ndarray) -> dict[str, float] | None:
    """RMS of x_d - x per state over the rows given (None for none)."""
    return _per_state(np.sqrt(np.mean(np.square(xd - x), axis=0))) if len(x) else None


def _plant_fault_taken(estimated: np.ndarray, mode: np.ndarray) -> float | None:
    """Of the steps whose true mode is the first (nominal), the fraction estimated as another mode."""
    nominal = mode == 0
    return float(np.mean(estimated[nominal] != 0)) if nominal.any() else None


def _fault_controller(
    timeseries: Timeseries, controller: str, window: SensorFaultWindow
) -> SensorFaultControllerMetrics:
    log = timeseries.log(controller)
    during, after = slice(window.first, window.stop), slice(window.stop, window.after_stop)
    xd, limit = timeseries.xd, float(timeseries.tuning_z_limit)
    with np.errstate(invalid="ignore"):  # NaN readings compare false: invalid, as the controllers test them
        valid = np.all(np.abs(log.z[during]) <= limit, axis=1)
    metrics = {
        "held_steps": float(np.count_nonzero(~valid)),
        "rmse_during": _rmse(xd[during], log.x[during]),
        "rmse_after": _rmse(xd[after], log.x[after]),
        "max_abs_during": _per_state(np.max(np.abs(xd[during] - log.x[during]), axis=0)),
    }
    if controller == "smc_imm":
        mode = timeseries.mode
        estimated = np.argmax(timeseries.smc_imm_mu[window.first : window.after_stop], axis=1)
        inside, behind = estimated[: window.stop - window.first], estimated[window.stop - window.first :]
        metrics.update(
            imm_skipped_steps=float(np.count_nonzero(timeseries.smc_imm_skipped[during])),
            mode_accuracy_during=float(np.mean(inside == mode[during])),
            plant_fault_taken_during=_plant_fault_taken(inside, mode[during]),
            plant_fault_taken_after=_plant_fault_taken(behind, mode[after]),
        )
    return SensorFaultControllerMetrics(**metrics)


def sensor_fault_metrics(
    timeseries: Timeseries, windows: Sequence[SensorFaultWindow], fault_free: Timeseries | None = None
) -> tuple[SensorFaultMetrics, ...]:
    """What both controllers of one run did through each sensor fault.

    Parameters
    ----------
    timeseries : Timeseries
        The run (its logged x, z, mu and skipped flags; the IMM's most probable mode is argmax mu).
    windows : sequence of SensorFaultWindow
        ``smcimm.sim.sensor_faults.fault_windows`` (scenario).
    fault_free : Timeseries, optional
        The same seed run without the sensor faults: each controller's numbers over the same steps
        become its ``fault_free`` entry.

    Returns
    -------
    tuple of SensorFaultMetrics
        One per window, in order.
    """

    def controller(name: str, window: SensorFaultWindow) -> SensorFaultControllerMetrics:
        metrics = _fault_controller(timeseries, name, window)
        if fault_free is None:
            return metrics
        return dataclasses.replace(metrics, fault_free=_fault_controller(fault_free, name, window))

    return tuple(
        SensorFaultMetrics(
            fault=window.fault,
            channel=window.channel,
            kind=window.kind,
            start=window.start,
            end=window.end,
            steps=window.stop - window.first,
            steps_after=window.after_stop - window.stop,
            smc=controller("smc", window),
            smc_imm=controller("smc_imm", window),
        )
        for window in windows
    )


def seed_metrics(
    timeseries: Timeseries,
    seed: int,
    mode_names: Sequence[str] | None = None,
    sensor_faults: Sequence[SensorFaultWindow] = (),
    fault_free: Timeseries | None = None,
) -> SeedMetrics:
    """Metrics of one seed's :func:`smcimm.sim.simulate.simulate` output.

    With ``mode_names`` (the matrices' modes) and the recorded tuning, also ``"sliding"``: the audit of
    the sliding condition, :func:`smcimm.study.sliding_audit.sliding_audit`. A timeseries that carries its
    run's ``measures`` (:class:`smcimm.study.timeseries.Timeseries` of the compiled backend) gives the same
    numbers from them (:func:`smcimm.study.metrics_in_c.seed_metrics_of`,
    :func:`smcimm.study.metrics_in_c.sliding_audit_of`), without passes over the arrays.

    Returns
    -------
    SeedMetrics
    """
    audit = mode_names is not None
    measures = timeseries.measures
    if measures is not None:
        smc, smc_imm = seed_metrics_of(measures)
    else:
        logs = [timeseries.log(name) for name in CONTROLLERS]
        smc, smc_imm = (controller_metrics(timeseries.xd, log.x, log.u) for log in logs)
        estimated_mode = np.argmax(timeseries.smc_imm_mu, axis=1)
        accuracy = float(np.mean(estimated_mode == timeseries.mode))
        smc_imm = dataclasses.replace(smc_imm, mode_accuracy=accuracy)
    sliding = None
    if audit and measures is not None:
        sliding = sliding_audit_of(measures, tuple(mode_names))
    elif audit:
        sliding = sliding_audit(timeseries, tuple(mode_names))
    return SeedMetrics(
        seed=int(seed),
        smc=smc,
        smc_imm=smc_imm,
        improvement={state: _ratio(smc.rmse[state], smc_imm.rmse[state]) for state in state_names()},
        sliding=sliding,
        sensor_faults=sensor_fault_metrics(timeseries, sensor_faults, fault_free) if sensor_faults else None,
    )


def _ratio(numerator: float, denominator: float) -> float:
    return numerator / denominator if denominator != 0.0 else math.inf


def _t_two_sided(t: float, df: int) -> float:
    """P(|T| <= t) of Student's t with integer ``df`` (Abramowitz and Stegun 26.7.3: finite sums in
    theta = atan(t / sqrt(df)), every term positive)."""
    theta = math.atan(t / math.sqrt(df))
    c2, s = math.cos(theta) ** 2, math.sin(theta)
    if df % 2:
        term = math.cos(theta)
        total = term if df > 1 else 0.0
        for k in range(3, df - 1, 2):
            term *= c2 * (k - 1) / k
            total += term
        return 2.0 / math.pi * (theta + s * total)
    term = total = 1.0
    for k in range(2, df - 1, 2):
        term *= c2 * (k - 1) / k
        total += term
    return s * total


def student_t_quantile(p: float, df: int) -> float:
    """Quantile ``t_{p, df}`` of Student's t distribution (closed-form CDF, Newton to full precision).

    The same number as ``scipy.stats.t.ppf(p, df)`` to about ``df`` x eps relative (tested), without
    importing scipy.stats, which would be most of ``reproduce``'s import time.

    Parameters
    ----------
    p : float
        Probability in (0.5, 1).
    df : int
        Degrees of freedom, >= 1.
    """
    if not 0.5 < p < 1.0 or int(df) != df or df < 1:
        raise ValueError(
            f"student_t_quantile: expected 0.5 < p < 1 and an integer df >= 1, got {p!r}, {df!r}"
        )
    df = int(df)
    target = 2.0 * p - 1.0
    log_norm = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    t = 2.0
    for _ in range(200):
        density = math.exp(log_norm - (df + 1) / 2 * math.log1p(t * t / df))
        step = (_t_two_sided(t, df) - target) / (2.0 * density)
        # The CDF is concave for t > 0: after the first step the iterates rise monotonically to the root;
        # halving at most keeps t > 0.
        t = max(t - step, 0.5 * t)
        if abs(step) <= 4.0 * sys.float_info.epsilon * t:
            break
    return t


def improvement_interval(ratios: Sequence[float]) -> ImprovementInterval:
    """Mean of the per-seed improvement ratios and its 95% confidence interval.

    Parameters
    ----------
    ratios : sequence of float
        SMC rmse / SMC-IMM rmse, one per seed.

    Returns
    -------
    ImprovementInterval
        Student-t interval ``mean +- t_{0.975, n-1} s/sqrt(n)``
        for n >= 2; for n = 1 the degenerate ``[ratio, ratio]`` (``ci_method`` says so).
    """
    values = np.asarray(ratios, dtype=float)
    mean = float(np.mean(values))
    if values.size < 2:
        return ImprovementInterval(mean, (mean, mean), "single seed: no interval, ci95 = [ratio, ratio]")
    half_width = (
        student_t_quantile(0.975, values.size - 1) * float(np.std(values, ddof=1)) / math.sqrt(values.size)
    )
    return ImprovementInterval(
        mean,
        (mean - half_width, mean + half_width),
        f"Student t interval over {values.size} per-seed ratios (df = {values.size - 1})",
    )


def _mean_of(per_seed: Sequence[SeedMetrics], controller: str) -> ControllerMetrics:
    runs = [getattr(s, controller) for s in per_seed]

    def mean(values) -> float:
        return float(np.mean(list(values)))

    def per_state(key: str) -> dict[str, float]:
        return {state: mean(getattr(r, key)[state] for r in runs) for state in getattr(runs[0], key)}

    return ControllerMetrics(
        rmse=per_state("rmse"),
        max_abs=per_state("max_abs"),
        du_rms=mean(r.du_rms for r in runs),
        mode_accuracy=mean(r.mode_accuracy for r in runs) if runs[0].mode_accuracy is not None else None,
    )


def _mean_value(values: list) -> Any:
    """The mean over seeds of one field: per state for a mapping, field by field for a record, None if
    any seed's is None."""
    if any(value is None for value in values):
        return None
    if isinstance(values[0], SensorFaultControllerMetrics):
        fields = dataclasses.fields(values[0])
        return SensorFaultControllerMetrics(
            **{f.name: _mean_value([getattr(value, f.name) for value in values]) for f in fields}
        )
    if isinstance(values[0], Mapping):
        return {key: float(np.mean([value[key] for value in values])) for key in values[0]}
    return float(np.mean(values))


def _sensor_faults_over_seeds(per_seed: Sequence[SeedMetrics]) -> tuple[SensorFaultMetrics, ...] | None:
    """Per sensor fault, every controller field's mean over seeds (None when the seeds have none)."""
    if per_seed[0].sensor_faults is None:
        return None
    return tuple(
        dataclasses.replace(
            fault,
            **{c: _mean_value([getattr(seed.sensor_faults[i], c) for seed in per_seed]) for c in CONTROLLERS},
        )
        for i, fault in enumerate(per_seed[0].sensor_faults)
    )


def aggregate_metrics(
    per_seed: Sequence[SeedMetrics], scenario_name: str, steps: int, backend: str
) -> RunMetrics:
    """The ``metrics.json`` document.

    Parameters
    ----------
    per_seed : sequence of SeedMetrics
        :func:`seed_metrics` of each seed (at least one).
    scenario_name : str
    steps : int
        N of the runs.
    backend : str

    Returns
    -------
    RunMetrics
        Without ``provenance``.
    """
    if not per_seed:
        raise ValueError("aggregate_metrics needs at least one seed")
    return RunMetrics(
        scenario=scenario_name,
        steps=int(steps),
        seeds=len(per_seed),
        backend=backend,
        controllers={name: _mean_of(per_seed, name) for name in CONTROLLERS},
        improvement={
            state: improvement_interval([s.improvement[state] for s in per_seed]) for state in state_names()
        },
        per_seed=tuple(per_seed),
        sliding=_sliding_over_seeds(per_seed),
        sensor_faults=_sensor_faults_over_seeds(per_seed),
    )


def _sliding_over_seeds(per_seed: Sequence[SeedMetrics]) -> SlidingAudit | None:
    """The aggregate audit when every seed carries its audit, else None."""
    if not all(s.sliding is not None for s in per_seed):
        return None

    return aggregate_sliding([s.sliding for s in per_seed])


def _json_safe(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(item) for item in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dump_metrics(metrics: RunMetrics, path: str | Path) -> None:
    """Write ``metrics`` as strict JSON (its mapping; non-finite numbers become ``null``), indented."""
    text = json.dumps(_json_safe(metrics), indent=2, allow_nan=False)
    Path(path).write_text(text + "\n", encoding="utf-8")
