"""The single-precision simulation backend (smcimm.sim.compiled.single): the float32 embedded API of
generated/smcimm_embedded_f32.c in a C closed loop around the double plant.

The reference of the first test is independent of the loop's C: the float API compiled on its own
into a library, driven one step at a time from Python through ctypes structs laid out as the header
declares, with the plant advanced by ``smcimm.sim.plant.plant_step`` (double, the same operation order).
Both compile the same file with -std=c99 (no floating-point contraction) and call the same libm, so
the comparison is exact (np.array_equal), not within a tolerance.

Tolerance of the distribution checks: the API normalises r = 3 float probabilities; their sum is 1
within a few roundings of float: MU_SUM_TOLERANCE = 8 FLT_EPSILON (as
tests/codegen/emit/test_firmware_api_f32.py).
"""

from __future__ import annotations

import ctypes
import json
import shutil

import numpy as np
import pytest

from smcimm.cli.main import main
from smcimm.io.generated_manifest import load_manifest
from smcimm.sim.compiled import ImmInit, Tuning
from smcimm.sim.compiled.single import SingleClosedLoop, rollout_single, single_backend
from smcimm.sim.compiled.toolchain import STRICT_FLAGS, compile_c
from smcimm.sim.plant import plant_step
from smcimm.sim.simulate import controller_setup, rollout_inputs
from tests.conftest import model_scenario

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"
)
MU_SUM_TOLERANCE = 8 * float(np.finfo(np.float32).eps)
STEPS, FAULT_STEP, NAN_STEP = 2500, 1200, 700


class F32Tuning(ctypes.Structure):
    _fields_ = [
        ("epsilon", ctypes.c_float),
        ("u_max", ctypes.c_float),
        ("v_max", ctypes.c_float * 3),
        ("mu_floor", ctypes.c_float),
        ("use_estimate", ctypes.c_int),
        ("z_limit", ctypes.c_float),
    ]


def _structs(r: int, n_tuning: int):
    """ctypes mirrors of smcimm_f32_tuning, smcimm_f32_imm_state and smcimm_f32_output for r modes."""
    matrix = ctypes.c_float * 3 * 3

    class Tuning32(ctypes.Structure):
        _fields_ = [*F32Tuning._fields_, ("transition", ctypes.c_float * r * r), ("Q", matrix), ("R", matrix)]

    class Bank32(ctypes.Structure):
        _fields_ = [
            ("mu", ctypes.c_float * r),
            ("x", ctypes.c_float * 3 * r),
            ("P", matrix * r),
            ("y_hold", ctypes.c_float * 3),
            ("u_prev", ctypes.c_float),
        ]

    class State32(ctypes.Structure):
        _fields_ = [
            ("tuning", ctypes.c_float * n_tuning),
            ("bank", Bank32 * 2),
            ("current", ctypes.c_int),
            ("started", ctypes.c_int),
            ("x0", ctypes.c_float * 3),
            ("P0", ctypes.c_float * 9),
            ("mu0", ctypes.c_float * r),
            ("u_max_neg", ctypes.c_float),
        ]

    class Output32(ctypes.Structure):
        _fields_ = [
            ("u", ctypes.c_float),
            ("xhat", ctypes.c_float * 3),
            ("mu", ctypes.c_float * r),
            ("measurement_skipped", ctypes.c_int),
            ("filter_reset", ctypes.c_int),
        ]

    return Tuning32, State32, Output32


def _case():
    """Scenario inputs over STEPS steps with a fault switch at FAULT_STEP and a NaN (then an inf)
    measurement noise at NAN_STEP."""
    scenario = model_scenario()
    inputs, setup = rollout_inputs(scenario, 0), controller_setup(scenario)
    r = scenario.matrices.n_modes
    xd = np.array(inputs.desired[: STEPS + 1])
    W, V = np.array(inputs.process_noise[:STEPS]), np.array(inputs.measurement_noise[:STEPS])
    V[NAN_STEP, 1], V[NAN_STEP + 1, 0] = np.nan, np.inf
    mode = np.zeros(STEPS, dtype=np.int64)
    mode[FAULT_STEP:] = min(1, len(inputs.plant_coefficients) - 1)
    imm = ImmInit(inputs.initial_estimate, setup.initial_covariance, setup.mode_probabilities0)
    return r, inputs, setup, (xd, W, V, mode), imm


