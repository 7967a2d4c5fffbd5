"""Benchmark of the closed loop (plant + SMC-IMM): numpy reference, CasADi VM, compiled rollout, plain C.

``run_bench`` measures, in one run and on the same inputs (the default scenario, seed 0), the time per
closed-loop step of

* ``reference``: :class:`smcimm.simulate.ReferenceBackend` (slow: timed on ``reference_steps``);
* ``casadi_vm``: the CasADi VM evaluating the rollout Function (``smcimm.variants.vm_rollout_function``:
  the closed-loop step for any z, whose two branches are the C code's specialised steps, so the
  same numbers; timed on ``vm_steps``);
* ``compiled_rollout``: :class:`smcimm.compiled.CompiledBackend` through ``casadi.external`` (input
  packing and the outputs returned to numpy included);
* ``plain_c``: a C driver, compiled here, calling the generated closed-loop steps in a loop (one
  translation unit with a private copy of them, and the same test of z choosing the step, as the
  library's rollout has);

the library and the plain C loop with the same compiler settings (default: -O2 and
``smcimm.compiled.toolchain.HOST_FLAGS``, code for this CPU, bit-identical results), and the plain C loop once
more portably (``plain_c_portable``, -O2 only) to show what the host flags buy; and, with valgrind, the
instruction count (callgrind) of one SMC-IMM and one SMC controller step of the embedded API (a driver
calling the step once more vs not, after warm-up steps; binding at load time) at gcc -O2 for baseline
x86-64 (the embedded target) and, on x86-64, for x86-64-v3 (AVX2: the same arithmetic in
three-operand form, bit-identical results).
"""

from __future__ import annotations

import dataclasses
import json
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from smcimm.bench_monte_carlo import format_monte_carlo, format_per_seed, monte_carlo_rows
from smcimm.compiled.toolchain import CompileSettings, compile_c
from smcimm.manifest import check_current, load_manifest
from smcimm.outputs import write_file_atomically

__all__ = ["run_bench", "format_table", "per_seed_row", "format_per_seed", "cpu_runs_x86_64_v3", "X86_64_V3_FLAGS"]

_DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
@PRIVATE_STEP_INCLUDE@
/* NS, NT, NTAB: lengths of the state, tuning and plant-table inputs, passed as -D by the benchmark.
 * usage: driver IN OUT N REPEATS
 * IN = state[NS], tuning[NT], table[NTAB], xd[3 (N+1)], W[3 N], V[3 N], mode[N] (doubles); OUT = u[N] */
