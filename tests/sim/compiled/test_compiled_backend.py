"""The compiled library (casadi.external) against the numpy reference; build errors; the backend."""

from __future__ import annotations

import dataclasses
import shutil

import casadi as ca
import numpy as np
import pytest

from codegen.design import closed_loop_graph as cl
from codegen.design.controller_graph import tuning_layout
from smcimm.io.generated_manifest import load_manifest
from smcimm.sim.compiled import (
    CompiledBackend,
    ImmInit,
    Tuning,
    build_library,
    library_for,
    load_function,
    rollout_compiled,
)
from smcimm.sim.compiled.library import library_files, library_path
from smcimm.sim.compiled.toolchain import CompileError, CompilerNotFoundError, CompileSettings, compile_c
from tests.conftest import model_scenario
from tests.controller_cases import (
    CATEGORIES,
    IMM_INPUTS,
    SMC_INPUTS,
    columns,
    default_constants,
    output_floor,
    random_cases,
    reference_smc,
    reference_smc_imm,
    relative_error,
)

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"
)
TOLERANCE = 1e-10


@pytest.fixture(scope="module")
def cmodel():
    return default_constants()


@pytest.fixture(scope="module")
def library(cmodel) -> str:
    return str(library_for())


def _compiled(library: str, name: str, cases, inputs) -> dict[str, np.ndarray]:
    f = load_function(library, name)
    outs = f.map(len(cases))(*columns(cases, inputs))
    return {n: np.array(o).T for n, o in zip(f.name_out(), outs)}


def test_compiled_smc_imm_step_matches_reference(cmodel, library):
    cases = random_cases(250, cmodel, seed=21)  # 1,250 cases in 5 categories
    got = _compiled(library, "smc_imm_step", cases, IMM_INPUTS)
    worst: dict[str, float] = {}
    saturated = 0
    for i, case in enumerate(cases):
        outputs = reference_smc_imm(case, cmodel)
        for name, expected in outputs.items():  # u: relative to its terms (it can cancel)
            error = relative_error(got[name][i], expected, output_floor(name, case, outputs, cmodel))
            worst[name] = max(worst.get(name, 0.0), error)
        saturated += case.category == "saturated" and abs(got["u"][i, 0]) == case.fields["u_max"]
    assert max(worst.values()) <= TOLERANCE, worst
    assert saturated >= 200  # the category really saturates


def test_specialised_steps_are_bitwise_the_step(cmodel, library):
    """The embedded API's steps (``smc_imm_step_valid`` for a valid z, ``smc_imm_step_held`` otherwise;
    filter outputs per mode, other emission order) compute exactly the numbers of ``smc_imm_step``, the
    spec's step for every z: the same operations on the same operands, without the masking of the branch
    not taken. Invalid cases: non-finite entries, and finite ones beyond z_limit."""
    cases = random_cases(100, cmodel, seed=27)  # 500 cases, 100 with a non-finite z
    limit = tuning_layout(cmodel.n_modes)["z_limit"].start
    for case in cases[::7]:
        case.z[1] = 2.0 * case.tuning[limit]  # finite but beyond the bound
    valid = np.array([np.all(np.abs(case.z) <= case.tuning[limit]) for case in cases])
    assert 200 <= valid.sum() <= 450
    whole = _compiled(library, "smc_imm_step", cases, IMM_INPUTS)
    r = cmodel.n_modes
    for measurement, chosen in (("valid", valid), ("held", ~valid)):
        subset = [case for case, use in zip(cases, chosen) if use]
        by_mode = _compiled(library, f"smc_imm_step_{measurement}", subset, IMM_INPUTS)
        joined = {
            "xs_next": np.hstack([by_mode[f"x{j}_next"] for j in range(r)]),
            "Ps_next": np.hstack([by_mode[f"P{j}_next"] for j in range(r)]),
        }
        for name, value in whole.items():
            got = joined.get(name, by_mode.get(name))
            assert np.array_equal(got, value[chosen], equal_nan=True), (measurement, name)


