"""Soak test: 10^7 closed-loop steps on the compiled backend, the fault mode switching every 0.5 s.

Runs in CI (unmarked): about 20 s on the compiled backend. The 10^7 steps are one continuous closed
loop streamed through in blocks of 10^6 (each block starts from the previous block's final
closed-loop state: plant, filters, probabilities, held measurement, last input), so the noise, the
outputs and the checks of one block at a time are in memory: about 200 MB instead of the 2 GB that
the whole horizon's input and output arrays take.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from smcimm.sim.compiled import ClosedLoopStream, CompiledBackend, ImmInit, Tuning
from smcimm.sim.plant import noise_scale
from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, parse_scenario
from smcimm.sim.simulate import controller_setup, rollout_inputs
from tests.conftest import scenario_data

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"
)

STEPS = 10_000_000
BLOCK = 1_000_000  # 100 s: 25 periods of the 4 s trajectory, 200 fault intervals
SWITCH_STEPS = 5_000  # 0.5 s at T = 0.1 ms


def block_scenario():
    """The paper scenario (adapted to the generated modes) on one block of BLOCK steps, the true mode
    cycling through every mode every 0.5 s; noise, modelling error and tuning as in the scenario file."""
    data = scenario_data(BLOCK, intervals=BLOCK // SWITCH_STEPS)
    assert data["time"]["sample_time_s"] * SWITCH_STEPS == pytest.approx(0.5)
    scenario = parse_scenario(data, DEFAULT_SCENARIO_FILE)
    periods = BLOCK * scenario.time.sample_time / scenario.trajectory.period
    assert periods == pytest.approx(round(periods), abs=1e-9)  # x_d repeats from block to block
    return scenario


class StreamedRollout:
    """One continuous compiled closed loop of ``controller`` over STEPS steps, block by block."""

    def __init__(self, controller: str, scenario, seed: int = 0):
        inputs, self.models = rollout_inputs(scenario, seed), controller_setup(scenario)
        self.scenario, self.r = scenario, scenario.matrices.n_modes
        self.desired = np.ascontiguousarray(inputs.desired)
        imm = ImmInit(
            inputs.initial_estimate, self.models.initial_covariance, self.models.mode_probabilities0
        )
        self.loop = ClosedLoopStream(
            controller,
            inputs.plant_coefficients,
            inputs.initial_state,
            imm,
            Tuning.from_setup(self.models),
            library=CompiledBackend().library(),
        )
        self.rng = np.random.default_rng(seed)
        self.chol_q = np.linalg.cholesky(scenario.plant.process_noise_covariance).T
        self.chol_r = np.linalg.cholesky(scenario.plant.measurement_noise_covariance).T

    def blocks(self):
        """Yield ``(first step, mode_index, outputs)`` per block; outputs as rollout_compiled's."""
        for start in range(0, STEPS, BLOCK):
            mode = (np.arange(start, start + BLOCK) // SWITCH_STEPS) % self.r
            W = noise_scale(self.scenario) * (self.rng.standard_normal((BLOCK, 3)) @ self.chol_q)
            V = self.rng.standard_normal((BLOCK, 3)) @ self.chol_r
            yield start, mode, self.loop.advance(self.desired, W, V, mode)


def _assert_finite(run: dict[str, np.ndarray], keys: tuple[str, ...]) -> None:
    for key in keys:
        assert np.isfinite(run[key]).all(), key


@pytest.mark.slow  # 10^7 steps
def test_soak_10_million_steps_compiled():
    """10^7 steps of SMC-IMM and of the standard SMC in compiled C, with the fault mode switching every
    0.5 s through every mode: no NaN or Inf anywhere in x, z, u, mu; mu >= 0 and sum(mu) = 1 within
    1e-9 at every step; nothing is skipped (all measurements finite); |u| <= u_max; and the loop does
    not drift: position error below 5 mm at every step and SMC-IMM's mode identification right on
    more than half of the steps (the paper's model, measured before streaming: 0.42 mm, 1.4 mm for
    the SMC, 80 %)."""
    scenario = block_scenario()
    r = scenario.matrices.n_modes
    desired = scenario.desired_states[:BLOCK, 0]
    switches, right, seen, previous = 0, 0, set(), None
    streamed = StreamedRollout("smc_imm", scenario)
    for start, mode, run in streamed.blocks():
        _assert_finite(run, ("x", "z", "u", "mu"))
        mu = run["mu"]
        assert mu.min() >= 0.0 and np.abs(mu.sum(axis=1) - 1.0).max() <= 1e-9
        right += int(np.count_nonzero(mu.argmax(axis=1) == mode))
        assert not run["skipped"].any()
        assert np.abs(run["u"]).max() <= streamed.models.smc.u_max
        assert np.abs(run["x"][:, 0] - desired).max() < 5e-3
        switches += int(np.count_nonzero(np.diff(mode))) + (start > 0 and mode[0] != previous)
        previous, seen = mode[-1], seen | set(np.unique(mode).astype(int).tolist())
    assert switches == (STEPS // SWITCH_STEPS - 1 if r > 1 else 0) and seen == set(range(r))
    assert right / STEPS > 0.5

    streamed = StreamedRollout("smc", scenario)
    for _, _, run in streamed.blocks():
        _assert_finite(run, ("x", "z", "u"))
        assert np.abs(run["u"]).max() <= streamed.models.smc.u_max
        assert np.abs(run["x"][:, 0] - desired).max() < 5e-3