def _step_by_step(tmp_path, r, inputs, setup, sequences, imm):
    """The float API compiled alone, driven per step from Python; plant by smcimm.sim.plant.plant_step."""
    manifest = load_manifest()
    library = compile_c(
        [manifest.directory / "smcimm_embedded_f32.c"],
        tmp_path / "libf32_alone.so",
        shared=True,
        flags=[f for f in STRICT_FLAGS if f != "-O2"],
        include_dirs=[manifest.directory],
    )
    api = ctypes.CDLL(str(library))
    Tuning32, State32, Output32 = _structs(r, manifest.tuning_size)
    values = Tuning.from_setup(setup).values(manifest)
    t = Tuning32(
        epsilon=values["epsilon"],
        u_max=values["u_max"],
        mu_floor=values["mu_floor"],
        use_estimate=int(bool(values["use_estimate"])),
        z_limit=min(values["z_limit"], manifest.document["embedded"]["single"]["max_z_limit"]),
    )
    for name in ("v_max", "transition", "Q", "R"):
        flat = np.asarray(values[name], float).reshape(-1)
        ctypes.memmove(getattr(t, name), (ctypes.c_float * flat.size)(*flat), 4 * flat.size)
    f3 = ctypes.c_float * 3
    state, out = State32(), Output32()
    mu0 = imm.mu0 if imm.mu0 is not None else np.eye(r)[0]
    assert (
        api.smcimm_f32_imm_init(
            ctypes.byref(state),
            ctypes.byref(t),
            f3(*imm.x0_est),
            (ctypes.c_float * 9)(*np.asarray(imm.P0).reshape(9)),
            (ctypes.c_float * r)(*mu0),
        )
        == 0
    )
    xd, W, V, mode = sequences
    table = [tuple(row) for row in inputs.plant_coefficients]
    x = [float(v) for v in inputs.initial_state]
    xs, us, mus, skipped = [], [], [], []
    for k in range(len(mode)):
        z = f3(*(x[i] + V[k, i] for i in range(3)))
        assert (
            api.smcimm_f32_imm_step(ctypes.byref(state), z, f3(*xd[k]), f3(*xd[k + 1]), ctypes.byref(out))
            == 0
        )
        xs.append(list(x))
        us.append(float(out.u))
        mus.append(list(out.mu))
        skipped.append(bool(out.measurement_skipped))
        x = [a + w for a, w in zip(plant_step(table[mode[k]], *x, float(out.u)), W[k])]
    return {"x": np.array(xs), "u": np.array(us), "mu": np.array(mus), "skipped": np.array(skipped)}


def test_single_rollout_is_the_float_api_step_by_step(tmp_path):
    """The C loop of the backend computes exactly what the float API driven step by step computes."""
    r, inputs, setup, sequences, imm = _case()
    run = rollout_single(
        "smc_imm", *sequences, inputs.plant_coefficients, inputs.initial_state, imm, Tuning.from_setup(setup)
    )
    expected = _step_by_step(tmp_path, r, inputs, setup, sequences, imm)
    for key in ("x", "u", "mu", "skipped"):
        assert np.array_equal(run[key], expected[key]), key
    assert run["x"].dtype == run["u"].dtype == run["mu"].dtype == np.float64 and run["skipped"].dtype == bool
    assert np.array_equal(run["z"], run["x"] + sequences[2], equal_nan=True)


def test_single_rollout_survives_fault_switch_and_nan_measurement():
    """2,500 steps with a fault switch and a NaN and an inf measurement: x, u, mu finite, mu a
    distribution at every step, |u| <= u_max, the bad measurements (and only they) skipped."""
    r, inputs, setup, sequences, imm = _case()
    run = rollout_single(
        "smc_imm", *sequences, inputs.plant_coefficients, inputs.initial_state, imm, Tuning.from_setup(setup)
    )
    for key in ("x", "u", "mu"):
        assert np.isfinite(run[key]).all(), key
    mu = run["mu"]
    assert mu.shape == (STEPS, r) and mu.min() >= 0.0
    assert np.abs(mu.sum(axis=1) - 1.0).max() <= MU_SUM_TOLERANCE
    assert np.abs(run["u"]).max() <= setup.smc.u_max
    assert np.flatnonzero(run["skipped"]).tolist() == [NAN_STEP, NAN_STEP + 1]
    smc = rollout_single(
        "smc", *sequences, inputs.plant_coefficients, inputs.initial_state, imm, Tuning.from_setup(setup)
    )
    assert set(smc) == {"x", "z", "u"} and np.isfinite(smc["u"]).all() and np.isfinite(smc["x"]).all()


