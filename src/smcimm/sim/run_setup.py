"""What every seed of a scenario shares: the controller's side (:class:`ControllerSetup`, built by
:func:`smcimm.sim.simulate.controller_setup`) and the run's (:class:`RunSetup`): the mode sequence, the plant
table, the times t_k, the measures' marks, the initial state and estimate, and the gain terms along x_d.

:func:`run_setup` builds it from the scenario (and the controller setup) without keeping anything: a
caller running several seeds builds it once and passes it to each
(``smcimm.sim.simulate.simulate(..., run=...)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcimm.control import IMMConfig, SMCConfig
from smcimm.sim.plant import coefficient_table, mode_sequence
from smcimm.sim.scenario import Scenario
from smcimm.study.metrics_in_c import run_marks
from smcimm.study.sliding_audit import trajectory_gain
from smcimm.study.timeseries import RunMarks

__all__ = ["ControllerSetup", "RunSetup", "run_setup"]


@dataclass(frozen=True, eq=False)
class ControllerSetup:
    """Controller-side configuration of a scenario, identical for every seed: the SMC law's parameters,
    the mode models and IMM settings, and the generated tree the compiled controller is built from.

    Attributes
    ----------
    smc : SMCConfig
        Law parameters (2.9)-(2.10), shared by SMC and SMC-IMM.
    F, G : ndarray, shapes (r, 3, 3) and (r, 3)
        Mode models of the IMM and SMC-IMM; the standard SMC uses F[0], G[0] (nominal).
    imm : IMMConfig
    initial_covariance : ndarray, shape (3, 3)
        P_0 of every mode filter.
    mode_probabilities0 : ndarray, shape (r,)
        mu_0.
    controller_input : str
        "measurement" or "estimate" (SMC-IMM only).
    generated_dir : Path or None
        The generated tree whose compiled controller has ``F``, ``G`` baked in (None: generated/; a
        variant's tree for a controller-side modelling error).
    """

    smc: SMCConfig
    F: np.ndarray
    G: np.ndarray
    imm: IMMConfig
    initial_covariance: np.ndarray
    mode_probabilities0: np.ndarray
    controller_input: str
    generated_dir: Path | None = None


@dataclass(frozen=True, eq=False)
class RunSetup:
    """The seed-independent part of a scenario's runs (:func:`run_setup`); its arrays are read-only.

    Attributes
    ----------
    mode : ndarray of int64, shape (N,)
        True plant mode index of step k (:func:`smcimm.sim.plant.mode_sequence`).
    table : ndarray, shape (r, 15)
        Plant coefficients per mode (:func:`smcimm.sim.plant.coefficient_table`, layout
        ``model.COEFFICIENT_NAMES``).
    t : ndarray, shape (N,)
        t_k = k T [s].
    marks : smcimm.study.timeseries.RunMarks or None
        The steps the run's measures refer to (None for N < 2).
    initial_state : ndarray, shape (3,)
        x_0 of the plant [m, m/s, m/s^2] (the scenario's, else x_{d,0}).
    initial_estimate : ndarray, shape (3,)
        x0_est of the IMM and the initial hold vector (the scenario's, else x_{d,0}).
    gain : ndarray, shape (N,) or None
        :func:`smcimm.study.sliding_audit.trajectory_gain` of x_{d,0..N-1} under the controller setup's
        law, which the measured rollouts need; None when built without a controller setup.
    """

    mode: np.ndarray
    table: np.ndarray
    t: np.ndarray
    marks: RunMarks | None
    initial_state: np.ndarray
    initial_estimate: np.ndarray
    gain: np.ndarray | None


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def law_gain(desired: np.ndarray, setup: ControllerSetup) -> np.ndarray:
    """:func:`smcimm.study.sliding_audit.trajectory_gain` of ``desired[:-1]`` (x_{d,0..N-1}, (N+1, 3))
    under the SMC law of ``setup`` (read-only), with the law's values as the timeseries records them."""
    smc = setup.smc
    return _read_only(
        trajectory_gain(
            desired[:-1],
            np.asarray(smc.sliding_surface, dtype=float),
            np.asarray(smc.F_tilde_max, dtype=float),
            np.asarray(smc.G_tilde_max, dtype=float),
            float(smc.u_max),
            np.asarray(smc.v_max, dtype=float),
            float(smc.gain_offset),
        )
    )


def run_setup(scenario: Scenario, setup: ControllerSetup | None = None) -> RunSetup:
    """What every seed of ``scenario`` shares (a new record each call: nothing is kept).

    Parameters
    ----------
    scenario : Scenario
    setup : ControllerSetup, optional
        The controllers' setup of the runs: without it :attr:`RunSetup.gain` is None.
    """
    desired = scenario.desired_states
    steps = scenario.time.steps
    mode = _read_only(mode_sequence(scenario.faults, scenario.time))
    t = _read_only(np.arange(steps) * scenario.time.sample_time)
    initial_state, initial_estimate = scenario.plant.initial_state, scenario.imm.initial_estimate
    return RunSetup(
        mode=mode,
        table=_read_only(coefficient_table(scenario)),
        t=t,
        marks=run_marks(mode, t) if steps >= 2 else None,
        initial_state=_read_only(
            desired[0].copy() if initial_state is None else np.array(initial_state, dtype=float)
        ),
        initial_estimate=_read_only(
            desired[0].copy() if initial_estimate is None else np.array(initial_estimate, dtype=float)
        ),
        gain=law_gain(desired, setup) if setup is not None else None,
    )
