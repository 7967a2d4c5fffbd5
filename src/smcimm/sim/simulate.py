"""Closed-loop simulation of Section 5: standard SMC and SMC-IMM on the nonlinear EHA, identical noise.

Loop ordering, for k = 0..N-1::

    z[k]  = x[k] + v[k]      (v: the noise with the scenario's sensor faults, smcimm.sim.sensor_faults)
    SMC-IMM only, k >= 1:  (IMM state, skipped[k]) = imm_cycle(IMM state, u[k-1], z[k]);  mu[k] = its mu
    y[k]  = hold_measurement(z[k], y_hold);  y_hold = y[k]      (the IMM estimate (3.9) if input = "estimate")
    u[k]  = smc_control(y[k], xd[k], xd[k+1], F_1, G_1)  or  smc_imm_control(..., mu[k], F, G)
    x[k+1] = eha_step(x[k], u[k], p_plant(mode[k])) + noise_scale w[k]

Backends: a rollout runs one controller over precomputed arrays (:class:`RolloutInputs`,
:class:`ControllerSetup`) so that a compiled (C) rollout can replace the numpy reference one.
``register_backend`` adds one; ``"reference"`` (numpy) and ``"compiled"`` (the generated C) are registered.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

import model
from smcimm.control import (
    IMMConfig,
    SMCConfig,
    hold_measurement,
    imm_combine,
    imm_cycle,
    imm_init,
    smc_control,
    smc_imm_control,
)
from smcimm.errors import BackendUnavailableError
from smcimm.io.matrices import load_matrices
from smcimm.sim.plant import draw_noise, noise_scale, plant_step
from smcimm.sim.run_setup import ControllerSetup, RunSetup, run_setup
from smcimm.sim.scenario import Scenario
from smcimm.sim.sensor_faults import StuckWindow, faulted_noise, stuck_noise, stuck_windows
from smcimm.study.metrics_in_c import measured_rollouts
from smcimm.study.sliding_audit import certified_bounds, hold_limit_of, tuning_of
from smcimm.study.timeseries import TIMESERIES_KEYS, Timeseries

__all__ = [
    "TIMESERIES_KEYS",
    "BackendUnavailableError",
    "RolloutInputs",
    "ControllerSetup",
    "Backend",
    "ReferenceBackend",
    "register_backend",
    "get_backend",
    "available_backends",
    "rollout_inputs",
    "gain_bounds",
    "controller_setup",
    "simulate",
]


@dataclass(frozen=True, eq=False)
class RolloutInputs:
    """Everything about one run that does not depend on the controller (shared by both rollouts).

    Attributes
    ----------
    desired : ndarray, shape (N+1, 3)
        x_{d,k}, k = 0..N [m, m/s, m/s^2].
    process_noise : ndarray, shape (N, 3)
        Scaled w_k added to x_{k+1} (``noise_scale * W``).
    measurement_noise : ndarray, shape (N, 3)
        v_k, z_k = x_k + v_k: the noise with the scenario's dropout, spike, bias and drift faults added
        (:func:`smcimm.sim.sensor_faults.faulted_noise`).
    mode_index : ndarray of int, shape (N,)
        True plant mode of step k (row of ``plant_coefficients``).
    plant_coefficients : ndarray, shape (r, 15)
        :func:`smcimm.sim.plant.coefficient_table`.
    initial_state : ndarray, shape (3,)
        x_0 of the plant.
    initial_estimate : ndarray, shape (3,)
        x0_est: IMM initial estimate, initial hold vector of both controllers.
    stuck : tuple of smcimm.sim.sensor_faults.StuckWindow
        Stuck sensors, which a rollout applies as it runs (their readings follow the loop):
        v_{k,i} = c - x_{k,i} on a window's steps (:func:`smcimm.sim.sensor_faults.stuck_noise`).
    """

    desired: np.ndarray
    process_noise: np.ndarray
    measurement_noise: np.ndarray
    mode_index: np.ndarray
    plant_coefficients: np.ndarray
    initial_state: np.ndarray
    initial_estimate: np.ndarray
    stuck: tuple[StuckWindow, ...] = ()

    @property
    def steps(self) -> int:
        """N."""
        return len(self.mode_index)


class Backend(Protocol):
    """A simulation backend: one rollout per controller, returning logged arrays of length N.

    A backend whose controller applies another measurement validity bound than the scenario's
    ``z_limit`` (the single-precision one caps it) says which with ``hold_limit(models) -> float``;
    :func:`simulate` records it (``tuning_z_limit``) for the audit."""

    name: str

    def rollout_smc(self, inputs: RolloutInputs, models: ControllerSetup) -> dict[str, np.ndarray]:
        """Standard SMC closed loop: keys ``x`` (N, 3), ``z`` (N, 3), ``u`` (N,)."""

    def rollout_smc_imm(self, inputs: RolloutInputs, models: ControllerSetup) -> dict[str, np.ndarray]:
        """SMC-IMM closed loop: keys ``x``, ``z``, ``u``, ``mu`` (N, r), ``skipped`` (N,) bool."""


def _loop_data(inputs: RolloutInputs) -> tuple[list, list, list, list, list]:
    """Per-step data as Python lists (list indexing is much cheaper than ndarray indexing)."""
    return (
        [tuple(row) for row in inputs.plant_coefficients.tolist()],
        inputs.mode_index.tolist(),
        inputs.process_noise.tolist(),
        inputs.measurement_noise.tolist(),
        list(inputs.desired),
    )


def _measure(
    x1: float, x2: float, x3: float, v: list, y_hold: np.ndarray, z_limit: float
) -> tuple[np.ndarray, np.ndarray]:
    """z_k = x_k + v_k and the held measurement y_k (``hold_measurement``; y = z when z is valid,
    i.e. finite with every ``|z_i| <= z_limit``, the measurement validity bound)."""
    z1, z2, z3 = x1 + v[0], x2 + v[1], x3 + v[2]
    z = np.array((z1, z2, z3))
    if abs(z1) <= z_limit and abs(z2) <= z_limit and abs(z3) <= z_limit:  # false for NaN and inf
        return z, z
    return z, hold_measurement(z, y_hold, z_limit)


def _rollout_smc_reference(inputs: RolloutInputs, models: ControllerSetup) -> dict[str, np.ndarray]:
    """Standard SMC (2.5)-(2.10) on the nominal model (F_1, G_1), module docstring ordering."""
    rows, modes, process_noise, measurement_noise, xd = _loop_data(inputs)
    F, G, config = models.F[0], models.G[0], models.smc
    x1, x2, x3 = (float(value) for value in inputs.initial_state)
    y_hold = inputs.initial_estimate
    states, inputs_applied = [], []
    stuck, held, last_z = inputs.stuck, {}, None
    for k in range(inputs.steps):
        states.append((x1, x2, x3))
        v = measurement_noise[k]
        if stuck:
            stuck_noise(stuck, k, (x1, x2, x3), v, last_z, held)
            last_z = (x1 + v[0], x2 + v[1], x3 + v[2])
        _, y_hold = _measure(x1, x2, x3, v, y_hold, config.z_limit)
        u = smc_control(y_hold, xd[k], xd[k + 1], F, G, config)
        inputs_applied.append(u)
        x1, x2, x3 = plant_step(rows[modes[k]], x1, x2, x3, u)
        w = process_noise[k]
        x1, x2, x3 = x1 + w[0], x2 + w[1], x3 + w[2]
    x = np.array(states).reshape(-1, 3)
    return {
        "x": x,
        "z": x + _noise_applied(inputs, measurement_noise),
        "u": np.array(inputs_applied, dtype=float),
    }


def _noise_applied(inputs: RolloutInputs, rows: list) -> np.ndarray:
    """The noise the rollout added, (N, 3): the inputs', or with stuck sensors the rows it corrected."""
    return np.array(rows, dtype=float).reshape(-1, 3) if inputs.stuck else inputs.measurement_noise


