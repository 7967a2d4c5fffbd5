"""What every seed of a scenario shares, computed once per scenario and kept: the mode sequence, the
plant table, the times t_k (read-only arrays, shared by the scenario's runs), the measures' marks and
the initial state and estimate."""

from __future__ import annotations

import numpy as np

from smcimm.sim.plant import coefficient_table, mode_sequence
from smcimm.sim.scenario import Scenario
from smcimm.study.metrics_in_c import run_marks

__all__ = ["run_constants"]

#: Seed-independent arrays of recently run scenarios, by identity (the scenario kept alive with them).
_KEPT: dict[int, tuple[Scenario, dict]] = {}
_KEPT_SIZE = 8


def run_constants(scenario: Scenario) -> dict:
    """What every seed of ``scenario`` shares, computed once: the mode sequence, the plant table, the
    times t_k, the measures' marks (read-only arrays) and the initial state and estimate."""
    cached = _KEPT.get(id(scenario))
    if cached is not None and cached[0] is scenario:
        return cached[1]
    desired = scenario.desired_states
    mode, table = mode_sequence(scenario.faults, scenario.time), coefficient_table(scenario)
    t = np.arange(scenario.time.steps) * scenario.time.sample_time
    for array in (mode, table, t):
        array.setflags(write=False)
    initial_state, initial_estimate = scenario.plant.initial_state, scenario.imm.initial_estimate
    constants = {
        "mode": mode,
        "table": table,
        "t": t,
        "marks": run_marks(mode, t) if len(t) >= 2 else None,
        "x0": desired[0].copy() if initial_state is None else np.array(initial_state, dtype=float),
        "x0_est": desired[0].copy() if initial_estimate is None else np.array(initial_estimate, dtype=float),
    }
    if len(_KEPT) >= _KEPT_SIZE:
        _KEPT.pop(next(iter(_KEPT)))
    _KEPT[id(scenario)] = (scenario, constants)
    return constants
