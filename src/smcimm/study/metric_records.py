"""The metrics' records (:mod:`smcimm.study.metrics` computes them; ``metrics.json`` is written from
their mappings): one controller's tracking metrics, one seed's, the improvement interval, the run's, and
what the controllers did through each sensor fault of the scenario (the steps it covers, its metrics)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from smcimm.study.record import MappingRecord

if TYPE_CHECKING:
    from smcimm.study.sliding_audit import SlidingAudit

__all__ = [
    "ControllerMetrics",
    "SensorFaultWindow",
    "SensorFaultControllerMetrics",
    "SensorFaultMetrics",
    "SeedMetrics",
    "ImprovementInterval",
    "RunMetrics",
]


@dataclass(frozen=True, eq=False)
class ControllerMetrics(MappingRecord):
    """Tracking metrics of one controller (:func:`controller_metrics`), or their means over seeds.

    Attributes
    ----------
    rmse, max_abs : Mapping[str, float]
        RMS and maximum of |e| = |x_d - x| per state (:func:`smcimm.io.matrices.state_names`)
        [m, m/s, m/s^2].
    du_rms : float
        RMS of the input increments u_k - u_{k-1} [rad/s].
    mode_accuracy : float or None
        SMC-IMM only: fraction of steps whose most probable mode is the true one.
    """

    rmse: Mapping[str, float]
    max_abs: Mapping[str, float]
    du_rms: float
    mode_accuracy: float | None = None


@dataclass(frozen=True)
class SensorFaultWindow:
    """The steps one sensor fault's metrics refer to (``smcimm.sim.sensor_faults.fault_windows``).

    Attributes
    ----------
    fault : str
        The fault's label, ``kind:channel@start`` (``smcimm.sim.scenario_types.SensorFault.label``).
    channel, kind : str
        The measured state it corrupts and its kind (dropout, stuck, spike, bias, drift).
    start, end : float
        Its interval [s].
    first, stop : int
        Its steps [first, stop).
    after_stop : int
        End of the steps after it, [stop, after_stop) (clipped to the horizon).
    """

    fault: str
    channel: str
    kind: str
    start: float
    end: float
    first: int
    stop: int
    after_stop: int


@dataclass(frozen=True, eq=False)
class SensorFaultControllerMetrics(MappingRecord):
    """What one controller did through a sensor fault (:func:`smcimm.study.metrics.sensor_fault_metrics`),
    or the means over seeds.

    Attributes
    ----------
    held_steps : float
        Fault steps whose measurement is invalid (a non-finite component or one beyond z_limit): the law
        acts on its last valid reading.
    rmse_during, rmse_after : Mapping[str, float]
        RMS of e = x_d - x per state on the steps during and after the fault (after: None when there are
        none) [m, m/s, m/s^2].
    max_abs_during : Mapping[str, float]
        Max |e| per state during the fault.
    imm_skipped_steps : float or None
        SMC-IMM: fault steps whose IMM update was skipped.
    mode_accuracy_during : float or None
        SMC-IMM: fraction of the fault steps whose most probable mode is the true one.
    plant_fault_taken_during, plant_fault_taken_after : float or None
        SMC-IMM: of the steps during (after) the fault in which the plant is in its first (nominal) mode,
        the fraction whose most probable mode is a fault mode: a sensor fault taken for a plant fault,
        to be read against ``fault_free``'s; None without such steps.
    fault_free : SensorFaultControllerMetrics or None
        The same numbers over the same steps of the same seed run without the scenario's sensor faults
        (what the fault changed; None where not run).
    """

    held_steps: float
    rmse_during: Mapping[str, float]
    rmse_after: Mapping[str, float] | None
    max_abs_during: Mapping[str, float]
    imm_skipped_steps: float | None = None
    mode_accuracy_during: float | None = None
    plant_fault_taken_during: float | None = None
    plant_fault_taken_after: float | None = None
    fault_free: SensorFaultControllerMetrics | None = None


@dataclass(frozen=True, eq=False)
class SensorFaultMetrics(MappingRecord):
    """One sensor fault of the scenario and both controllers' metrics through it.

    Attributes
    ----------
    fault, channel, kind : str
    start, end : float
        As :class:`SensorFaultWindow` [s].
    steps, steps_after : int
        Steps during and after the fault.
    smc, smc_imm : SensorFaultControllerMetrics
    """

    fault: str
    channel: str
    kind: str
    start: float
    end: float
    steps: int
    steps_after: int
    smc: SensorFaultControllerMetrics
    smc_imm: SensorFaultControllerMetrics


@dataclass(frozen=True, eq=False)
class SeedMetrics(MappingRecord):
    """Metrics of one seed (:func:`seed_metrics`).

    Attributes
    ----------
    seed : int
    smc, smc_imm : ControllerMetrics
    improvement : Mapping[str, float]
        SMC rmse / SMC-IMM rmse per state (inf for a zero SMC-IMM rmse).
    sliding : smcimm.study.sliding_audit.SlidingAudit or None
        :func:`smcimm.study.sliding_audit.sliding_audit` of the run, when audited.
    sensor_faults : tuple of SensorFaultMetrics or None
        One per sensor fault of the scenario (None: it has none).
    """

    seed: int
    smc: ControllerMetrics
    smc_imm: ControllerMetrics
    improvement: Mapping[str, float]
    sliding: SlidingAudit | None = None
    sensor_faults: tuple[SensorFaultMetrics, ...] | None = None


@dataclass(frozen=True, eq=False)
class ImprovementInterval(MappingRecord):
    """Mean of per-seed improvement ratios and its 95% interval (:func:`improvement_interval`).

    Attributes
    ----------
    mean : float
    ci95 : tuple of 2 floats
        [lo, hi].
    ci_method : str
        How the interval was computed.
    """

    mean: float
    ci95: tuple[float, float]
    ci_method: str


@dataclass(frozen=True, eq=False)
class RunMetrics(MappingRecord):
    """The ``metrics.json`` document (:func:`aggregate_metrics`; written by :func:`dump_metrics`).

    Attributes
    ----------
    scenario : str
    steps : int
        N of the runs.
    seeds : int
    backend : str
    controllers : Mapping[str, ControllerMetrics]
        Means over seeds per controller (:data:`smcimm.study.metrics.CONTROLLERS`).
    improvement : Mapping[str, ImprovementInterval]
        Per state.
    per_seed : tuple of SeedMetrics
    sliding : smcimm.study.sliding_audit.SlidingAudit or None
        :func:`smcimm.study.sliding_audit.aggregate_sliding` when every seed carries its audit.
    sensor_faults : tuple of SensorFaultMetrics or None
        Per sensor fault, the means over seeds (None: the scenario has none).
    provenance : dict or None
        :func:`smcimm.io.provenance.provenance` of the run (``reproduce`` adds it).
    """

    scenario: str
    steps: int
    seeds: int
    backend: str
    controllers: Mapping[str, ControllerMetrics]
    improvement: Mapping[str, ImprovementInterval]
    per_seed: tuple[SeedMetrics, ...]
    sliding: SlidingAudit | None = None
    sensor_faults: tuple[SensorFaultMetrics, ...] | None = None
    provenance: Mapping[str, Any] | None = None