def _rollout_smc_imm_reference(inputs: RolloutInputs, models: ControllerSetup) -> dict[str, np.ndarray]:
    """SMC-IMM (4.1)-(4.2) with the IMM (3.1)-(3.10) in the loop, module docstring ordering."""
    rows, modes, process_noise, measurement_noise, xd = _loop_data(inputs)
    state = imm_init(
        models.imm, inputs.initial_estimate, models.initial_covariance, models.mode_probabilities0
    )
    use_estimate = models.controller_input == "estimate"
    x1, x2, x3 = (float(value) for value in inputs.initial_state)
    y_hold, y, u = inputs.initial_estimate, inputs.initial_estimate, 0.0
    states, inputs_applied, probabilities = [], [], []
    skipped = np.zeros(inputs.steps, dtype=bool)
    stuck, held, last_z = inputs.stuck, {}, None
    for k in range(inputs.steps):
        states.append((x1, x2, x3))
        v = measurement_noise[k]
        if stuck:
            stuck_noise(stuck, k, (x1, x2, x3), v, last_z, held)
            last_z = (x1 + v[0], x2 + v[1], x3 + v[2])
        z, y_hold = _measure(x1, x2, x3, v, y_hold, models.smc.z_limit)
        if k > 0:
            state, skipped[k] = imm_cycle(state, u, z, models.imm)
            y = imm_combine(state)[0] if use_estimate else y_hold
        elif not use_estimate:
            y = y_hold
        mu = state.mode_probabilities
        probabilities.append(mu)
        u = smc_imm_control(y, xd[k], xd[k + 1], mu, models.F, models.G, models.smc)
        inputs_applied.append(u)
        x1, x2, x3 = plant_step(rows[modes[k]], x1, x2, x3, u)
        w = process_noise[k]
        x1, x2, x3 = x1 + w[0], x2 + w[1], x3 + w[2]
    x = np.array(states).reshape(-1, 3)
    return {
        "x": x,
        "z": x + _noise_applied(inputs, measurement_noise),
        "u": np.array(inputs_applied, dtype=float),
        "mu": np.array(probabilities).reshape(inputs.steps, -1),
        "skipped": skipped,
    }


