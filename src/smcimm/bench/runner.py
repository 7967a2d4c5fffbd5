"""Benchmark of the closed loop (plant + SMC-IMM): numpy reference, CasADi VM, compiled rollout, plain C.

``run_bench`` measures, in one run and on the same inputs (the default scenario, seed 0), the time per
closed-loop step of

* ``reference``: :class:`smcimm.sim.simulate.ReferenceBackend` (slow: timed on ``reference_steps``);
* ``casadi_vm``: the CasADi VM evaluating the rollout Function
  (``smcimm.sim.variant_trees.vm_rollout_function``:
  the closed-loop step for any z, whose two branches are the C code's specialised steps, so the
  same numbers; timed on ``vm_steps``);
* ``compiled_rollout``: :class:`smcimm.sim.compiled.CompiledBackend` through ``casadi.external`` (input
  packing and the outputs returned to numpy included);
* ``plain_c``: a C driver, compiled here, calling the generated closed-loop steps in a loop (one
  translation unit with a private copy of them, and the same test of z choosing the step, as the
  library's rollout has);

the library and the plain C loop with the same compiler settings (default: -O2 and
``smcimm.sim.compiled.toolchain.HOST_FLAGS``, code for this CPU, bit-identical results), and the plain C loop
once more portably (``plain_c_portable``, -O2 only) to show what the host flags buy; and, with valgrind, the
instruction count (callgrind) of one SMC-IMM and one SMC controller step of the embedded API (a driver calling
the step once more vs not, after warm-up steps; binding at load time) at gcc -O2 for baseline x86-64 (the
embedded target) and, on x86-64, for x86-64-v3 (AVX2: the same arithmetic in three-operand form, bit-identical
results).
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from smcimm.bench.counts import cpu_runs_x86_64_v3, instruction_counts
from smcimm.bench.monte_carlo import format_monte_carlo, monte_carlo_rows
from smcimm.bench.per_seed import best_time, per_seed_row
from smcimm.io.generated_manifest import check_current, load_manifest
from smcimm.io.output_paths import write_file_atomically
from smcimm.io.provenance import provenance
from smcimm.sim.compiled import CompiledBackend
from smcimm.sim.compiled.rollout import ImmInit, Tuning, closed_loop_state, rollout_arrays
from smcimm.sim.compiled.single import SinglePrecisionBackend
from smcimm.sim.compiled.toolchain import CompileSettings, compile_c
from smcimm.sim.scenario import load_scenario
from smcimm.sim.simulate import ReferenceBackend, controller_setup, rollout_inputs
from smcimm.sim.variant_trees import vm_rollout_function

__all__ = ["run_bench", "format_table"]

#: The plain C loop (``c/plain_loop.c``).
PLAIN_LOOP_SOURCE = Path(__file__).resolve().parent / "c" / "plain_loop.c"


def _inputs(steps: int, seed: int):
    scenario = load_scenario()
    if scenario.time.steps < steps:
        scenario = dataclasses.replace(scenario, time=dataclasses.replace(scenario.time, steps=steps))
    inputs = rollout_inputs(scenario, seed)
    return _truncate(inputs, steps), controller_setup(scenario)


def _truncate(inputs, n: int):
    return dataclasses.replace(
        inputs,
        desired=inputs.desired[: n + 1],
        process_noise=inputs.process_noise[:n],
        measurement_noise=inputs.measurement_noise[:n],
        mode_index=inputs.mode_index[:n],
    )


def _rollout_arrays(inputs, models) -> tuple[list[np.ndarray], int]:
    """The rollouts' inputs (state, tuning, table, xd, W, V, mode) as float arrays, and r."""
    manifest = load_manifest()
    imm = ImmInit(inputs.initial_estimate, models.initial_covariance, models.mode_probabilities0)
    sequences = rollout_arrays(
        inputs.desired, inputs.process_noise, inputs.measurement_noise, inputs.mode_index, manifest.n_modes
    )
    return [
        closed_loop_state(manifest, "smc_imm", inputs.initial_state, imm),
        Tuning.from_setup(models).vector(manifest),
        inputs.plant_coefficients.ravel(),
        *sequences,
    ], manifest.n_modes