def test_blocks_continue_one_loop():
    """Two advance() calls are the rollout of the concatenated inputs, bit for bit."""
    _, inputs, setup, (xd, W, V, mode), imm = _case()
    whole = rollout_single(
        "smc_imm",
        xd,
        W,
        V,
        mode,
        inputs.plant_coefficients,
        inputs.initial_state,
        imm,
        Tuning.from_setup(setup),
    )
    loop = SingleClosedLoop(
        "smc_imm", inputs.plant_coefficients, inputs.initial_state, imm, Tuning.from_setup(setup)
    )
    h = STEPS // 2
    first, second = (
        loop.advance(xd[: h + 1], W[:h], V[:h], mode[:h]),
        loop.advance(xd[h:], W[h:], V[h:], mode[h:]),
    )
    for key in ("x", "u", "mu", "skipped"):
        assert np.array_equal(np.concatenate([first[key], second[key]]), whole[key]), key


def test_bad_mode_index_is_an_error():
    _, inputs, setup, (xd, W, V, mode), imm = _case()
    mode = mode.copy()
    mode[5] = len(inputs.plant_coefficients)
    with pytest.raises(ValueError, match="mode_index"):
        rollout_single("smc_imm", xd, W, V, mode, inputs.plant_coefficients, inputs.initial_state, imm)


