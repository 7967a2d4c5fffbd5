"""The sensor-fault block of the metrics (smcimm.study.metrics.sensor_fault_metrics) on a hand-made run,
its mean over seeds and its place in metrics.json."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from smcimm.io.matrices import state_names
from smcimm.study.metric_records import SensorFaultWindow
from smcimm.study.metrics import aggregate_metrics, dump_metrics, seed_metrics, sensor_fault_metrics
from smcimm.study.timeseries import TIMESERIES_KEYS, Timeseries

N, R = 12, 3
#: steps [4, 8) during, [8, 10) after the fault
WINDOW = SensorFaultWindow("bias:position@0.4s", "position", "bias", 0.4, 0.8, 4, 8, 10)


def _run(shift: float = 0.0) -> Timeseries:
    """A run of N steps with known errors: SMC-IMM's position error 1e-3 during the fault, 2e-3 after,
    SMC's 3e-3 throughout; SMC's z invalid at two fault steps (NaN, beyond z_limit), SMC-IMM skipping
    one; the plant nominal but at step 6, the IMM's most probable mode a fault mode at 3, 5, 6, 7, 9."""
    xd = np.zeros((N, 3))
    smc_x, imm_x = np.zeros((N, 3)), np.zeros((N, 3))
    smc_x[:, 0] = 3e-3 + shift
    smc_x[:, 1:] = imm_x[:, 1:] = 1e-4  # (no zero RMSE: the improvement ratios stay finite)
    imm_x[4:8, 0], imm_x[8:10, 0] = 1e-3, 2e-3
    smc_z, imm_z = smc_x.copy(), imm_x.copy()
    smc_z[5, 1], smc_z[6, 2] = np.nan, 2e6
    imm_z[5, 0] = np.nan
    skipped = np.zeros(N, dtype=bool)
    skipped[5] = True
    mode = np.zeros(N, dtype=np.int64)
    mode[6] = 1
    estimated = np.zeros(N, dtype=np.int64)
    estimated[[3, 5, 6, 7, 9]] = [1, 2, 1, 1, 2]
    arrays = {
        "mode": mode,
        "xd": xd,
        "smc_x": smc_x,
        "smc_z": smc_z,
        "smc_u": np.zeros(N),
        "smc_imm_x": imm_x,
        "smc_imm_z": imm_z,
        "smc_imm_u": np.zeros(N),
        "smc_imm_mu": np.eye(R)[estimated] * 0.8 + 0.2 / R,
        "smc_imm_skipped": skipped,
        "tuning_z_limit": np.array(1e6),
    }
    return Timeseries(**{key: arrays.get(key, np.zeros(0)) for key in TIMESERIES_KEYS})


def test_sensor_fault_metrics_of_a_hand_made_run():
    (fault,) = sensor_fault_metrics(_run(), [WINDOW], fault_free=_run(1e-3))
    assert (fault.fault, fault.steps, fault.steps_after) == (WINDOW.fault, 4, 2)
    smc, imm = fault.smc, fault.smc_imm
    assert smc.held_steps == 2.0 and imm.held_steps == 1.0 and imm.imm_skipped_steps == 1.0
    assert smc.rmse_during["position"] == pytest.approx(3e-3, rel=1e-15)
    assert imm.rmse_during["position"] == pytest.approx(1e-3, rel=1e-15)
    assert imm.rmse_after["position"] == pytest.approx(2e-3, rel=1e-15)
    assert imm.max_abs_during["position"] == 1e-3
    assert imm.rmse_during["velocity"] == pytest.approx(1e-4, rel=1e-15)
    # during: estimated 0, 2, 1, 1 against true 0, 0, 1, 0 -> accuracy 2/4; of the three nominal steps,
    # two are taken for a plant fault; after (8, 9): one of two
    assert imm.mode_accuracy_during == 0.5
    assert imm.plant_fault_taken_during == pytest.approx(2 / 3, rel=1e-15)
    assert imm.plant_fault_taken_after == 0.5
    # the standard SMC has no IMM: those keys are left out of its mapping
    assert set(smc) == {"held_steps", "rmse_during", "rmse_after", "max_abs_during", "fault_free"}
    # the fault-free run's numbers over the same steps
    assert smc.fault_free.rmse_during["position"] == pytest.approx(4e-3, rel=1e-15)
    assert imm.fault_free.plant_fault_taken_during == pytest.approx(2 / 3, rel=1e-15)
    assert "fault_free" not in sensor_fault_metrics(_run(), [WINDOW])[0].smc


def test_windows_at_the_run_edges_leave_out_what_they_lack():
    window = SensorFaultWindow("dropout:velocity@0s", "velocity", "dropout", 0.0, 1.2, 0, N, N)
    (fault,) = sensor_fault_metrics(_run(), [window])
    assert fault.smc.rmse_after is None and "rmse_after" not in fault.smc_imm
    assert fault.smc_imm.plant_fault_taken_after is None
    assert fault.steps == N and fault.steps_after == 0


def test_sensor_faults_in_metrics_json_are_the_means_over_seeds(tmp_path):
    seeds = [
        seed_metrics(_run(shift), seed, sensor_faults=[WINDOW], fault_free=_run())
        for seed, shift in enumerate((0.0, 2e-3))
    ]
    metrics = aggregate_metrics(seeds, "hand-made", N, "reference")
    (fault,) = metrics.sensor_faults
    assert fault.smc.rmse_during["position"] == pytest.approx(4e-3, rel=1e-14)  # mean of 3e-3 and 5e-3
    assert fault.smc_imm.plant_fault_taken_during == pytest.approx(2 / 3, rel=1e-15)
    assert fault.smc.fault_free.rmse_during["position"] == pytest.approx(3e-3, rel=1e-15)
    dump_metrics(metrics, tmp_path / "metrics.json")
    document = json.loads((tmp_path / "metrics.json").read_text())
    block = document["sensor_faults"][0]
    assert list(block) == [
        "fault",
        "channel",
        "kind",
        "start",
        "end",
        "steps",
        "steps_after",
        "smc",
        "smc_imm",
    ]
    assert set(block["smc_imm"]["rmse_during"]) == set(state_names())
    assert document["per_seed"][1]["sensor_faults"][0]["smc"]["held_steps"] == 2.0
    assert math.isclose(block["smc_imm"]["mode_accuracy_during"], 0.5)
    assert math.isclose(block["smc_imm"]["fault_free"]["plant_fault_taken_during"], 2 / 3)
    # without sensor faults, neither block is written
    plain = aggregate_metrics([seed_metrics(_run(), 0)], "plain", N, "reference")
    assert "sensor_faults" not in plain and "sensor_faults" not in plain.per_seed[0]