def test_compiled_smc_step_matches_reference(cmodel, library):
    cases = random_cases(250, cmodel, seed=22)
    got = _compiled(library, "smc_step", cases, SMC_INPUTS)
    for i, case in enumerate(cases):
        outputs = reference_smc(case, cmodel)
        for name, expected in outputs.items():
            floor = output_floor(name, case, outputs, cmodel)
            assert relative_error(got[name][i], expected, floor) <= TOLERANCE, (case.category, name)


def test_cases_cover_boundary_layer_and_low_velocity(cmodel):
    from smcimm.control import SMCConfig, boundary_layer, hold_measurement, sliding_surface

    inside = 0
    for case in random_cases(100, cmodel, seed=23):
        if case.category == "boundary_layer":
            smc = SMCConfig(
                cmodel.C,
                cmodel.F_tilde_max,
                cmodel.G_tilde_max,
                case.fields["u_max"],
                case.fields["v_max"],
                case.fields["epsilon"],
            )
            e = case.xd - hold_measurement(case.z, case.y_hold)
            inside += abs(sliding_surface(e, cmodel.C)) <= boundary_layer(e, case.xd, smc)
        if case.category == "low_velocity":
            assert abs(case.z[1]) <= 1e-10
    assert inside == 100
    assert set(CATEGORIES) == {"generic", "saturated", "boundary_layer", "low_velocity", "non_finite"}


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_compiled_nan_policy(cmodel, library, bad):
    """Non-finite z is held, the IMM predicts only, u is never NaN; NaN law output becomes 0."""
    case = random_cases(1, cmodel, seed=24)[0]
    f = load_function(library, "smc_imm_step")
    z = np.full(3, bad)
    args = dict(
        zip(
            IMM_INPUTS,
            [
                z,
                case.xd,
                case.xd_next,
                case.mu,
                case.xs.ravel(),
                case.Ps.ravel(),
                case.u_prev,
                case.y_hold,
                case.tuning,
            ],
        )
    )
    out = {n: np.array(v).ravel() for n, v in zip(f.name_out(), f(*args.values()))}
    assert np.array_equal(out["y_hold_next"], case.y_hold) and out["measurement_skipped"][0] == 1.0
    assert np.isfinite(out["u"]).all() and np.isfinite(out["Ps_next"]).all()
    args["xd"] = np.array([np.nan, 0.0, 0.0])  # the law itself gives NaN -> u = 0
    assert float(f(*args.values())[4]) == 0.0
    smc = load_function(library, "smc_step")
    u, y = smc(z, np.array([np.nan, 0, 0]), case.xd_next, case.y_hold, case.tuning)
    assert float(u) == 0.0 and np.array_equal(np.array(y).ravel(), case.y_hold)
    u, _ = smc(z, np.array([np.inf, 0, 0]), case.xd_next, case.y_hold, case.tuning)
    assert not np.isnan(float(u)) and abs(float(u)) <= case.fields["u_max"]


