"""Soak test of issue 5: 10^7 closed-loop steps on the compiled backend, fault mode switching every 0.5 s.

Runs in CI (unmarked): issue 5 asks for the soak in ``.ci/run`` if it takes under a minute on the compiled
backend; measured ~20 s on the development machine (scenario 3 s, noise and trajectory 5 s, SMC-IMM
rollout 10 s, SMC 1 s). Peak memory ~1.8 GB (the 10^7 x 3 input and output arrays); the two
controllers' outputs are checked and freed one after the other.
"""

from __future__ import annotations

import shutil
import tomllib

import numpy as np
import pytest

from smcimm.compiled import CompiledBackend
from smcimm.scenario import DEFAULT_SCENARIO_FILE, parse_scenario
from smcimm.simulate import controller_setup, rollout_inputs

pytestmark = pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                                reason="no C compiler")

STEPS = 10_000_000
SWITCH_S = 0.5
MODES = ("normal", "friction", "leakage")


def soak_scenario():
    """The paper scenario with time.steps = 10^7 (1,000 s) and the true mode cycling normal / friction /
    leakage every 0.5 s (2,000 intervals); everything else (noise, modelling error, tuning) as in
    model/scenarios/paper.toml."""
    data = tomllib.loads(DEFAULT_SCENARIO_FILE.read_text())
    data["time"]["steps"] = STEPS
    intervals = round(STEPS * data["time"]["sample_time_s"] / SWITCH_S)
    data["faults"] = [{"mode": MODES[i % 3], "start": i * SWITCH_S, "end": (i + 1) * SWITCH_S}
                      for i in range(intervals)]
    return parse_scenario(data, DEFAULT_SCENARIO_FILE)


def _assert_finite(run: dict[str, np.ndarray], keys: tuple[str, ...]) -> None:
    for key in keys:
        assert np.isfinite(run[key]).all(), key


def test_soak_10_million_steps_compiled():
    """Guards issue 5's soak: 10^7 steps of SMC-IMM and of the standard SMC in compiled C, with the
    fault mode switching every 0.5 s, have no NaN or Inf anywhere in x, z, u, mu; mu >= 0 and
    sum(mu) = 1 within 1e-9 at every step; nothing is skipped (all measurements finite); |u| <= u_max;
    and the loop does not drift: position error below 5 mm at every step and SMC-IMM's mode
    identification right on more than half of the steps (measured 0.42 mm, 1.4 mm for the SMC, 80 %)."""
    scenario = soak_scenario()
    inputs, models = rollout_inputs(scenario, 0), controller_setup(scenario)
    switches = np.flatnonzero(np.diff(inputs.mode_index)) + 1
    assert len(switches) == 1999 and (np.diff(switches) == 5000).all()     # every 0.5 s = 5,000 steps
    assert set(inputs.mode_index[switches].tolist()) == {0, 1, 2}
    backend = CompiledBackend()
    desired = inputs.desired[:STEPS, 0]

    run = backend.rollout_smc_imm(inputs, models)
    _assert_finite(run, ("x", "z", "u", "mu"))
    mu = run.pop("mu")
    assert mu.min() >= 0.0 and np.abs(mu.sum(axis=1) - 1.0).max() <= 1e-9
    assert np.mean(mu.argmax(axis=1) == inputs.mode_index) > 0.5
    del mu
    assert not run["skipped"].any()
    assert np.abs(run["u"]).max() <= models.smc.u_max
    assert np.abs(run["x"][:, 0] - desired).max() < 5e-3
    del run

    run = backend.rollout_smc(inputs, models)
    _assert_finite(run, ("x", "z", "u"))
    assert np.abs(run["u"]).max() <= models.smc.u_max
    assert np.abs(run["x"][:, 0] - desired).max() < 5e-3