def test_reproduce_single_precision_end_to_end(tmp_path, capsys):
    """``reproduce --precision single --seeds 2`` writes its outputs with precision "single" in the
    provenance; the reference backend has no single precision (exit 2, nothing written)."""
    single_backend()
    out = tmp_path / "f32"
    assert main(["reproduce", "--precision", "single", "--seeds", "2", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["provenance"]["precision"] == "single" and metrics["seeds"] == 2
    assert 0.0 < metrics["controllers"]["smc_imm"]["mode_accuracy"] <= 1.0
    assert "single" in capsys.readouterr().out
    refused = tmp_path / "refused"
    assert main(["reproduce", "--precision", "single", "--backend", "reference", "--out", str(refused)]) == 2
    assert not refused.exists()
    assert "--precision single" in capsys.readouterr().err


@pytest.mark.slow
def test_soak_10_million_steps_single_precision():
    """10^7 steps of SMC-IMM with the float32 controller (one continuous loop in blocks of 10^6, the
    fault mode switching every 0.5 s through every mode, as tests/sim/test_simulate_soak.py for double): no
    NaN or inf in x, z, u, mu; mu >= 0 and sum(mu) = 1 within MU_SUM_TOLERANCE at every step; |u| <= u_max;
    position error below 5 mm at every step."""
    from smcimm.sim.plant import noise_scale
    from tests.sim.test_simulate_soak import BLOCK, SWITCH_STEPS, block_scenario
    from tests.sim.test_simulate_soak import STEPS as SOAK_STEPS

    scenario = block_scenario()
    r = scenario.matrices.n_modes
    inputs, setup = rollout_inputs(scenario, 0), controller_setup(scenario)
    imm = ImmInit(inputs.initial_estimate, setup.initial_covariance, setup.mode_probabilities0)
    loop = SingleClosedLoop(
        "smc_imm", inputs.plant_coefficients, inputs.initial_state, imm, Tuning.from_setup(setup)
    )
    rng = np.random.default_rng(0)
    chol_q = np.linalg.cholesky(scenario.plant.process_noise_covariance).T
    chol_r = np.linalg.cholesky(scenario.plant.measurement_noise_covariance).T
    desired, right = scenario.desired_states[:BLOCK, 0], 0
    for start in range(0, SOAK_STEPS, BLOCK):
        mode = (np.arange(start, start + BLOCK) // SWITCH_STEPS) % r
        W = noise_scale(scenario) * (rng.standard_normal((BLOCK, 3)) @ chol_q)
        V = rng.standard_normal((BLOCK, 3)) @ chol_r
        run = loop.advance(inputs.desired, W, V, mode)
        for key in ("x", "z", "u", "mu"):
            assert np.isfinite(run[key]).all(), (key, start)
        assert run["mu"].min() >= 0.0 and np.abs(run["mu"].sum(axis=1) - 1.0).max() <= MU_SUM_TOLERANCE
        assert np.abs(run["u"]).max() <= setup.smc.u_max
        assert np.abs(run["x"][:, 0] - desired).max() < 5e-3
        right += int(np.count_nonzero(run["mu"].argmax(axis=1) == mode))
    assert right / SOAK_STEPS > 0.5


@pytest.mark.slow  # two sweeps of single-precision rows
def test_sweep_single_precision_rows_and_one_precision_per_table(tmp_path, capsys):
    """``sweep`` on the single backend writes rows with precision "single"; resuming that table in
    double is refused (exit 2, the table unchanged), since its rows would count as done."""
    from smcimm.sim.compiled import LibraryPolicy
    from smcimm.sweep.runner import load_grid, read_results, run_sweep
    from tests.sweep.test_sweep_runner import VARIANTS, _grid

    grid_file = _grid(tmp_path, VARIANTS)
    results = tmp_path / "single.csv"
    options = {"policy": LibraryPolicy(), "precision": "single"}
    assert (
        run_sweep(
            load_grid(grid_file),
            results,
            seeds=1,
            backend="compiled",
            progress=False,
            backend_options=options,
        )
        == 2
    )
    rows = read_results(results)
    assert {row["precision"] for row in rows} == {"single"} and all(
        np.isfinite(r["improvement_position"]) for r in rows
    )
    before = results.read_bytes()
    assert main(["sweep", "--grid", str(grid_file), "--results", str(results), "--seeds", "2"]) == 2
    assert "column 'precision'" in capsys.readouterr().err and results.read_bytes() == before


def test_single_and_double_agree_on_the_paper_metrics():
    """Three seeds of the generated modes' scenario: the position improvement ratio of the float32
    controller within 1 % of the double one's, the mode accuracy within 0.5 percentage points (the
    targets for the 20-seed paper experiment; measured there: 2e-4 % and 1e-3 pp)."""
    from smcimm.sim.simulate import get_backend, simulate
    from smcimm.study.metrics import seed_metrics

    scenario = model_scenario()
    setup = controller_setup(scenario)
    runs = {
        precision: [
            seed_metrics(
                simulate(scenario, seed, get_backend("compiled", precision=precision), setup),
                seed,
                mode_names=scenario.matrices.mode_names,
            )
            for seed in range(3)
        ]
        for precision in ("double", "single")
    }
    improvement = {p: np.mean([m["improvement"]["position"] for m in runs[p]]) for p in runs}
    accuracy = {p: np.mean([m["smc_imm"]["mode_accuracy"] for m in runs[p]]) for p in runs}
    assert abs(improvement["single"] / improvement["double"] - 1.0) <= 0.01
    assert abs(accuracy["single"] - accuracy["double"]) <= 0.005


def test_no_build_refuses_a_missing_single_library(tmp_path, monkeypatch, capsys):
    """``--no-build`` with no single-precision library in the build directory: exit 2, one line."""
    monkeypatch.setenv("SMCIMM_BUILD_DIR", str(tmp_path / "empty"))
    out = tmp_path / "out"
    assert main(["reproduce", "--precision", "single", "--no-build", "--seeds", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--no-build" in err and len(err.splitlines()) == 1 and not out.exists()


@pytest.mark.slow  # a bench run of both precisions
def test_bench_single_row_beside_the_double_rollout(tmp_path, monkeypatch):
    """``bench --precision single`` times the single rollout in the same run as the double one and
    records precision "single" in bench.json's provenance."""
    import smcimm.bench.per_seed
    import smcimm.bench.runner
    import smcimm.bench.sweep
    from smcimm.bench.runner import run_bench

    for module in (smcimm.bench.per_seed, smcimm.bench.runner, smcimm.bench.sweep):  # where it loads one
        monkeypatch.setattr(module, "load_scenario", lambda *args, **kwargs: model_scenario())
    result = run_bench(
        steps=300,
        out_dir=tmp_path,
        reference_steps=50,
        vm_steps=50,
        repeats=1,
        precision="single",
        progress=False,
        main_job_seeds=0,
    )  # the main job's row: test_bench
    written = json.loads((tmp_path / "bench.json").read_text())
    assert written["provenance"]["precision"] == "single"
    assert (
        written["per_step_seconds"]["single_rollout"] > 0
        and written["per_step_seconds"]["compiled_rollout"] > 0
    )
    assert "single rollout" in result["table"] and "/ compiled double rollout" in result["table"]


def test_a_single_run_records_the_validity_bound_its_controller_applies():
    """The float API caps z_limit at its bound; the timeseries records the capped value (the audit
    holds readings as the law did), the double backend the scenario's."""
    from smcimm.sim.scenario import parse_scenario
    from smcimm.sim.simulate import get_backend, simulate
    from tests.conftest import scenario_data

    scenario = parse_scenario(scenario_data(200), "short.toml")
    setup = controller_setup(scenario)
    bound = load_manifest().document["embedded"]["single"]["max_z_limit"]
    assert bound < scenario.controller.z_limit
    for precision, expected in (("single", bound), ("double", scenario.controller.z_limit)):
        run = simulate(scenario, 0, get_backend("compiled", precision=precision), setup)
        assert float(run["tuning_z_limit"]) == expected, precision