def _short_inputs(steps: int):
    from smcimm.sim.simulate import controller_setup, rollout_inputs

    scenario = model_scenario()
    inputs = rollout_inputs(scenario, 7)
    r = scenario.matrices.n_modes
    mode = np.repeat(np.arange(r), steps // r + 1)[:steps]  # every mode, table indexing exercised
    measurement = inputs.measurement_noise[:steps].copy()
    measurement[steps // 2, 2] = np.nan  # one lost measurement
    return dataclasses.replace(
        inputs,
        desired=inputs.desired[: steps + 1],
        process_noise=inputs.process_noise[:steps],
        measurement_noise=measurement,
        mode_index=mode,
    ), controller_setup(scenario)


@pytest.mark.parametrize("controller", ["smc", "smc_imm"])
def test_rollout_matches_reference_closed_loop(controller):
    from smcimm.sim.simulate import ReferenceBackend

    inputs, models = _short_inputs(1234)  # chunks 1000 + 2x100 + 3x10 + 4x1
    expected = getattr(ReferenceBackend(), f"rollout_{controller}")(inputs, models)
    got = getattr(CompiledBackend(), f"rollout_{controller}")(inputs, models)
    assert set(got) == set(expected)
    for key, value in expected.items():
        assert got[key].shape == value.shape and got[key].dtype == value.dtype, key
        if value.dtype == bool:
            assert np.array_equal(got[key], value), key
        else:
            assert relative_error(got[key], value) <= 1e-8, key
    if controller == "smc_imm":
        assert np.array_equal(got["mu"][0], models.mode_probabilities0) and not got["skipped"][0]


def test_streamed_blocks_are_one_rollout():
    """ClosedLoopStream: consecutive blocks continue from the previous block's final closed-loop state,
    so two blocks give rollout_compiled's outputs over the whole horizon, bit for bit."""
    from smcimm.sim.compiled import ClosedLoopStream

    inputs, setup = _short_inputs(1234)
    imm = ImmInit(inputs.initial_estimate, setup.initial_covariance, setup.mode_probabilities0)
    args = (inputs.plant_coefficients, inputs.initial_state, imm, Tuning.from_setup(setup))
    xd, W, V, mode = inputs.desired, inputs.process_noise, inputs.measurement_noise, inputs.mode_index
    for controller in ("smc", "smc_imm"):
        whole = rollout_compiled(controller, xd, W, V, mode, *args)
        stream, cut = ClosedLoopStream(controller, *args), 700
        first = stream.advance(xd[: cut + 1], W[:cut], V[:cut], mode[:cut])
        second = stream.advance(xd[cut:], W[cut:], V[cut:], mode[cut:])
        for key, value in whole.items():
            joined = np.concatenate([first[key], second[key]])
            assert np.array_equal(joined, value, equal_nan=value.dtype != bool), (controller, key)


def test_compiled_rollout_matches_vm_rollout(cmodel):
    inputs, models = _short_inputs(23)
    tuning = Tuning.from_setup(models)
    imm = ImmInit(inputs.initial_estimate, models.initial_covariance, models.mode_probabilities0)
    got = rollout_compiled(
        "smc_imm",
        inputs.desired,
        inputs.process_noise,
        inputs.measurement_noise,
        inputs.mode_index,
        inputs.plant_coefficients,
        inputs.initial_state,
        imm,
        tuning,
    )
    from smcimm.sim.compiled.rollout import closed_loop_state

    vm = cl.vm_rollout_function(cmodel, "smc_imm", 23)
    _, u, mu, _, _ = vm(
        closed_loop_state(load_manifest(), "smc_imm", inputs.initial_state, imm),
        tuning.vector(),
        inputs.plant_coefficients.ravel(),
        inputs.desired.T,
        inputs.process_noise.T,
        inputs.measurement_noise.T,
        inputs.mode_index[None, :].astype(float),
    )
    assert (
        relative_error(got["u"], np.array(u)) <= 1e-12 and relative_error(got["mu"], np.array(mu).T) <= 1e-12
    )


def test_rollout_rejects_bad_inputs(cmodel, library):
    inputs, models = _short_inputs(10)
    args = (inputs.desired, inputs.process_noise, inputs.measurement_noise)
    imm = ImmInit(inputs.initial_estimate)
    with pytest.raises(ValueError, match="mode_index"):
        rollout_compiled(
            "smc",
            *args,
            np.full(10, cmodel.n_modes),
            inputs.plant_coefficients,
            inputs.initial_state,
            imm,
            library=library,
        )
    for bad in (np.full(10, -1), np.full(10, 0.5), np.full(10, np.nan)):
        with pytest.raises(ValueError, match="mode_index"):
            rollout_compiled(
                "smc", *args, bad, inputs.plant_coefficients, inputs.initial_state, imm, library=library
            )
    with pytest.raises(ValueError, match="xd"):
        rollout_compiled(
            "smc",
            inputs.desired[:5],
            *args[1:],
            inputs.mode_index,
            inputs.plant_coefficients,
            inputs.initial_state,
            imm,
            library=library,
        )
    as_int = rollout_compiled(
        "smc_imm",
        *args,
        inputs.mode_index,
        inputs.plant_coefficients,
        inputs.initial_state,
        imm,
        library=library,
    )
    as_float = rollout_compiled(
        "smc_imm",
        *args,
        inputs.mode_index.astype(float),
        inputs.plant_coefficients,
        inputs.initial_state,
        imm,
        library=library,
    )
    for name, value in as_int.items():  # integral floats are accepted, same run
        assert np.array_equal(value, as_float[name], equal_nan=True), name
    # z = x + v is one correctly rounded addition in C as in numpy: equal on any IEEE-754 machine.
    assert np.array_equal(as_int["z"], as_int["x"] + inputs.measurement_noise, equal_nan=True)
    as_int["x"][:] = 0.0  # the outputs share one block, not memory
    assert np.array_equal(as_float["z"], as_int["z"], equal_nan=True) and as_int["u"].shape == (10,)


@pytest.mark.slow  # generates and compiles a variant tree
def test_controller_side_variant_gets_its_own_tree_and_library(cmodel, library, tmp_path, monkeypatch):
    """generate_variant writes a tree with re-linearised F, G (bounds kept), reused while current; its
    library computes the law of those matrices; controller_setup refuses the scenario without it."""
    from smcimm.sim.simulate import controller_setup
    from smcimm.sim.variant_trees import generate_variant

    monkeypatch.setenv("SMCIMM_BUILD_DIR", str(tmp_path))
    base = model_scenario()
    error = dataclasses.replace(base.modelling_error, where="controller", factors={"B": 1.3})
    scenario = dataclasses.replace(base, modelling_error=error)
    with pytest.raises(ValueError, match="generate_variant"):
        controller_setup(scenario)
    tree = generate_variant(scenario)
    assert tree.parent == tmp_path / "variants" and generate_variant(scenario) == tree
    setup = controller_setup(scenario, tree)
    assert not np.array_equal(setup.F, cmodel.F) and np.array_equal(setup.G, cmodel.G)  # B is not in G
    variant = dataclasses.replace(cmodel, F=setup.F)
    path = library_for(tree)
    assert str(path) != library and path.parent == tmp_path
    f = load_function(str(path), "smc_step")
    case = random_cases(1, variant, seed=25)[0]
    u = float(f(case.z, case.xd, case.xd_next, case.y_hold, case.tuning)[0])
    outputs = reference_smc(case, variant)
    assert relative_error(u, outputs["u"], output_floor("u", case, outputs, variant)) <= TOLERANCE


def test_library_name_carries_hash_and_build_is_reused(tmp_path):
    files = library_files(load_manifest())
    path = build_library(build_dir=tmp_path)
    assert path.name.startswith("libsmcimm_") and path.suffix == ".so"
    assert load_manifest().source_hash[7:23] in path.name
    mtime = path.stat().st_mtime_ns
    assert build_library(build_dir=tmp_path) == path and path.stat().st_mtime_ns == mtime
    changed = dict(files, **{"smcimm_rollout.c": files["smcimm_rollout.c"] + b"\n/* changed */\n"})
    assert library_path(changed, tmp_path) != path
    rollout = ca.external("smc_rollout_10", str(path))
    assert rollout.name_in() == ["state", "tuning", "table", "xd", "W", "V", "mode"]
    assert rollout.name_out() == ["x", "u", "state_final"] and rollout.size_in(3) == (3, 11)


def test_missing_compiler_gives_clear_error(tmp_path):
    with pytest.raises(CompilerNotFoundError, match="no C compiler found"):
        build_library(build_dir=tmp_path, settings=CompileSettings(compiler="no-such-compiler-xyz"))
    assert not list(tmp_path.glob("*.so"))


def test_failing_compile_carries_compiler_message(tmp_path):
    bad = tmp_path / "bad.c"
    bad.write_text("int main(void) { return undeclared_symbol; }\n")
    with pytest.raises(CompileError, match="undeclared_symbol"):
        compile_c([bad], tmp_path / "bad.so", shared=True)
    assert not (tmp_path / "bad.so").exists() and not list(tmp_path.glob(".bad.so*"))


def test_a_named_but_missing_compiler_is_an_error_not_a_fallback(tmp_path, monkeypatch):
    from smcimm.sim.compiled.toolchain import find_compiler

    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))  # cc is still on PATH
    with pytest.raises(CompilerNotFoundError, match="no-such-cc"):
        find_compiler(CompileSettings())
