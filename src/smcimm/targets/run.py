"""``python -m smcimm target BOARD``: build, run on QEMU, measure, write ``target-BOARD-PRECISION.json``."""

from __future__ import annotations

import json
import re
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from smcimm.io.generated_manifest import load_manifest
from smcimm.io.output_paths import write_file_atomically
from smcimm.targets import build, qemu, stack, timing
from smcimm.targets.boards import BOARDS, Board

__all__ = [
    "measure_target",
    "cycle_readings",
    "step_statistics",
    "timing_model",
    "target_json_name",
    "write_target_json",
    "MIN_ACCURACY_STEPS",
    "SOFTWARE_DOUBLE_TRACE_STEPS",
]

MIN_ACCURACY_STEPS = 2000
_KINDS = ("smc_imm_valid", "smc_imm_held", "smc")
_STEP_ENTRIES = ("imm_step", "smc_step")  # after the API's prefix
#: Steps traced by default when the double API runs in software (about 77,000 instructions per step,
#: each step its own path through the library's soft-float routines: the trace and the cycle model of
#: a whole run take tens of minutes there, for a build that does not fit the sample period anyway).
SOFTWARE_DOUBLE_TRACE_STEPS = 24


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


_BRANCH_TO_SYMBOL = re.compile(r"^\s*[0-9a-f]+:\s+(?:b|bl|blx|cbz|cbnz)\S*\s.*<([^>+]+)>\s*$")
_FUNCTION_HEAD = re.compile(r"^[0-9a-f]+ <([^>]+)>:$")


