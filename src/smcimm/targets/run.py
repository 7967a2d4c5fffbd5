"""``python -m smcimm target BOARD``: build, run on QEMU, measure, write ``target-PRECISION.json``."""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from smcimm.io.generated_manifest import load_manifest
from smcimm.io.output_paths import write_file_atomically
from smcimm.targets import build, qemu, stack
from smcimm.targets.boards import BOARDS, Board

__all__ = ["measure_target", "target_json_name", "write_target_json", "MIN_ACCURACY_STEPS"]

MIN_ACCURACY_STEPS = 2000
_KINDS = ("smc_imm_valid", "smc_imm_held", "smc")
_STEP_ENTRIES = ("imm_step", "smc_step")  # after the API's prefix


def _choose_api(board: Board, precision: str | None) -> build.ApiFiles:
    """The API of ``precision``; by default the board's, else double when the tree has no single API."""
    if precision is not None:
        api = build.api_files(precision)
        if api is None:
            raise build.TargetError(
                f"{build.GENERATED_DIR}: no {precision}-precision embedded API; run python -m codegen"
            )
        return api
    api = build.api_files(board.precision) or build.api_files("double")
    if api is None:
        raise build.TargetError(
            f"{build.GENERATED_DIR}: no embedded API (smcimm_embedded.c); run python -m codegen"
        )
    return api


def _symbols(tools: dict[str, str], elf: Path) -> dict[str, tuple[int, int]]:
    nm = Path(tools["arm-none-eabi-objdump"]).with_name("arm-none-eabi-nm")
    out = subprocess.run([str(nm), "-S", str(elf)], capture_output=True, text=True, check=True).stdout
    symbols = {}
    for line in out.splitlines():
        fields = line.split()
        if len(fields) == 4:
            symbols[fields[3]] = (int(fields[0], 16) & ~1, int(fields[1], 16))
    return symbols


def _instruction_counts(board, tools, elf, work, api, n_modes) -> tuple[dict, dict]:
    log = work / "trace.log"
    stdout = qemu.run_qemu(board, elf, trace_log=log)
    kinds = qemu.parse_driver_output(stdout, api.real, n_modes)["marks"]
    counts = qemu.count_marked_instructions(log, _symbols(tools, elf))
    log.unlink()
    if len(counts) != len(kinds):
        raise build.TargetError(f"trace of {elf.name}: {len(counts)} counted steps, {len(kinds)} marked")
    samples = {
        kind: [c for (c, _), k in zip(counts, kinds) if k == kind] for kind in (*_KINDS, "smc_imm_first")
    }
    missing = [kind for kind in _KINDS if not samples[kind]]
    if missing:
        raise build.TargetError(f"trace of {elf.name}: no {', '.join(missing)} step traced")
    worst = {
        kind: max((c for c, k in zip(counts, kinds) if k == kind), key=lambda c: c[0]) for kind in _KINDS
    }
    by_function = {kind: dict(sorted(worst[kind][1].items(), key=lambda item: -item[1])) for kind in _KINDS}
    return {kind: worst[kind][0] for kind in _KINDS}, {"samples": samples, "by_function": by_function}


def _errors(target: dict, host: dict) -> dict:
    if not np.array_equal(target["skipped"], host["skipped"]):
        raise build.TargetError("target and host disagree on which measurements were skipped")
    du, dmu, dsmc = (np.abs(target[k] - host[k]) for k in ("u", "mu", "u_smc"))
    identical = (du == 0) & np.all(dmu == 0, axis=1) & (dsmc == 0)
    return {
        "u": float(du.max()),
        "mu": float(dmu.max()),
        "u_smc": float(dsmc.max()),
        "u_relative": float(du.max() / np.abs(host["u"]).max()),
        "steps": int(len(du)),
        "steps_bitwise_identical": int(identical.sum()),
        "first_differing_step": int(np.argmax(~identical)) if not identical.all() else None,
        "non_finite_u_or_mu": int((~np.isfinite(target["u"])).sum() + (~np.isfinite(target["mu"])).sum()),
        "skipped_measurements": int(target["skipped"].sum()),
        "mode_switches": int((np.diff(target["mode"]) != 0).sum()),
        "u_relative_definition": "max |u_target - u_host| / max |u_host| over the run (SMC-IMM)",
    }


def _stack(tools, elf, work, prefix: str) -> dict:
    su = stack.read_stack_usage(work / "controller.su")
    frames, callees, indirect = stack.disassembly_call_graph(tools["arm-none-eabi-objdump"], elf)
    by_entry, paths = {}, {}
    for entry in (prefix + name for name in _STEP_ENTRIES):
        if entry not in su or entry not in frames:
            raise build.TargetError(f"{elf.name}: no function {entry} (-fstack-usage or disassembly)")
        by_entry[entry], paths[entry] = stack.worst_stack_path(entry, frames, callees, su)
    return {
        "stack_bytes": max(by_entry.values()),
        "stack_bytes_by_entry": by_entry,
        "stack_worst_paths": paths,
        "stack_dynamic_frames": sorted(n for n, (_, q) in su.items() if q != "static"),
        "stack_indirect_calls": sorted(indirect & {n for p in paths.values() for n in p}),
    }


