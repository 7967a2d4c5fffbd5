"""The benchmark's per-seed row: one seed of the main job (``simulate`` and ``seed_metrics``) against
its intrinsic work (its noise draws and its two C rollouts), measured in the same run."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from smcimm.sim.compiled.rollout import ClosedLoopStream, ImmInit, Tuning, chunk_calls
from smcimm.sim.run_setup import run_setup
from smcimm.sim.scenario import load_scenario
from smcimm.sim.simulate import controller_setup, rollout_inputs, simulate
from smcimm.study.metrics import seed_metrics

__all__ = ["per_seed_row", "best_time", "best_times_interleaved"]


def best_time(function, repeats: int) -> float:
    """The shortest wall time of ``repeats`` calls of ``function()`` [s]."""
    return best_times_interleaved({"function": function}, repeats)["function"]


def best_times_interleaved(functions: dict, repeats: int) -> dict[str, float]:
    """The shortest wall time of each of ``functions`` (name -> callable) over ``repeats`` rounds, each
    round calling every function once in turn [s]: a change of the machine's speed during the
    measurement reaches every function alike, so ratios of the results keep their meaning."""
    best = dict.fromkeys(functions, float("inf"))
    for _ in range(repeats):
        for name, function in functions.items():
            start = time.perf_counter()
            function()
            best[name] = min(best[name], time.perf_counter() - start)
    return best


def per_seed_row(steps: int, seed: int, backend, repeats: int = 5) -> dict:
    """One seed's cost against its intrinsic work, measured in the same run.

    ``per_seed_seconds``: best of ``repeats`` of ``simulate()`` (SMC and SMC-IMM, compiled ``backend``)
    plus ``seed_metrics`` as the main job computes them (sliding audit included), on the default
    scenario cut or extended to ``steps``. ``per_seed_c_seconds``: best of ``repeats`` of the same seed's
    two noise draws (``standard_normal((N, 3))`` twice) plus its two C rollouts (the chunk calls alone,
    on inputs and outputs prepared beforehand). Every part is timed once per round, the rounds
    interleaved (:func:`best_times_interleaved`). Returned with ``"per_seed_split"`` (seconds of the
    parts: draws, C rollouts, simulate, metrics), which stays out of ``bench.json``.
    """
    scenario = load_scenario()
    scenario = dataclasses.replace(scenario, time=dataclasses.replace(scenario.time, steps=steps))
    setup, names = controller_setup(scenario), scenario.matrices.mode_names
    run = run_setup(scenario, setup)
    inputs = rollout_inputs(scenario, seed, run)
    imm = ImmInit(inputs.initial_estimate, setup.initial_covariance, setup.mode_probabilities0)
    calls = [
        chunk_calls(
            ClosedLoopStream(
                controller,
                inputs.plant_coefficients,
                inputs.initial_state,
                imm,
                Tuning.from_setup(setup),
                setup.generated_dir,
                backend.library(setup.generated_dir),
            ),
            inputs.desired,
            inputs.process_noise,
            inputs.measurement_noise,
            inputs.mode_index,
        )
        for controller in ("smc", "smc_imm")
    ]

    def draws():
        rng = np.random.default_rng(seed)
        rng.standard_normal((steps, 3))
        rng.standard_normal((steps, 3))

    def rollouts():
        for call in calls:
            call()

    timeseries = simulate(scenario, seed, backend, setup, run)  # warm: library loaded
    times = best_times_interleaved(
        {
            "draws": draws,
            "c_rollouts": rollouts,
            "simulate": lambda: simulate(scenario, seed, backend, setup, run),
            "metrics": lambda: seed_metrics(timeseries, seed, names),
            "total": lambda: seed_metrics(simulate(scenario, seed, backend, setup, run), seed, names),
        },
        repeats,
    )
    total = times.pop("total")
    return {
        "per_seed_seconds": total,
        "per_seed_c_seconds": times["draws"] + times["c_rollouts"],
        "per_seed_split": times,
    }