int main(int argc, char **argv) {
  long n, k, i, rep, repeats, sizes[7] = {NS, NT, NTAB, 0, 0, 0, 0};
  double *data[7], best = 1e300, buf[2][NS], *x, *u, *mu, *skipped;
  FILE *f;
  const casadi_real *arg[7]; casadi_real *res[5]; casadi_real w[16]; casadi_int iw[16];
  if (argc != 5) return 2;
  n = atol(argv[3]); repeats = atol(argv[4]);
  sizes[3] = 3 * (n + 1); sizes[4] = sizes[5] = 3 * n; sizes[6] = n;
  f = fopen(argv[1], "rb"); if (!f) return 3;
  for (i = 0; i < 7; ++i) {
    data[i] = malloc(sizeof(double) * sizes[i]);
    if (!data[i] || fread(data[i], sizeof(double), sizes[i], f) != (size_t)sizes[i]) return 4;
  }
  fclose(f);
  x = malloc(sizeof(double) * 3 * n); u = malloc(sizeof(double) * n);
  mu = malloc(sizeof(double) * 3 * n); skipped = malloc(sizeof(double) * n);
  for (rep = 0; rep < repeats; ++rep) {
    struct timespec t0, t1; double dt;
    for (i = 0; i < NS; ++i) buf[0][i] = data[0][i];
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (k = 0; k < n; ++k) {
      arg[0] = buf[k & 1]; arg[1] = data[3] + 3 * k; arg[2] = data[3] + 3 * (k + 1);
      arg[3] = data[4] + 3 * k; arg[4] = data[5] + 3 * k; arg[5] = data[1];
      arg[6] = data[2] + 15 * (int)data[6][k];
      res[0] = buf[(k + 1) & 1]; res[1] = x + 3 * k; res[2] = u + k; res[3] = mu + 3 * k; res[4] = skipped + k;
      if (k) {
        /* the rollout loop's test of z = x + V (codegen.cgen) */
        const double limit = arg[5][SMCIMM_Z_LIMIT], *x0 = arg[0] + SMCIMM_X, *v = arg[4];
        if (fabs(x0[0] + v[0]) <= limit && fabs(x0[1] + v[1]) <= limit && fabs(x0[2] + v[2]) <= limit
            ? smc_imm_cl_step_valid(arg, res, iw, w, 0) : smc_imm_cl_step_held(arg, res, iw, w, 0))
          return 5;
      } else if (smc_imm_cl_first(arg, res, iw, w, 0)) {
        return 5;
      }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    dt = (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec);
    if (dt < best) best = dt;
  }
  f = fopen(argv[2], "wb"); if (!f) return 6;
  if (fwrite(u, sizeof(double), n, f) != (size_t)n) return 7;
  fclose(f);
  printf("%.9e\n", best / n);
  return 0;
}
"""

_COUNT_DRIVER = r"""
#include <stdio.h>
#include <string.h>
#include "smcimm_embedded.h"
/* usage: count imm|held|smc 0|1 -- two warm-up steps, then one more step if the second argument is 1;
 * "held": SMC-IMM with z_0 beyond z_limit after the first step (the prediction-only step). The loop
 * body is the same instructions in every mode, so only the step differs between the counts. */
int main(int argc, char **argv) {
  smcimm_tuning t; smcimm_imm_state imm; smcimm_smc_state smc; smcimm_output out;
  double x0[3] = {0.0717, 0.0785, 0.0}, P0[9] = {1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6};
  double mu0[SMCIMM_N_MODES] = {1.0}, z[3] = {0.0716, 0.0790, 2.6}, xd[3] = {0.0718, 0.0785, -0.004};
  double xd_next[3] = {0.07181, 0.07849, -0.0041};
  int k, steps, use_imm, held;
  double *bump, increment;
  if (argc != 3) return 2;
  use_imm = strcmp(argv[1], "smc") != 0;
  held = strcmp(argv[1], "held") == 0;
  bump = held ? &z[0] : &z[2];
  increment = held ? 1e7 : 0.01;
  steps = 2 + (argv[2][0] == '1');
  smcimm_default_tuning(&t);
  if (smcimm_imm_init(&imm, &t, x0, P0, mu0) || smcimm_smc_init(&smc, &t, x0)) return 3;
  for (k = 0; k < steps; ++k) {
    if (use_imm ? smcimm_imm_step(&imm, z, xd, xd_next, &out) : smcimm_smc_step(&smc, z, xd, xd_next, &out))
      return 4;
    *bump += increment;
  }
  return 0;
}
"""


def _inputs(steps: int, seed: int):
    from smcimm.scenario import load_scenario
    from smcimm.simulate import controller_setup, rollout_inputs

    scenario = load_scenario()
    if scenario.time.steps < steps:
        scenario = dataclasses.replace(scenario, time=dataclasses.replace(scenario.time, steps=steps))
    inputs = rollout_inputs(scenario, seed)
    return _truncate(inputs, steps), controller_setup(scenario)


def _truncate(inputs, n: int):
    return dataclasses.replace(inputs, desired=inputs.desired[:n + 1], process_noise=inputs.process_noise[:n],
                               measurement_noise=inputs.measurement_noise[:n], mode_index=inputs.mode_index[:n])


def _best_time(function, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return best


def _rollout_arrays(inputs, models) -> tuple[list[np.ndarray], int]:
    """The rollouts' inputs (state, tuning, table, xd, W, V, mode) as float arrays, and r."""
    from smcimm.compiled.rollout import ImmInit, Tuning, closed_loop_state, rollout_arrays

    manifest = load_manifest()
    imm = ImmInit(inputs.initial_estimate, models.initial_covariance, models.mode_probabilities0)
    sequences = rollout_arrays(inputs.desired, inputs.process_noise, inputs.measurement_noise, inputs.mode_index,
                               manifest.n_modes)
    return [closed_loop_state(manifest, "smc_imm", inputs.initial_state, imm),
            Tuning.from_setup(models).vector(manifest), inputs.plant_coefficients.ravel(), *sequences], manifest.n_modes


def _vm_seconds(inputs, models, n: int, repeats: int) -> float:
    from smcimm.variants import vm_rollout_function   # the CasADi graph: built by the generator

    arrays, _ = _rollout_arrays(_truncate(inputs, n), models)
    args = [*arrays[:3], *(a.T for a in arrays[3:6]), arrays[6][None, :]]
    function = vm_rollout_function(models.generated_dir, "smc_imm", n)
    return _best_time(lambda: [np.array(v) for v in function(*args)], repeats) / n


def _plain_c_seconds(inputs, models, library_sources: Path, work: Path, repeats: int, settings):
    manifest = load_manifest()
    arrays, _ = _rollout_arrays(inputs, models)
    np.concatenate([a.ravel() for a in arrays]).tofile(work / "in.bin")
    # The generated steps as the rollout library uses them: a private copy, inlined into the loop.
    (work / "driver.c").write_text(_DRIVER.replace("@PRIVATE_STEP_INCLUDE@",
                                                   f'#include "{manifest.private_step_header}"'))
    sizes = [f"-DNS={arrays[0].size}", f"-DNT={arrays[1].size}", f"-DNTAB={arrays[2].size}",
             f"-DSMCIMM_X={manifest.state_layout('smc_imm')['x'].start}",
             f"-DSMCIMM_Z_LIMIT={manifest.tuning_layout['z_limit'].start}"]
    exe = compile_c([work / "driver.c"], work / "driver",
                    flags=["-std=c99", *sizes], include_dirs=[library_sources], settings=settings)
    n = len(arrays[6])
    result = subprocess.run([str(exe), str(work / "in.bin"), str(work / "out.bin"), str(n), str(repeats)],
                            capture_output=True, text=True, check=True, timeout=600)
    return float(result.stdout.strip()), np.fromfile(work / "out.bin")


def _callgrind(exe: Path, args: list[str]) -> int:
    result = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", str(exe), *args],
                            capture_output=True, text=True, timeout=600)
    if result.returncode != 0:
        raise RuntimeError(f"valgrind failed: {result.stderr[-500:]}")
    match = re.search(r"(?:Collected|I\s+refs)\s*:\s*([\d,]+)", result.stderr)
    if match is None:
        raise RuntimeError(f"no instruction count in valgrind output: {result.stderr[-500:]}")
    return int(match.group(1).replace(",", ""))