def _vm_seconds(inputs, models, n: int, repeats: int) -> float:
    arrays, _ = _rollout_arrays(_truncate(inputs, n), models)
    args = [*arrays[:3], *(a.T for a in arrays[3:6]), arrays[6][None, :]]
    function = vm_rollout_function(models.generated_dir, "smc_imm", n)
    return best_time(lambda: [np.array(v) for v in function(*args)], repeats) / n


def _plain_c_seconds(inputs, models, library_sources: Path, work: Path, repeats: int, settings):
    manifest = load_manifest()
    arrays, _ = _rollout_arrays(inputs, models)
    np.concatenate([a.ravel() for a in arrays]).tofile(work / "in.bin")
    # The generated steps as the rollout library uses them: a private copy, inlined into the loop.
    sizes = [
        f"-DNS={arrays[0].size}",
        f"-DNT={arrays[1].size}",
        f"-DNTAB={arrays[2].size}",
        f"-DSMCIMM_X={manifest.state_layout('smc_imm')['x'].start}",
        f"-DSMCIMM_Z_LIMIT={manifest.tuning_layout['z_limit'].start}",
    ]
    exe = compile_c(
        [PLAIN_LOOP_SOURCE],
        work / "driver",
        flags=["-std=c99", f'-DSMCIMM_PRIVATE_STEP_HEADER="{manifest.private_step_header}"', *sizes],
        include_dirs=[library_sources],
        settings=settings,
    )
    n = len(arrays[6])
    result = subprocess.run(
        [str(exe), str(work / "in.bin"), str(work / "out.bin"), str(n), str(repeats)],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    return float(result.stdout.strip()), np.fromfile(work / "out.bin")


def _sources() -> Path:
    """The generated tree, checked current (a stale one cannot mislead: it is an error)."""
    manifest = load_manifest()
    check_current(manifest)
    return manifest.directory


def _stage_reporter(bar):
    """``stage(name)``: count the previous stage done and show ``name`` as the current one."""
    started = [False]

    def stage(name: str | None) -> None:
        if started[0]:
            bar.update(1)
        started[0] = True
        if name is not None:
            bar.set_postfix_str(name)

    return stage


def run_bench(
    steps: int = 80_000,
    out_dir: str | Path = "results",
    *,
    reference_steps: int = 2_000,
    vm_steps: int = 2_000,
    repeats: int = 5,
    seed: int = 0,
    settings: CompileSettings = CompileSettings.host(),
    command: str = "smcimm.bench.runner.run_bench",
    progress: bool = True,
    precision: str = "double",
    sweep_seeds: int = 0,
    main_job_seeds: int = 20,
    main_job_scenario: str | Path | None = None,
    runs: int = 1,
) -> dict:
    """Measure per-step times and instruction counts; write ``out_dir/bench.json``.

    Parameters
    ----------
    steps : int
        N of the compiled and plain-C runs (default: the paper's 80,000 steps).
    out_dir : str or Path
    reference_steps, vm_steps : int
        Horizons of the slow numpy reference and CasADi VM runs (capped at ``steps``).
    repeats : int
        Best of ``repeats`` runs is reported.
    seed : int
    settings : CompileSettings
        Of the library and the plain C loop (default: -O2 with the host flags). The instruction counts
        always use -O2 without them (and with ``-march=x86-64-v3``).
    command : str
        The command line, recorded in the result's ``provenance``.
    progress : bool
        Show a progress bar of the stages on stderr.
    precision : {"double", "single"}
        ``"single"`` adds the single-precision rollout (the float32 embedded API in the loop,
        :mod:`smcimm.sim.compiled.single`), timed in the same run as the double one (``single_rollout``).
    sweep_seeds : int
        If positive, also a one-variant sweep of that many seeds on 2 local workers beside its limit
        (:func:`smcimm.bench.sweep.measure_sweep`: ``sweep_runs_per_second``,
        ``sweep_limit_runs_per_second``, where the workers' time went).
    main_job_seeds : int
        ``--seeds`` of the main job timed by :func:`smcimm.bench.main_job.main_job_seconds` (0: not run),
        on ``main_job_scenario`` (default: the job's default scenario).
    runs : int
        Times the Monte Carlo rows (one seed, the sweep, the main job) are measured
        (:func:`smcimm.bench.monte_carlo.monte_carlo_rows`: medians, and ``spread`` over the runs).

    Returns
    -------
    dict
        The content of ``bench.json`` plus ``"table"`` (printable, with the ratios), ``"check"``
        (max |u| difference between the compiled rollout and the plain C loop) and ``"check_portable"``
        (the same between the plain C loops with and without the host flags).
    """
    stages = 7 + (precision == "single") + runs
    with tqdm(total=stages, desc="bench", unit="stage", file=sys.stderr, disable=not progress) as bar:
        stage = _stage_reporter(bar)
        inputs, models = _inputs(steps, seed)
        reference_steps, vm_steps = min(reference_steps, steps), min(vm_steps, steps)
        per_step, backend, compiled = _backend_times(
            inputs, models, settings, reference_steps, vm_steps, repeats, precision, stage
        )
        c_rows = _c_times(inputs, models, settings, repeats, stage)
        per_step.update(c_rows["per_step"])
        monte_carlo = monte_carlo_rows(
            lambda: per_seed_row(steps, seed, backend, repeats),
            sweep_seeds=sweep_seeds,
            main_job_seeds=main_job_seeds,
            main_job_scenario=main_job_scenario,
            precision=precision,
            runs=runs,
            stage=stage,
        )
        stage(None)
    empty = {"smc_imm": None, "smc_imm_held": None, "smc": None}
    result = {
        "per_step_seconds": per_step,
        "instructions_per_step": c_rows["counts"] or empty,
        "instructions_per_step_x86_64_v3": c_rows["counts_v3"] or empty,
        "steps": steps,
        "compile_flags": {
            "library_and_plain_c": list(settings.flags),
            "plain_c_portable": list(settings.portable().flags),
            "instructions": list(c_rows["count_settings"].flags),
        },
        "provenance": provenance(load_scenario(), "compiled", command, precision=precision),
        **{key: value for key, value in monte_carlo.items() if key != "per_seed_split"},
    }
    write_file_atomically(Path(out_dir) / "bench.json", json.dumps(result, indent=2) + "\n")
    check = float(np.max(np.abs(c_rows["plain"] - compiled["u"])))
    check_portable = float(np.max(np.abs(c_rows["portable"] - c_rows["plain"])))
    return {
        **result,
        "check": check,
        "check_portable": check_portable,
        "table": format_table(
            {**result, "per_seed_split": monte_carlo["per_seed_split"]}, reference_steps, vm_steps
        ),
    }


def _backend_times(
    inputs, models, settings, reference_steps: int, vm_steps: int, repeats: int, precision: str, stage
) -> tuple[dict, object, dict]:
    """Seconds per step of the numpy reference, the CasADi VM, the compiled rollout (and the single one);
    with the compiled backend and its SMC-IMM rollout's outputs."""
    steps = len(inputs.mode_index)
    reference_input = _truncate(inputs, reference_steps)
    stage("numpy reference")
    # Best of 3 for the reference too (it is the ratios' numerator: one slow run would flatter them).
    per_step = {
        "reference": best_time(
            lambda: ReferenceBackend().rollout_smc_imm(reference_input, models), min(repeats, 3)
        )
        / reference_steps
    }
    stage("CasADi VM")
    per_step["casadi_vm"] = _vm_seconds(inputs, models, vm_steps, repeats)
    stage("compiled rollout")
    backend = CompiledBackend(settings)
    compiled = backend.rollout_smc_imm(inputs, models)  # builds/loads the library once
    per_step["compiled_rollout"] = best_time(lambda: backend.rollout_smc_imm(inputs, models), repeats) / steps
    if precision == "single":
        stage("single-precision rollout")
        single = SinglePrecisionBackend(settings)
        single.rollout_smc_imm(inputs, models)
        per_step["single_rollout"] = (
            best_time(lambda: single.rollout_smc_imm(inputs, models), repeats) / steps
        )
    return per_step, backend, compiled


def _c_times(inputs, models, settings, repeats: int, stage) -> dict:
    """The plain C loop with ``settings`` and portably (seconds per step, its u), and the callgrind
    instruction counts at -O2 (baseline x86-64, and x86-64-v3 where the CPU runs it)."""
    with tempfile.TemporaryDirectory(prefix="smcimm-bench-") as tmp:
        stage("plain C")
        sources = _sources()
        per_step = {}
        per_step["plain_c"], plain = _plain_c_seconds(inputs, models, sources, Path(tmp), repeats, settings)
        portable = plain
        stage("plain C, portable")
        if settings.portable() != settings:
            per_step["plain_c_portable"], portable = _plain_c_seconds(
                inputs, models, sources, Path(tmp), repeats, settings.portable()
            )
        stage("instruction counts")
        baseline = CompileSettings(compiler=settings.compiler)
        counts = instruction_counts(sources, Path(tmp), baseline)
        stage("instruction counts, x86-64-v3")
        counts_v3 = (
            instruction_counts(
                sources, Path(tmp), dataclasses.replace(baseline, extra_flags=("-march=x86-64-v3",))
            )
            if cpu_runs_x86_64_v3()
            else None
        )
    return {
        "per_step": per_step,
        "plain": plain,
        "portable": portable,
        "counts": counts,
        "counts_v3": counts_v3,
        "count_settings": baseline,
    }


def format_table(result: dict, reference_steps: int | None = None, vm_steps: int | None = None) -> str:
    """The benchmark as a printable table with the ratios and the speed targets."""
    t = result["per_step_seconds"]
    rows = [
        ("reference (numpy)", "reference", reference_steps),
        ("CasADi VM", "casadi_vm", vm_steps),
        ("compiled rollout", "compiled_rollout", result["steps"]),
        ("plain C loop", "plain_c", result["steps"]),
    ]
    if "plain_c_portable" in t:
        rows.append(("plain C, portable", "plain_c_portable", result["steps"]))
    if "single_rollout" in t:
        rows.append(("single rollout", "single_rollout", result["steps"]))
    lines = [
        f"closed-loop step (plant + SMC-IMM), time per step; compiled/plain C over N = {result['steps']}",
        f"{'backend':<20}{'steps':>8}{'us/step':>12}{'reference/x':>14}{'x/plain C':>12}",
    ]
    for label, key, n in rows:
        lines.append(
            f"{label:<20}{(n or result['steps']):>8}{t[key] * 1e6:>12.3f}"
            f"{t['reference'] / t[key]:>13.1f}x{t[key] / t['plain_c']:>11.2f}x"
        )
    speedup, overhead = t["reference"] / t["compiled_rollout"], t["compiled_rollout"] / t["plain_c"]
    counts = result["instructions_per_step"]
    lines.append(
        f"target: compiled >= 500x reference: {speedup:.0f}x ({'met' if speedup >= 500 else 'MISSED'})"
    )
    lines.append(
        f"target: compiled <= 1.5x plain C: {overhead:.2f}x ({'met' if overhead <= 1.5 else 'MISSED'})"
    )
    if "single_rollout" in t:
        lines.append(
            f"single-precision rollout (float32 embedded API, double plant) / compiled double rollout: "
            f"{t['single_rollout'] / t['compiled_rollout']:.2f}x"
        )
    flags = result.get("compile_flags", {})
    if flags:
        lines.append(
            f"library and plain C loop: {' '.join(flags['library_and_plain_c'])}; portable: "
            f"{' '.join(flags['plain_c_portable'])}"
        )
    if counts.get("smc_imm") is not None:
        ok = "met" if counts["smc_imm"] <= 2000 else "MISSED"
        lines.append(
            f"instructions per controller step (callgrind, gcc -O2, baseline x86-64, embedded API): "
            f"SMC-IMM {counts['smc_imm']:,} (target <= 2,000: {ok}; with a held measurement "
            f"{counts['smc_imm_held']:,}), SMC {counts['smc']:,}"
        )
        v3 = result.get("instructions_per_step_x86_64_v3", {})
        if v3.get("smc_imm") is not None:
            lines.append(
                f"  the same at -O2 -march=x86-64-v3 (AVX2, same arithmetic): SMC-IMM {v3['smc_imm']:,} "
                f"(held {v3['smc_imm_held']:,}), SMC {v3['smc']:,}"
            )
    else:
        lines.append("instructions per controller step: valgrind not installed")
    return "\n".join(lines + format_monte_carlo(result))
