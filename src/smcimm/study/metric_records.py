"""The metrics' records (:mod:`smcimm.study.metrics` computes them; ``metrics.json`` is written from
their mappings): one controller's tracking metrics, one seed's, the improvement interval, the run's."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from smcimm.study.record import MappingRecord

if TYPE_CHECKING:
    from smcimm.study.sliding_audit import SlidingAudit

__all__ = ["ControllerMetrics", "SeedMetrics", "ImprovementInterval", "RunMetrics"]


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
    """

    seed: int
    smc: ControllerMetrics
    smc_imm: ControllerMetrics
    improvement: Mapping[str, float]
    sliding: SlidingAudit | None = None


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
    provenance: Mapping[str, Any] | None = None