def _instruction_counts(sources: Path, work: Path, settings) -> dict[str, int] | None:
    if shutil.which("valgrind") is None:
        return None
    (work / "count.c").write_text(_COUNT_DRIVER)
    exe = compile_c([work / "count.c", sources / "smcimm_embedded.c"], work / "count",
                    flags=["-std=c99", "-Wl,-z,now"], include_dirs=[sources], settings=settings)
    return {key: _callgrind(exe, [arg, "1"]) - _callgrind(exe, [arg, "0"])
            for key, arg in (("smc_imm", "imm"), ("smc_imm_held", "held"), ("smc", "smc"))}


#: /proc/cpuinfo flags of the x86-64-v3 level (AVX2, FMA, BMI1/2, F16C, LZCNT, MOVBE, XSAVE).
X86_64_V3_FLAGS = frozenset({"avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave"})


def cpu_runs_x86_64_v3(cpuinfo: str | Path = "/proc/cpuinfo") -> bool:
    """True on an x86-64 CPU whose flags include every x86-64-v3 feature (a -march=x86-64-v3 binary
    would die of SIGILL elsewhere)."""
    if platform.machine() != "x86_64":
        return False
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return False
    flags = re.search(r"^flags\s*:(.*)$", text, flags=re.M)
    return flags is not None and X86_64_V3_FLAGS <= set(flags.group(1).split())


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