def measure_target(
    name: str,
    opt: str = "-O2",
    steps: int = 2400,
    trace_steps: int = 8,
    precision: str | None = None,
    work: Path | None = None,
) -> dict:
    """Build the embedded API and the driver for ``name``, run it on QEMU and on the host, and measure.

    Parameters
    ----------
    name : str
        A key of :data:`BOARDS`.
    opt : str
        Optimisation flag of every build (``-O2``, ``-O3``, ``-Os``).
    steps : int
        Closed-loop steps of the accuracy run (>= 2000).
    trace_steps : int
        Steps of the traced run (instructions are counted on these; >= 8 covers every kind of step).
    precision : {"single", "double"} or None
        The embedded API to build; None: the board's (:attr:`Board.precision`), double when
        ``generated/`` has no single-precision API.
    work : Path or None
        Parent of the temporary build directory.

    Returns
    -------
    dict
        The content of ``target-PRECISION.json`` (:func:`write_target_json`).
    """
    board = BOARDS[name]
    tools = build.find_toolchain()
    api = _choose_api(board, precision)
    with tempfile.TemporaryDirectory(prefix=f"smcimm-target-{name}-", dir=work) as tmp:
        measured = _build_and_run(board, api, tools, Path(tmp), opt, steps, trace_steps)
    return _result(board, api, tools, opt, measured)


def _build_and_run(board, api, tools, tmp: Path, opt: str, steps: int, trace_steps: int) -> dict:
    n_modes = load_manifest(build.GENERATED_DIR).n_modes
    warnings: list[str] = []
    built = build.cross_build(
        board,
        api,
        tools,
        tmp,
        opt,
        {"accuracy": (steps, False, True), "trace": (trace_steps, True, False)},
        warnings,
    )
    target_run = qemu.parse_driver_output(qemu.run_qemu(board, built["accuracy"]), api.real, n_modes)
    host_exe, host_compiler = build.host_build(api, tmp, steps, opt)
    host_run = qemu.parse_driver_output(build.run_host(host_exe), api.real, n_modes)
    counts, samples = _instruction_counts(board, tools, built["trace"], tmp, api, n_modes)
    sizes = build.object_sizes(tools, built["controller"])
    sizes["controller_undefined_symbols"] = build.undefined_symbols(tools, built["controller"])
    return {
        "target_run": target_run,
        "host_run": host_run,
        "host_compiler": host_compiler,
        "counts": counts,
        "samples": samples,
        "sizes": sizes,
        "stack": _stack(tools, built["accuracy"], tmp, api.prefix),
        "warnings": [line for line in warnings if "warning:" in line],
    }


def _result(board: Board, api: build.ApiFiles, tools: dict[str, str], opt: str, m: dict) -> dict:
    """The content of target-PRECISION.json from the measurements ``m`` of :func:`_build_and_run`."""
    sample_time = load_manifest(build.GENERATED_DIR).sample_time
    step_us = m["counts"]["smc_imm_valid"] / board.clock_hz * 1e6
    return {
        "target": board.name,
        "machine": f"qemu-system-arm -M {board.machine}",
        "precision": api.precision,
        "compiler": build.compiler_version(tools["arm-none-eabi-gcc"]),
        "compiler_flags": build.target_flags(board, opt),
        "link_flags": ["--specs=rdimon.specs", "-nostartfiles", "-T", board.linker_script, "-lm"],
        "sources": build.generated_sources(board, api, tools, opt),
        "controller_warnings": m["warnings"],
        "instructions_per_step": m["counts"],
        "instructions_per_step_samples": m["samples"]["samples"],
        "instructions_by_function": m["samples"]["by_function"],
        "instruction_counting": qemu.COUNTING_METHOD,
        **m["sizes"],
        "sizes_of": f"{api.source.name} compiled alone (arm-none-eabi-size; libm and libgcc not included)",
        **m["stack"],
        "stack_bytes_painted": m["target_run"]["stack"],
        "stack_method": "worst call path from each step entry: -fstack-usage frames of the controller's "
        "functions, pushes and sub sp of the library functions' disassembly; painted: "
        "deepest word written over the accuracy run",
        "max_abs_error_vs_host": _errors(m["target_run"], m["host_run"]),
        "host_reference": f"the same driver and controller compiled with {m['host_compiler']} {opt} "
        f"{' '.join(build.HOST_FLAGS)} -lm "
        f"({build.compiler_version(m['host_compiler'])})",
        "clock_hz": board.clock_hz,
        "step_us_at_clock": step_us,
        "step_time_assumption": "one instruction per cycle at clock_hz (instructions_per_step.smc_imm_valid)",
        "sample_time_s": sample_time,
        "budget_fraction": step_us * 1e-6 / sample_time,
    }


def target_json_name(precision: str) -> str:
    """File name of a target run's measurements: ``target-single.json`` or ``target-double.json``, so
    that the runs of both embedded APIs on one board sit side by side in its directory."""
    return f"target-{precision}.json"


def write_target_json(result: dict, out: Path) -> Path:
    """Write ``out/target-PRECISION.json`` (:func:`target_json_name` of ``result["precision"]``)
    atomically (temp file, then rename, with the umask's permissions); the other precision's file is
    left alone."""
    return write_file_atomically(
        Path(out) / target_json_name(result["precision"]), json.dumps(result, indent=2) + "\n"
    )