def _step_closure(tools, elf: Path, entries: list[str]) -> set[str]:
    """``entries`` and every function they reach by a call or a branch (conditional ones too) to a
    function's start, from the ELF's disassembly."""
    text = subprocess.run(
        [tools["arm-none-eabi-objdump"], "-d", "--no-show-raw-insn", str(elf)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    targets: dict[str, set[str]] = {}
    current = None
    for line in text.splitlines():
        head = _FUNCTION_HEAD.match(line)
        if head:
            current = head.group(1)
            targets.setdefault(current, set())
            continue
        branch = _BRANCH_TO_SYMBOL.match(line)
        if branch and current is not None and branch.group(1) != current:
            targets[current].add(branch.group(1))
    reached, todo = set(), list(entries)
    while todo:
        name = todo.pop()
        if name not in reached:
            reached.add(name)
            todo.extend(targets.get(name, ()))
    return reached


def step_statistics(values: list[int]) -> dict:
    """Mean, 99th percentile (nearest rank), minimum and maximum of one kind's steps."""
    array = np.asarray(values, dtype=float)
    return {
        "min": int(array.min()),
        "mean": float(array.mean()),
        "p99": float(np.percentile(array, 99, method="higher")),
        "max": int(array.max()),
        "steps": int(array.size),
    }


def cycle_readings(board: Board) -> dict[str, tuple[int, int | None]]:
    """Name -> (bound, flash wait states) of every cycle reading of ``board``."""
    readings = {"low": (0, None), "high": (1, None)}
    if board.flash_wait_states is not None:
        readings |= {"flash_low": (0, board.flash_wait_states), "flash_high": (1, board.flash_wait_states)}
    return readings


def _traced_steps(board, tools, elf, work, api, n_modes) -> dict:
    """Instructions and cycles of every marked step of the traced run, by kind of step."""
    symbols = _symbols(tools, elf)
    entries = [api.prefix + name for name in _STEP_ENTRIES]
    functions = _step_closure(tools, elf, entries) | {"drv_mark_begin", "drv_mark_end"}
    ranges = sorted(symbols[name] for name in functions if name in symbols and symbols[name][1] > 0)
    core = timing.CORES[board.core]
    readings = cycle_readings(board)
    memo: dict[tuple[int, ...], dict] = {}
    paths: list[tuple[int, ...]] = []
    stdout, blocks = qemu.trace_marked_steps(
        board, elf, ranges, symbols["drv_mark_begin"][0], symbols["drv_mark_end"][0], paths.append, work
    )
    for path in set(paths):
        sequence = blocks.sequence(path)
        by_function: dict[str, int] = {}
        for pc in path:
            name, instructions = blocks.blocks[pc]
            by_function[name] = by_function.get(name, 0) + len(instructions)
        memo[path] = {
            "instructions": len(sequence),
            "by_function": by_function,
            **{
                name: timing.cycles(sequence, core, bound, timing.ArtFlash(ws) if ws is not None else None)
                for name, (bound, ws) in readings.items()
            },
        }
    kinds = qemu.parse_driver_output(stdout, api.real, n_modes)["marks"]
    if len(paths) != len(kinds):
        raise build.TargetError(f"trace of {elf.name}: {len(paths)} traced steps, {len(kinds)} marked")
    steps = {
        kind: [memo[p] for p, k in zip(paths, kinds) if k == kind] for kind in (*_KINDS, "smc_imm_first")
    }
    missing = [kind for kind in _KINDS if not steps[kind]]
    if missing:
        raise build.TargetError(f"trace of {elf.name}: no {', '.join(missing)} step traced")
    worst = {kind: max(steps[kind], key=lambda m: m["high"]) for kind in _KINDS}
    return {
        "instructions": {kind: step_statistics([m["instructions"] for m in steps[kind]]) for kind in _KINDS},
        "cycles": {
            kind: {name: step_statistics([m[name] for m in steps[kind]]) for name in readings}
            for kind in _KINDS
        },
        "by_function": {
            kind: dict(sorted(worst[kind]["by_function"].items(), key=lambda item: -item[1]))
            for kind in _KINDS
        },
        "distinct_paths": {kind: len({id(m) for m in steps[kind]}) for kind in _KINDS},
        "traced_steps": len(paths),
    }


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
    trace_steps: int | None = None,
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
    trace_steps : int or None
        Steps of the traced run (instructions and cycles are measured on every one of them; >= 8
        covers every kind of step); None: ``steps``, the accuracy run's closed loop traced whole
        (:data:`SOFTWARE_DOUBLE_TRACE_STEPS` for the double API on an FPU without double).
    precision : {"single", "double"} or None
        The embedded API to build; None: the board's (:attr:`Board.precision`), double when
        ``generated/`` has no single-precision API.
    work : Path or None
        Parent of the temporary build directory.

    Returns
    -------
    dict
        The content of ``target-BOARD-PRECISION.json`` (:func:`write_target_json`).
    """
    board = BOARDS[name]
    tools = build.find_toolchain()
    api = _choose_api(board, precision)
    with tempfile.TemporaryDirectory(prefix=f"smcimm-target-{name}-", dir=work) as tmp:
        if trace_steps is None:
            software = api.precision == "double" and not board.fpu_double
            trace_steps = SOFTWARE_DOUBLE_TRACE_STEPS if software else steps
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
    traced = _traced_steps(board, tools, built["trace"], tmp, api, n_modes)
    sizes = build.object_sizes(tools, built["controller"])
    sizes["controller_undefined_symbols"] = build.undefined_symbols(tools, built["controller"])
    return {
        "target_run": target_run,
        "host_run": host_run,
        "host_compiler": host_compiler,
        "traced": traced,
        "sizes": sizes,
        "stack": _stack(tools, built["accuracy"], tmp, api.prefix),
        "warnings": [line for line in warnings if "warning:" in line],
    }


def timing_model(board: Board) -> dict:
    core = timing.CORES[board.core]
    readings = {
        "low": "optimistic: " + _LOW[board.core],
        "high": "pessimistic: " + _HIGH[board.core],
    }
    if board.flash_wait_states is not None:
        readings["flash_low"] = (
            f"low, instructions fetched from flash at {board.flash_wait_states} wait states through an "
            "ART accelerator (64 lines of 128 bits, least recently used out, sequential prefetch: one "
            f"line per {board.flash_wait_states + 1} cycles; a taken branch to an uncached line waits "
            f"{board.flash_wait_states + 1} cycles)"
        )
        readings["flash_high"] = "high, fetched as flash_low"
    return {
        "core": core.name,
        "issue_width": core.width,
        "sources": list(core.sources),
        "memory": board.memory,
        "readings": readings,
        "not_modelled": "data loads from flash (literal pools and constant tables at 0 wait states), "
        "bus contention, write-buffer stalls, interrupts; skipped IT-block instructions timed as executed",
        "documentation": "docs/targets.md",
    }


_LOW = {
    "cortex-m4": "a single load or store after another one takes 1 cycle, taken branches 1+1, IT folded, "
    "integer instructions run under VDIV/VSQRT (14 cycles, the FPU busy)",
    "cortex-m7": "LLVM's ARMScheduleM7.td where it and GCC's cortex-m7.md differ: two loads per cycle, "
    "ALU latency 1, F64 add 3, mul 6, MAC 10, the FP pipe busy 1 cycle per F64 multiply, 4 per F64 "
    "divide, 5 per F32 divide; every branch predicted (0 extra cycles)",
}
_HIGH = {
    "cortex-m4": "no load or store pipelining, taken branches 1+3, IT 1 cycle, VDIV/VSQRT hold the "
    "pipeline 14 cycles",
    "cortex-m7": "GCC's cortex-m7.md where it is slower: one load/store unit, ALU latency 2, F64 add 4, "
    "mul 7, MAC 11, the FP pipe busy 3 cycles per F64 multiply, 4 per MAC, 31 per F64 divide, 16 per "
    "F32 divide; every taken branch mispredicted (6 cycles, LLVM's forward-branch cost)",
}


def _limits(board: Board, values: dict) -> dict:
    """Each of the board's limits against the run's value (the worst step)."""
    return {
        name: {"limit": limit, "value": values[name], "met": bool(values[name] <= limit)}
        for name, limit in board.limits.items()
    }


def _result(board: Board, api: build.ApiFiles, tools: dict[str, str], opt: str, m: dict) -> dict:
    """The content of target-BOARD-PRECISION.json from the measurements ``m`` of :func:`_build_and_run`."""
    sample_time = load_manifest(build.GENERATED_DIR).sample_time
    traced = m["traced"]
    cycles = traced["cycles"]
    worst_low, worst_high = (cycles["smc_imm_valid"][name]["max"] for name in ("low", "high"))
    step_us = worst_high / board.clock_hz * 1e6

    def microseconds(kind: str) -> dict:
        return {
            name: {stat: cycles[kind][name][stat] / board.clock_hz * 1e6 for stat in ("mean", "p99", "max")}
            for name in cycles[kind]
        }

    result = {
        "target": board.name,
        "machine": f"qemu-system-arm -M {board.machine}",
        "precision": api.precision,
        "compiler": build.compiler_version(tools["arm-none-eabi-gcc"]),
        "compiler_flags": build.target_flags(board, opt),
        "link_flags": ["--specs=rdimon.specs", "-nostartfiles", "-T", board.linker_script, "-lm"],
        "sources": build.generated_sources(board, api, tools, opt),
        "controller_warnings": m["warnings"],
        "traced_steps": traced["traced_steps"],
        "instructions_per_step": {kind: s["max"] for kind, s in traced["instructions"].items()},
        "instructions_per_step_stats": traced["instructions"],
        "instructions_by_function": traced["by_function"],
        "distinct_paths": traced["distinct_paths"],
        "instruction_counting": qemu.TRACING_METHOD,
        "cycles_per_step": cycles,
        "us_per_step": {kind: microseconds(kind) for kind in cycles},
        "timing_model": timing_model(board),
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
        "step_cycles_range": [worst_low, worst_high],
        "step_us_at_clock": step_us,
        "step_us_range": [worst_low / board.clock_hz * 1e6, step_us],
        "step_time_assumption": "the worst valid SMC-IMM step of the traced run, the high reading of "
        "cycles_per_step at 0 wait states, at clock_hz (step_us_range: its low and high readings)",
        "sample_time_s": sample_time,
        "budget_fraction": step_us * 1e-6 / sample_time,
    }
    values = {
        "cycles_smc_imm_valid": worst_high,
        "budget_fraction": result["budget_fraction"],
        "stack_bytes": result["stack_bytes"],
        "text_bytes": result["text_bytes"],
    }
    # the board's limits are set for its default precision
    result["limits"] = _limits(board, values) if api.precision == board.precision else {}
    return result


def target_json_name(precision: str, target: str) -> str:
    """File name of a target run's measurements, ``target-BOARD-PRECISION.json`` (for example
    ``target-cortex-m4f-single.json``), so that the runs of every board and embedded API sit side by
    side in one directory and none overwrites another."""
    return f"target-{target}-{precision}.json"


def write_target_json(result: dict, out: Path) -> Path:
    """Write ``out/target-BOARD-PRECISION.json`` (:func:`target_json_name`) atomically (temp file, then
    rename, with the umask's permissions); the other boards' and precisions' files are left alone."""
    name = target_json_name(result["precision"], result["target"])
    return write_file_atomically(Path(out) / name, json.dumps(result, indent=2) + "\n")