def run_bench(steps: int = 80_000, out_dir: str | Path = "results", *, reference_steps: int = 2_000,
              vm_steps: int = 2_000, repeats: int = 5, seed: int = 0,
              settings: CompileSettings = CompileSettings.host(), command: str = "smcimm.bench.run_bench",
              progress: bool = True, precision: str = "double", sweep_seeds: int = 0,
              main_job_seeds: int = 20, main_job_scenario: str | Path | None = None, runs: int = 1) -> dict:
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
        :mod:`smcimm.compiled.single`), timed in the same run as the double one (``single_rollout``).
    sweep_seeds : int
        If positive, also a one-variant sweep of that many seeds on 2 local workers beside its limit
        (:func:`smcimm.sweep_bench.measure_sweep`: ``sweep_runs_per_second``,
        ``sweep_limit_runs_per_second``, where the workers' time went).
    main_job_seeds : int
        ``--seeds`` of the main job timed by :func:`smcimm.bench_main_job.main_job_seconds` (0: not run),
        on ``main_job_scenario`` (default: the job's default scenario).
    runs : int
        Times the Monte Carlo rows (one seed, the sweep, the main job) are measured
        (:func:`smcimm.bench_monte_carlo.monte_carlo_rows`: medians, and ``spread`` over the runs).

    Returns
    -------
    dict
        The content of ``bench.json`` plus ``"table"`` (printable, with the ratios), ``"check"``
        (max |u| difference between the compiled rollout and the plain C loop) and ``"check_portable"``
        (the same between the plain C loops with and without the host flags).
    """
    from smcimm.compiled import CompiledBackend
    from smcimm.provenance import provenance
    from smcimm.scenario import load_scenario
    from smcimm.simulate import ReferenceBackend

    stages = 7 + (precision == "single") + runs
    with tqdm(total=stages, desc="bench", unit="stage", file=sys.stderr, disable=not progress) as bar:
        stage = _stage_reporter(bar)
        inputs, models = _inputs(steps, seed)
        reference_steps, vm_steps = min(reference_steps, steps), min(vm_steps, steps)
        reference_input = _truncate(inputs, reference_steps)
        stage("numpy reference")
        # Best of 3 for the reference too (it is the ratios' numerator: one slow run would flatter them).
        per_step = {"reference": _best_time(lambda: ReferenceBackend().rollout_smc_imm(reference_input, models),
                                            min(repeats, 3)) / reference_steps}
        stage("CasADi VM")
        per_step["casadi_vm"] = _vm_seconds(inputs, models, vm_steps, repeats)
        stage("compiled rollout")
        backend = CompiledBackend(settings)
        compiled = backend.rollout_smc_imm(inputs, models)               # builds/loads the library once
        per_step["compiled_rollout"] = _best_time(lambda: backend.rollout_smc_imm(inputs, models),
                                                  repeats) / steps
        if precision == "single":
            from smcimm.compiled.single import SinglePrecisionBackend

            stage("single-precision rollout")
            single = SinglePrecisionBackend(settings)
            single.rollout_smc_imm(inputs, models)
            per_step["single_rollout"] = _best_time(lambda: single.rollout_smc_imm(inputs, models), repeats) / steps
        with tempfile.TemporaryDirectory(prefix="smcimm-bench-") as tmp:
            stage("plain C")
            sources = _sources()
            per_step["plain_c"], plain = _plain_c_seconds(inputs, models, sources, Path(tmp), repeats, settings)
            portable = plain
            stage("plain C, portable")
            if settings.portable() != settings:
                per_step["plain_c_portable"], portable = _plain_c_seconds(inputs, models, sources, Path(tmp),
                                                                          repeats, settings.portable())
            stage("instruction counts")
            baseline = CompileSettings(compiler=settings.compiler)
            counts = _instruction_counts(sources, Path(tmp), baseline)
            stage("instruction counts, x86-64-v3")
            counts_v3 = (_instruction_counts(sources, Path(tmp), dataclasses.replace(
                baseline, extra_flags=("-march=x86-64-v3",))) if cpu_runs_x86_64_v3() else None)
        monte_carlo = monte_carlo_rows(lambda: per_seed_row(steps, seed, backend, repeats), sweep_seeds=sweep_seeds,
                                       main_job_seeds=main_job_seeds, main_job_scenario=main_job_scenario,
                                       precision=precision, runs=runs, stage=stage)
        stage(None)
    empty = {"smc_imm": None, "smc_imm_held": None, "smc": None}
    result = {"per_step_seconds": per_step, "instructions_per_step": counts or empty,
              "instructions_per_step_x86_64_v3": counts_v3 or empty, "steps": steps,
              "compile_flags": {"library_and_plain_c": list(settings.flags),
                                "plain_c_portable": list(settings.portable().flags),
                                "instructions": list(baseline.flags)},
              "provenance": provenance(load_scenario(), "compiled", command, precision=precision),
              **{key: value for key, value in monte_carlo.items() if key != "per_seed_split"}}
    write_file_atomically(Path(out_dir) / "bench.json", json.dumps(result, indent=2) + "\n")
    check = float(np.max(np.abs(plain - compiled["u"])))
    check_portable = float(np.max(np.abs(portable - plain)))
    return {**result, "check": check, "check_portable": check_portable,
            "table": format_table({**result, "per_seed_split": monte_carlo["per_seed_split"]}, reference_steps,
                                  vm_steps)}


def format_table(result: dict, reference_steps: int | None = None, vm_steps: int | None = None) -> str:
    """The benchmark as a printable table with the ratios and the speed targets."""
    t = result["per_step_seconds"]
    rows = [("reference (numpy)", "reference", reference_steps), ("CasADi VM", "casadi_vm", vm_steps),
            ("compiled rollout", "compiled_rollout", result["steps"]), ("plain C loop", "plain_c", result["steps"])]
    if "plain_c_portable" in t:
        rows.append(("plain C, portable", "plain_c_portable", result["steps"]))
    if "single_rollout" in t:
        rows.append(("single rollout", "single_rollout", result["steps"]))
    lines = [f"closed-loop step (plant + SMC-IMM), time per step; compiled/plain C over N = {result['steps']}",
             f"{'backend':<20}{'steps':>8}{'us/step':>12}{'reference/x':>14}{'x/plain C':>12}"]
    for label, key, n in rows:
        lines.append(f"{label:<20}{(n or result['steps']):>8}{t[key] * 1e6:>12.3f}"
                     f"{t['reference'] / t[key]:>13.1f}x{t[key] / t['plain_c']:>11.2f}x")
    speedup, overhead = t["reference"] / t["compiled_rollout"], t["compiled_rollout"] / t["plain_c"]
    counts = result["instructions_per_step"]
    lines.append(f"target: compiled >= 500x reference: {speedup:.0f}x ({'met' if speedup >= 500 else 'MISSED'})")
    lines.append(f"target: compiled <= 1.5x plain C: {overhead:.2f}x ({'met' if overhead <= 1.5 else 'MISSED'})")
    if "single_rollout" in t:
        lines.append(f"single-precision rollout (float32 embedded API, double plant) / compiled double rollout: "
                     f"{t['single_rollout'] / t['compiled_rollout']:.2f}x")
    flags = result.get("compile_flags", {})
    if flags:
        lines.append(f"library and plain C loop: {' '.join(flags['library_and_plain_c'])}; portable: "
                     f"{' '.join(flags['plain_c_portable'])}")
    if counts.get("smc_imm") is not None:
        ok = "met" if counts["smc_imm"] <= 2000 else "MISSED"
        lines.append(f"instructions per controller step (callgrind, gcc -O2, baseline x86-64, embedded API): "
                     f"SMC-IMM {counts['smc_imm']:,} (target <= 2,000: {ok}; with a held measurement "
                     f"{counts['smc_imm_held']:,}), SMC {counts['smc']:,}")
        v3 = result.get("instructions_per_step_x86_64_v3", {})
        if v3.get("smc_imm") is not None:
            lines.append(f"  the same at -O2 -march=x86-64-v3 (AVX2, same arithmetic): SMC-IMM {v3['smc_imm']:,} "
                         f"(held {v3['smc_imm_held']:,}), SMC {v3['smc']:,}")
    else:
        lines.append("instructions per controller step: valgrind not installed")
    return "\n".join(lines + format_monte_carlo(result))


def per_seed_row(steps: int, seed: int, backend, repeats: int = 5) -> dict:
    """One seed's cost against its intrinsic work, measured in the same run.

    ``per_seed_seconds``: best of ``repeats`` of ``simulate()`` (SMC and SMC-IMM, compiled ``backend``)
    plus ``seed_metrics`` as the main job computes them (sliding audit included), on the default
    scenario cut or extended to ``steps``. ``per_seed_c_seconds``: best of ``repeats`` of the same seed's
    two noise draws (``standard_normal((N, 3))`` twice) plus its two C rollouts (the chunk calls alone,
    on inputs and outputs prepared beforehand). Returned with ``"per_seed_split"`` (seconds of the
    parts: draws, C rollouts, simulate, metrics), which stays out of ``bench.json``.
    """
    from smcimm.compiled.rollout import ClosedLoopStream, ImmInit, Tuning, chunk_calls
    from smcimm.metrics import seed_metrics
    from smcimm.scenario import load_scenario
    from smcimm.simulate import controller_setup, rollout_inputs, simulate

    scenario = load_scenario()
    scenario = dataclasses.replace(scenario, time=dataclasses.replace(scenario.time, steps=steps))
    setup, names = controller_setup(scenario), scenario.matrices.mode_names
    inputs = rollout_inputs(scenario, seed)
    imm = ImmInit(inputs.initial_estimate, setup.initial_covariance, setup.mode_probabilities0)
    calls = [chunk_calls(ClosedLoopStream(controller, inputs.plant_coefficients, inputs.initial_state, imm,
                                          Tuning.from_setup(setup), setup.generated_dir,
                                          backend.library(setup.generated_dir)),
                         inputs.desired, inputs.process_noise, inputs.measurement_noise, inputs.mode_index)
             for controller in ("smc", "smc_imm")]

    def draws():
        rng = np.random.default_rng(seed)
        rng.standard_normal((steps, 3))
        rng.standard_normal((steps, 3))

    def rollouts():
        for call in calls:
            call()

    timeseries = simulate(scenario, seed, backend, setup)                  # warm: library loaded
    split = {"draws": _best_time(draws, repeats), "c_rollouts": _best_time(rollouts, repeats),
             "simulate": _best_time(lambda: simulate(scenario, seed, backend, setup), repeats),
             "metrics": _best_time(lambda: seed_metrics(timeseries, seed, names), repeats)}
    total = _best_time(lambda: seed_metrics(simulate(scenario, seed, backend, setup), seed, names), repeats)
    return {"per_seed_seconds": total, "per_seed_c_seconds": split["draws"] + split["c_rollouts"],
            "per_seed_split": split}
