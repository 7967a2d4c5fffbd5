"""The validated scenario: frozen dataclasses that every stage after :mod:`smcimm.sim.scenario` trusts."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

import model
from model.errors import ModelInputError
from smcimm.io.matrices import EHAMatrices
from smcimm.sim.trajectory import DesiredTrajectory, desired_trajectory

__all__ = [
    "ScenarioError",
    "TimeGrid",
    "FaultInterval",
    "PlantSettings",
    "ModellingError",
    "ControllerSettings",
    "IMMSettings",
    "SENSOR_FAULT_KINDS",
    "SensorFault",
    "Scenario",
]

#: The sensor faults a scenario may put on a measured channel (:class:`SensorFault`).
SENSOR_FAULT_KINDS = ("dropout", "stuck", "spike", "bias", "drift")


class ScenarioError(ModelInputError):
    """The scenario file is invalid (one-line message: file, dotted key, expectation)."""


@dataclass(frozen=True)
class TimeGrid:
    """Sample time ``sample_time`` [s] and number of control steps ``steps`` (horizon N T)."""

    sample_time: float
    steps: int

    @property
    def horizon(self) -> float:
        """N T [s]."""
        return self.steps * self.sample_time


@dataclass(frozen=True)
class FaultInterval:
    """True plant mode ``mode`` (index ``mode_index`` into the matrices' modes) on [start, end) seconds."""

    mode: str
    mode_index: int
    start: float
    end: float


@dataclass(frozen=True)
class PlantSettings:
    """Plant noise: ``noise_scaling`` ("sample_time" or "additive"), Q_plant and R_plant (3 x 3), x_0.

    ``initial_state`` is None for x_d(0), else a (3,) array [m, m/s, m/s^2].
    """

    noise_scaling: str
    process_noise_covariance: np.ndarray
    measurement_noise_covariance: np.ndarray
    initial_state: np.ndarray | None


@dataclass(frozen=True)
class ModellingError:
    """Parameter multipliers ``factors`` applied to the "plant" or to the "controller" matrices."""

    where: str
    factors: Mapping[str, float]


@dataclass(frozen=True)
class ControllerSettings:
    """SMC tuning of (2.9)-(2.10): input ("measurement"/"estimate"), gain ("paper": (2.9)-(2.10) as
    printed; "certified": the corrected sufficient gain of docs/stability.md), epsilon, u_max [rad/s],
    v_max (3,), and the measurement validity bound z_limit (|z_i| > z_limit is treated like a non-finite
    value)."""

    input: str
    gain: str
    epsilon: float
    u_max: float
    v_max: np.ndarray
    z_limit: float


@dataclass(frozen=True)
class IMMSettings:
    """IMM configuration (3.1)-(3.10): Q, R, transition (r x r, rows = from), mu_0 (r,), x0_est, P_0, floor.

    The file may give ``transition`` as ``{ stay = p }`` (p on the diagonal, the rest spread evenly)
    and ``mode_probabilities0`` as ``"first mode"``, so one scenario serves any number of modes r.

    ``initial_estimate`` is None for x_d(0), else a (3,) array.
    """

    process_noise_covariance: np.ndarray
    measurement_noise_covariance: np.ndarray
    transition: np.ndarray
    mode_probabilities0: np.ndarray
    initial_estimate: np.ndarray | None
    initial_covariance: np.ndarray
    mu_floor: float


@dataclass(frozen=True)
class SensorFault:
    """A fault of one measured channel on [start, end) seconds, applied to z_k = x_k + v_k after the noise.

    Attributes
    ----------
    channel : str
        The state measured (a name of ``model/eha/eha.toml`` [states]); ``channel_index`` its index in x.
    kind : str
        One of :data:`SENSOR_FAULT_KINDS`:

        - ``"dropout"``: z_i = ``value`` (NaN or inf: an invalid reading, which both laws hold and the IMM
          skips, as the firmware does);
        - ``"stuck"``: z_i frozen at ``value``, or at the last measured z_i before ``start`` if ``value``
          is None; a valid reading, which the controllers use;
        - ``"spike"``: ``amplitude`` added to z_i at the steps of ``spike_times`` (one sample each);
        - ``"bias"``: ``offset`` added to z_i;
        - ``"drift"``: ``rate`` (t - start) added to z_i.
    start, end : float
        The fault's interval [s].
    value : float or None
        dropout: NaN or +-inf; stuck: the frozen reading [channel unit] (None: the last measured one).
    amplitude : float
        spike: added at each spike [channel unit].
    spike_times : tuple of float
        spike: times of the spikes in [start, end) [s].
    offset : float
        bias: the step [channel unit].
    rate : float
        drift: [channel unit / s].
    """

    channel: str
    channel_index: int
    kind: str
    start: float
    end: float
    value: float | None = None
    amplitude: float = 0.0
    spike_times: tuple[float, ...] = ()
    offset: float = 0.0
    rate: float = 0.0

    @property
    def label(self) -> str:
        """``kind:channel@start`` (the fault's key in ``metrics.json``)."""
        return f"{self.kind}:{self.channel}@{self.start:g}s"


@dataclass(frozen=True)
class Scenario:
    """A validated scenario, with the matrices and parameters it was validated against, and the faults of
    its sensors (:class:`SensorFault`; none in the paper's experiment)."""

    name: str
    path: Path
    source: bytes
    time: TimeGrid
    trajectory: DesiredTrajectory
    faults: tuple[FaultInterval, ...]
    plant: PlantSettings
    modelling_error: ModellingError
    controller: ControllerSettings
    imm: IMMSettings
    matrices: EHAMatrices = field(repr=False, compare=False)
    parameters: model.ParameterSet = field(repr=False, compare=False)
    sensor_faults: tuple[SensorFault, ...] = ()

    @cached_property
    def desired_states(self) -> np.ndarray:
        """x_{d,k}, k = 0..N, shape (N+1, 3) [m, m/s, m/s^2]: sampled once per scenario, not per seed
        (read-only)."""
        desired = desired_trajectory(self.trajectory, self.time.sample_time, self.time.steps)
        desired.setflags(write=False)
        return desired