@contextlib.contextmanager
def _garbage_collection_paused():
    """Pause the cyclic GC: the loop allocates ~100 short-lived arrays per step but creates no cycles,
    and generation-0 collections over the growing logs cost ~3% of a rollout."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


class ReferenceBackend:
    """Pure Python/numpy rollouts on :mod:`smcimm.control` (the correctness baseline)."""

    name = "reference"

    def rollout_smc(self, inputs: RolloutInputs, models: ControllerSetup) -> dict[str, np.ndarray]:
        """See :meth:`Backend.rollout_smc`."""
        with _garbage_collection_paused():
            return _rollout_smc_reference(inputs, models)

    def rollout_smc_imm(self, inputs: RolloutInputs, models: ControllerSetup) -> dict[str, np.ndarray]:
        """See :meth:`Backend.rollout_smc_imm`."""
        with _garbage_collection_paused():
            return _rollout_smc_imm_reference(inputs, models)


def _compiled(precision: str = "double", **options) -> Backend:
    """The generated C through casadi.external (built on first use); raises BackendUnavailableError
    carrying the compiler's message if it cannot be built. ``options``: ``policy``, a
    ``smcimm.sim.compiled.LibraryPolicy`` (e.g. ``LibraryPolicy(build=False)`` for ``--no-build``).
    ``precision="single"``: the controller runs as the float32 embedded API
    (:class:`smcimm.sim.compiled.single.SinglePrecisionBackend`)."""
    # CasADi: loaded only when a compiled backend is asked for
    from smcimm.sim.compiled import compiled_backend, single_backend

    if precision not in ("double", "single"):
        raise ValueError(f"precision must be 'double' or 'single', got {precision!r}")
    return (single_backend if precision == "single" else compiled_backend)(**options)


_BACKENDS: dict[str, Callable[..., Backend]] = {"reference": ReferenceBackend, "compiled": _compiled}


def register_backend(name: str, factory: Callable[..., Backend]) -> None:
    """Register (or replace) backend ``name``; ``factory(**options)`` returns a :class:`Backend` or raises
    :class:`BackendUnavailableError`."""
    _BACKENDS[name] = factory


def available_backends() -> tuple[str, ...]:
    """Names accepted by :func:`get_backend` (some may raise :class:`BackendUnavailableError`)."""
    return tuple(_BACKENDS)


def get_backend(name: str, **options) -> Backend:
    """Instantiate backend ``name``; ``options`` are passed to its factory (``"compiled"``: ``policy``).

    Raises
    ------
    ValueError
        Unknown name.
    BackendUnavailableError
        Known but not runnable (``"compiled"`` without a compiler, or with a refused build).
    """
    if name not in _BACKENDS:
        raise ValueError(f"unknown backend {name!r} (known: {', '.join(_BACKENDS)})")
    return _BACKENDS[name](**options)


def rollout_inputs(scenario: Scenario, seed: int, run: RunSetup | None = None) -> RolloutInputs:
    """Trajectory, noise (drawn from ``seed``, with the scenario's sensor faults), mode sequence and plant
    table of one run; ``run``: :func:`smcimm.sim.run_setup.run_setup` (scenario), passed in to share its
    read-only arrays across seeds (built here without it)."""
    run = run if run is not None else run_setup(scenario)
    process_noise, measurement_noise = draw_noise(scenario, seed)
    if scenario.sensor_faults:
        measurement_noise = faulted_noise(scenario, measurement_noise)
    return RolloutInputs(
        desired=scenario.desired_states,
        process_noise=process_noise,
        measurement_noise=measurement_noise,
        mode_index=run.mode,
        plant_coefficients=run.table,
        initial_state=run.initial_state.copy(),
        initial_estimate=run.initial_estimate.copy(),
        stuck=stuck_windows(scenario),
    )


def _mode_models(scenario: Scenario, generated_dir: Path | None) -> tuple[np.ndarray, np.ndarray]:
    """(F, G) of the controllers: the generated matrices, or those of the variant's generated tree."""
    matrices = scenario.matrices
    if generated_dir is None:
        if scenario.modelling_error.where == "controller":
            raise ValueError(
                f"scenario {scenario.name!r}: modelling_error.where = 'controller' needs the "
                "controller generated for it: pass generated_dir=smcimm.sim.variant_trees.generate_variant"
                "(scenario)"
            )
        return np.array(matrices.F), np.array(matrices.G)
    variant = load_matrices(Path(generated_dir) / "eha_matrices.json")
    if variant.mode_names != matrices.mode_names:
        raise ValueError(
            f"{generated_dir}: modes {variant.mode_names} differ from the scenario's {matrices.mode_names}"
        )
    return np.array(variant.F), np.array(variant.G)


def gain_bounds(scenario: Scenario, F: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(F_tilde_max, G_tilde_max, gain offset) of the scenario's ``controller.gain`` for the controller's
    mode models F (r, 3, 3), G (r, 3): the generated bounds for "paper"; for "certified"
    :func:`smcimm.study.sliding_audit.certified_bounds` from the controller's models, v_max, the largest
    Coulomb bound of the modes (``model.coulomb_bound``) and the IMM's process-noise covariance. The
    compiled controller bakes these constants: a certified scenario runs the tree of
    :func:`smcimm.sim.variant_trees.generate_variant`."""
    matrices = scenario.matrices
    if scenario.controller.gain == "paper":
        return matrices.F_tilde_max, matrices.G_tilde_max, 0.0

    parameters = scenario.parameters
    coulomb = max(model.coulomb_bound(parameters.mode_parameters(name)) for name in matrices.mode_names)
    C, Q = matrices.sliding_surface, scenario.imm.process_noise_covariance
    sigma = noise_scale(scenario) * float(np.sqrt(C @ Q @ C))
    return certified_bounds(F, G, C, scenario.controller.v_max, coulomb, sigma)


def controller_setup(scenario: Scenario, generated_dir: str | Path | None = None) -> ControllerSetup:
    """SMC and IMM configuration of ``scenario`` (independent of the seed; build once per scenario).

    Parameters
    ----------
    scenario : Scenario
    generated_dir : str or Path, optional
        The generated tree of the controllers' models; required when the scenario puts the modelling error in
        the controller (``smcimm.sim.variant_trees.generate_variant(scenario)``), otherwise generated/. The
        compiled backend also needs the variant's tree for ``controller.gain = "certified"`` (its bounds are
        baked into the C); the reference backend computes them without one.
    """
    generated_dir = Path(generated_dir) if generated_dir is not None else None
    F, G = _mode_models(scenario, generated_dir)
    settings, imm, matrices = scenario.controller, scenario.imm, scenario.matrices
    F_tilde_max, G_tilde_max, gain_offset = gain_bounds(scenario, F, G)
    smc = SMCConfig(
        sliding_surface=matrices.sliding_surface,
        F_tilde_max=F_tilde_max,
        G_tilde_max=G_tilde_max,
        u_max=settings.u_max,
        v_max=settings.v_max,
        epsilon=settings.epsilon,
        z_limit=settings.z_limit,
        gain_offset=gain_offset,
    )
    imm_config = IMMConfig(
        F=F,
        G=G,
        Q=imm.process_noise_covariance,
        R=imm.measurement_noise_covariance,
        transition=imm.transition,
        mu_floor=imm.mu_floor,
        z_limit=settings.z_limit,
    )
    return ControllerSetup(
        smc=smc,
        F=F,
        G=G,
        imm=imm_config,
        initial_covariance=imm.initial_covariance,
        mode_probabilities0=imm.mode_probabilities0,
        controller_input=settings.input,
        generated_dir=generated_dir,
    )


def simulate(
    scenario: Scenario,
    seed: int,
    backend: str | Backend = "reference",
    setup: ControllerSetup | None = None,
    run: RunSetup | None = None,
) -> Timeseries:
    """Run both controllers on identical noise and return the timeseries.

    Parameters
    ----------
    scenario : Scenario
    seed : int
        Seed of ``numpy.random.default_rng`` for the noise (:func:`smcimm.sim.plant.draw_noise`).
    backend : str or Backend
        A name of :func:`available_backends`, or a backend instance (built once by the caller).
    setup : ControllerSetup, optional
        :func:`controller_setup` (scenario), passed in to reuse it across seeds.
    run : smcimm.sim.run_setup.RunSetup, optional
        :func:`smcimm.sim.run_setup.run_setup` (scenario, setup), passed in to reuse it across seeds.

    Returns
    -------
    smcimm.study.timeseries.Timeseries
        The run (fields and shapes there), with ``measures``: the run's metrics as the compiled
        backend accumulated them (:mod:`smcimm.study.metrics_in_c`; None from other backends). ``t``,
        ``mode`` and ``xd`` are read-only and shared by the scenario's runs (``xd`` a view of its
        ``desired_states``).
    """
    runner = get_backend(backend) if isinstance(backend, str) else backend
    models = setup if setup is not None else controller_setup(scenario)
    run = run if run is not None else run_setup(scenario, models)
    inputs = rollout_inputs(scenario, seed, run)
    n = inputs.steps
    t = run.t
    tuning = _tuning_record(models, getattr(runner, "hold_limit", lambda setup: setup.smc.z_limit)(models))
    measured = measured_rollouts(runner, inputs, models, run, tuning_of(tuning), hold_limit_of(tuning))
    if measured is not None:
        smc, smc_imm = measured[0]["smc"], measured[0]["smc_imm"]
    else:
        smc = runner.rollout_smc(inputs, models)
        smc_imm = runner.rollout_smc_imm(inputs, models)
    return Timeseries(
        t=t,
        mode=inputs.mode_index,
        xd=inputs.desired[:n],
        smc_x=smc["x"],
        smc_z=smc["z"],
        smc_u=smc["u"],
        smc_imm_x=smc_imm["x"],
        smc_imm_z=smc_imm["z"],
        smc_imm_u=smc_imm["u"],
        smc_imm_mu=smc_imm["mu"],
        smc_imm_skipped=smc_imm["skipped"],
        imm_F=np.array(models.imm.F),
        imm_G=np.array(models.imm.G),
        imm_Q=np.array(models.imm.Q),
        imm_R=np.array(models.imm.R),
        imm_transition=np.array(models.imm.transition),
        imm_mu0=np.array(models.mode_probabilities0),
        imm_x0=inputs.initial_estimate.copy(),
        imm_P0=np.array(models.initial_covariance),
        xd_final=inputs.desired[n].copy(),
        **tuning,
        measures=measured[1] if measured is not None else None,
    )


def _tuning_record(models: ControllerSetup, z_limit: float) -> dict[str, np.ndarray]:
    """The law's tuning as timeseries entries (``tuning_*``); ``z_limit``: the validity bound the
    backend's controller applies (a backend's ``hold_limit``, where it caps the scenario's)."""
    smc = models.smc
    return {
        "tuning_sliding_surface": np.array(smc.sliding_surface),
        "tuning_F_tilde_max": np.array(smc.F_tilde_max),
        "tuning_G_tilde_max": np.array(smc.G_tilde_max),
        "tuning_u_max": np.array(smc.u_max),
        "tuning_v_max": np.array(smc.v_max),
        "tuning_epsilon": np.array(smc.epsilon),
        "tuning_use_estimate": np.array(float(models.controller_input == "estimate")),
        "tuning_gain_offset": np.array(smc.gain_offset),
        "tuning_z_limit": np.array(float(z_limit)),
    }
