"""``python -m smcimm soak BOARD``: a long closed-loop run of the firmware step on QEMU under randomised
sensor faults and corruptions of the live controller state (``soak_driver.c``), with u checked finite and
within +-u_max on every step and the stack painted on every step; written to ``soak.json``.

The stack bound the soak is held to is the one ``python -m smcimm target`` reports (``stack_bytes``): the
worst call path from each step entry, the controller's frames from ``-fstack-usage`` and the library
functions' from their disassembly (:mod:`smcimm.targets.stack`), computed here on the soak's own
executable, which links the same controller object. The nominal driver (``driver.c``, as the target
command runs it) is run too, for its painted stack beside the soak's.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from smcimm.io.generated_manifest import load_manifest
from smcimm.io.output_paths import write_file_atomically
from smcimm.targets import build, qemu, stack
from smcimm.targets.boards import BOARDS, Board

__all__ = [
    "MIN_STEPS",
    "MAX_STEPS",
    "DEFAULT_WATCHDOG_STEPS",
    "SOAK_JSON",
    "DRIVER_SOURCE",
    "run_soak",
    "host_soak",
    "parse_soak_output",
    "write_soak_json",
]

#: Fewest steps of a soak: a few corruption windows (the driver's window is 2000 steps).
MIN_STEPS = 10_000
#: Most steps of one soak: one QEMU run must finish within :func:`smcimm.targets.qemu.run_qemu`'s
#: 600 s limit; the M4F ran 58,000 soak steps per second on an idle core of the 2-core machine the
#: soak was measured on and 13,600 to 19,000 under ``nice`` while it was shared, so 3 million steps
#: leave a margin of 2.7 at the slowest rate.
MAX_STEPS = 3_000_000
SOAK_JSON = "soak.json"
#: Steps of a non-finite IMM estimate after which the driver re-initialises the state (0.2 s at T).
DEFAULT_WATCHDOG_STEPS = 2000
DRIVER_SOURCE = build.PACKAGE_DIR / "soak_driver.c"
_NOMINAL_STEPS = 2400  # the nominal driver's run, as ``target`` runs it by default
_ENTRIES = ("imm_step", "smc_step")  # after the API's prefix
_FILTER_RESET = re.compile(r"\bfilter_reset\s*;")


def _choose_api(board: Board, precision: str | None) -> build.ApiFiles:
    """The API of ``precision``; by default the board's, else double when the tree has no single API."""
    api = (
        build.api_files(precision)
        if precision
        else build.api_files(board.precision) or build.api_files("double")
    )
    if api is None:
        raise build.TargetError(
            f"{build.GENERATED_DIR}: no {precision or board.precision}-precision embedded API; "
            "run python -m codegen"
        )
    return api


def _has_filter_reset(api: build.ApiFiles) -> bool:
    """True when the API's output struct has a ``filter_reset`` flag (the firmware re-initialised a
    corrupted filter): the driver then counts it."""
    return bool(_FILTER_RESET.search(api.header.read_text()))


def _defines(
    api: build.ApiFiles, steps: int, seed: int, paint: bool, watchdog: int, print_rng: int = 0
) -> list[str]:
    return [
        f"-DSOAK_WATCHDOG_STEPS={watchdog}",
        f'-DDRIVER_API_HEADER="{api.header.name}"',
        f"-DDRIVER_API_PREFIX={api.prefix}",
        f"-DDRIVER_REAL={api.real}",
        f"-DSOAK_STEPS={steps}",
        f"-DSOAK_SEED={seed}u",
        f"-DSOAK_PAINT={int(paint)}",
        f"-DSOAK_FILTER_RESET={int(_has_filter_reset(api))}",
        f"-DSOAK_PRINT_RNG={print_rng}",
        *api.defines,
    ]


def _compile(command: list, cwd: Path) -> None:
    """Run a compiler or linker command; a failure is one line."""
    try:
        done = subprocess.run(list(map(str, command)), cwd=cwd, capture_output=True, text=True, check=False)
    except OSError as exc:
        raise build.TargetError(f"cannot run {command[0]}: {exc}") from None
    if done.returncode != 0:
        first = (done.stderr.strip() or done.stdout.strip() or "no output").splitlines()
        raise build.TargetError(
            f"{Path(str(command[0])).name} failed (exit {done.returncode}): {' | '.join(first[:3])}"
        )


def _soak_elf(
    board: Board,
    api: build.ApiFiles,
    tools: dict[str, str],
    work: Path,
    opt: str,
    steps: int,
    seed: int,
    watchdog: int,
) -> Path:
    """The soak driver compiled with ``-Werror`` and linked with the controller and start-up objects
    :func:`smcimm.targets.build.cross_build` left in ``work``."""
    gcc = tools["arm-none-eabi-gcc"]
    flags = build.target_flags(board, opt)
    include = ["-I", str(api.header.parent), "-I", str(build.GENERATED_DIR), "-I", str(build.PACKAGE_DIR)]
    obj, elf = work / "soak_driver.o", work / "soak.elf"
    _compile(
        [
            gcc,
            *flags,
            "-Werror",
            *include,
            *_defines(api, steps, seed, True, watchdog),
            "-c",
            DRIVER_SOURCE,
            "-o",
            obj,
        ],
        work,
    )
    _compile(
        [
            gcc,
            *flags,
            "--specs=rdimon.specs",
            "-nostartfiles",
            "-T",
            build.PACKAGE_DIR / board.linker_script,
            work / "startup.o",
            obj,
            work / "controller.o",
            "-lm",
            "-o",
            elf,
        ],
        work,
    )
    return elf


def _static_bound(tools: dict[str, str], elf: Path, work: Path, prefix: str) -> dict:
    """The worst stack path from each step entry (as ``target`` computes ``stack_bytes``)."""
    su = stack.read_stack_usage(work / "controller.su")
    frames, callees, _ = stack.disassembly_call_graph(tools["arm-none-eabi-objdump"], elf)
    bound, paths = {}, {}
    for entry in _ENTRIES:
        name = prefix + entry
        if name not in su or name not in frames:
            raise build.TargetError(f"{elf.name}: no function {name} (-fstack-usage or disassembly)")
        bound[entry], paths[entry] = stack.worst_stack_path(name, frames, callees, su)
    return {"bytes": bound, "paths": paths}


def parse_soak_output(stdout: str) -> dict:
    """The soak driver's lines as a dict: ``steps``, ``seed``, ``params``, ``counts``, ``first`` (name ->
    (step, 32-bit value, real value)), ``faults`` (kind -> (episodes, steps)), ``corruptions``,
    ``values``, ``current``, ``violations`` (class -> four counts), ``episodes`` (class -> non-finite
    estimate episodes begun in its window), ``stack`` (name -> bytes)."""
    out: dict = {
        "params": {},
        "counts": {},
        "first": {},
        "faults": {},
        "corruptions": {},
        "values": {},
        "current": {},
        "violations": {},
        "episodes": {},
        "stack": {},
    }
    for line in stdout.splitlines():
        f = line.split()
        if not f:
            continue
        head, rest = f[0], f[1:]
        if head == "steps":
            out["steps"], out["seed"] = int(rest[0]), int(rest[2])
        elif head == "param":
            out["params"][rest[0]] = float(rest[1]) if "." in rest[1] or "e" in rest[1] else int(rest[1])
        elif head == "count":
            out["counts"][rest[0]] = int(rest[1])
        elif head == "first":
            out["first"][rest[0]] = (int(rest[1]), int(rest[2], 16), float(rest[3]))
        elif head == "fault":
            out["faults"][rest[0]] = (int(rest[1]), int(rest[2]))
        elif head in ("corrupt", "value", "current"):
            out[{"corrupt": "corruptions", "value": "values", "current": "current"}[head]][rest[0]] = int(
                rest[1]
            )
        elif head == "violation":
            out["violations"][rest[0]] = tuple(int(v) for v in rest[1:5])
        elif head == "episode":
            out["episodes"][rest[0]] = int(rest[1])
        elif head == "stack":
            out["stack"][rest[0]] = int(rest[1])
    if "steps" not in out or not out["counts"]:
        raise build.TargetError("the soak driver printed no summary")
    return out


def _signed(word: int) -> int:
    return word - (1 << 32) if word >= 1 << 31 else word


def _first(parsed: dict, name: str, value: str | None = None) -> dict | None:
    if name not in parsed["first"]:
        return None
    step, word, real = parsed["first"][name]
    entry: dict = {"step": step}
    if value == "int":
        entry["value"] = _signed(word)
    elif value == "real":
        entry["value"] = real
    return entry


def _findings(parsed: dict) -> list[str]:
    """One sentence per kind of contract breach or out-of-bounds access the soak saw."""
    c, findings = parsed["counts"], []
    for loop, key in (("SMC-IMM", "imm"), ("SMC", "smc")):
        for what, name in (("non-finite u", f"u_{key}_nonfinite"), ("|u| > u_max", f"u_{key}_over_u_max")):
            if c[name]:
                first = _first(parsed, name, "real")
                charged = {cls: v for cls, v in parsed["violations"].items() if v[_VIOLATION_INDEX[name]]}
                findings.append(
                    f"{loop}: {what} on {c[name]} steps (first at step {first['step']}, "
                    f"u = {first['value']:.9g}); charged to the corruption active then: "
                    + ", ".join(f"{cls} {v[_VIOLATION_INDEX[name]]}" for cls, v in charged.items())
                )
    if c["oob_write"] or c["oob_index_kept"]:
        first = _first(parsed, "oob_write" if c["oob_write"] else "oob_index_kept", "int")
        findings.append(
            f"`current` out of range: of {c['oob_executed_in_arena']} IMM steps run with it inside the "
            f"driver's guards, {c['oob_write']} wrote over a guard and {c['oob_index_kept']} left it out "
            f"of range (first at step {first['step']}, current = {first['value']}); the driver "
            "re-initialised the state"
        )
    if c["oob_outside_arena"]:
        first = _first(parsed, "oob_outside_arena", "int")
        findings.append(
            f"`current` out of range {c['oob_outside_arena']} times with banks beyond the driver's guards "
            f"(first at step {first['step']}, current = {first['value']}): the driver masked `current` "
            "instead of running the step, as it cannot guard memory that far"
            + (
                f" (the {c['oob_handled_by_firmware']} inside the guards were all handled by the firmware, "
                "none writing outside the state)"
                if c["oob_handled_by_firmware"] and not c["oob_write"]
                else ""
            )
        )
    for name in ("imm_step_errors", "smc_step_errors"):
        if c[name]:
            findings.append(
                f"{name}: {c[name]} steps returned an error (first at step {_first(parsed, name)['step']})"
            )
    return findings


_VIOLATION_INDEX = {"u_imm_nonfinite": 0, "u_imm_over_u_max": 1, "u_smc_nonfinite": 2, "u_smc_over_u_max": 3}


def _result(
    board: Board,
    api: build.ApiFiles,
    tools: dict,
    opt: str,
    parsed: dict,
    bound: dict,
    nominal: dict,
    seconds: float,
) -> dict:
    c, steps = parsed["counts"], parsed["steps"]
    high_water = {entry: parsed["stack"][entry] for entry in _ENTRIES}
    within_bound = (
        all(high_water[e] <= bound["bytes"][e] for e in _ENTRIES) and c["paint_window_exceeded"] == 0
    )
    u_finite = c["u_imm_nonfinite"] == 0 and c["u_smc_nonfinite"] == 0
    names = ("u_imm_nonfinite", "u_imm_over_u_max", "u_smc_nonfinite", "u_smc_over_u_max")
    return {
        "target": board.name,
        "machine": f"qemu-system-arm -M {board.machine}",
        "precision": api.precision,
        "compiler": build.compiler_version(tools["arm-none-eabi-gcc"]),
        "compiler_flags": build.target_flags(board, opt),
        "steps": steps,
        "seed": parsed["seed"],
        "passed": u_finite and within_bound,
        "pass_criteria": "u finite on every step of both controllers, and the painted stack of every step "
        "within the static bound (stack.bound_bytes) and inside the painted window",
        "u_finite": u_finite,
        "u_within_u_max": c["u_imm_over_u_max"] == 0 and c["u_smc_over_u_max"] == 0,
        "violations": {name: c[name] for name in names},
        "first_violation": {name: _first(parsed, name, "real") for name in names if c[name]},
        "violations_by_corruption": {
            cls: dict(zip(names, v)) for cls, v in parsed["violations"].items() if any(v)
        },
        "step_errors": {"smc_imm": c["imm_step_errors"], "smc": c["smc_step_errors"]},
        # a step that returned SMCIMM_ESTATE, after which the driver ran init as the header tells an
        # application to
        "reinits_after_estate": {"smc_imm": c["estate_reinits_imm"], "smc": c["estate_reinits_smc"]},
        "findings": _findings(parsed),
        "estimate": {
            "xhat_nonfinite_steps": c["xhat_nonfinite_steps"],
            "bank_nonfinite_steps": c["bank_nonfinite_steps"],
            "bank_nonfinite_fraction": c["bank_nonfinite_steps"] / steps,
            "episodes": c["bank_nonfinite_episodes"],
            "episodes_recovered_by_firmware": c["bank_nonfinite_recovered"],
            "episodes_ended_by_watchdog": c["watchdog_reinits"],
            "episodes_ended_by_driver_reinit": c["bank_nonfinite_ended_by_driver_reinit"],
            "episodes_by_corruption": {cls: n for cls, n in parsed["episodes"].items() if n},
            "longest_episode_steps": c["bank_nonfinite_longest"],
            "watchdog_steps": parsed["params"]["watchdog_steps"],
            "first_nonfinite_step": (_first(parsed, "bank_nonfinite_steps") or {}).get("step"),
            "filter_resets": c["filter_resets"] if _has_filter_reset(api) else None,
            "definition": "bank_nonfinite: some mu, x, P, y_hold or u_prev of the live bank non-finite after "
            "the step; an episode lasts until the bank is finite again (recovered by the firmware) or the "
            "driver re-initialises it: after watchdog_steps steps (an application's watchdog; 0: never), "
            "after a step with `current` out of range, or after a step that returned SMCIMM_ESTATE",
        },
        "current_out_of_range": {
            "steps": c["current_out_of_range_steps"],
            "executed_in_guarded_area": c["oob_executed_in_arena"],
            "wrote_over_guard": c["oob_write"],
            "index_still_out_of_range_after_step": c["oob_index_kept"],
            "handled_by_firmware": c["oob_handled_by_firmware"],
            "beyond_guards_masked": c["oob_outside_arena"],
            "first": _first(parsed, "current_out_of_range_steps", "int"),
        },
        "faults_injected": {k: {"episodes": e, "steps": s} for k, (e, s) in parsed["faults"].items()},
        "corruptions_injected": parsed["corruptions"],
        "corruption_values": parsed["values"],
        "current_values": parsed["current"],
        "tuning_restores": {"smc_imm": c["tuning_restores_imm"], "smc": c["tuning_restores_smc"]},
        "plant_resets": c["plant_resets"],
        "measurement_skipped_steps": c["measurement_skipped_steps"],
        "driver_parameters": parsed["params"],
        "stack": {
            "high_water_bytes": high_water,
            "driver_between_steps_bytes": parsed["stack"].get("between"),
            "bound_bytes": bound["bytes"],
            "bound_paths": bound["paths"],
            "painted_nominal_bytes": nominal,
            "within_bound": within_bound,
            "paint_window_exceeded": c["paint_window_exceeded"],
            "method": "high water: every step painted (a window below the caller's sp, repainted where the "
            "step wrote) and the deepest word written found; bound: the worst call path from each step "
            "entry, -fstack-usage frames of the controller and the disassembly's pushes and sub sp of the "
            "library functions (as python -m smcimm target's stack_bytes); painted_nominal_bytes: "
            f"driver.c's {_NOMINAL_STEPS}-step run painted, as the target command measures it",
        },
        "qemu_seconds": seconds,
        "steps_per_second": steps / seconds if seconds > 0 else None,
    }


def run_soak(
    name: str,
    steps: int,
    seed: int,
    opt: str = "-O2",
    precision: str | None = None,
    work: Path | None = None,
    watchdog_steps: int = DEFAULT_WATCHDOG_STEPS,
) -> dict:
    """Build the controller, the nominal driver and the soak driver for ``name``, run both on QEMU.

    Parameters
    ----------
    name : str
        A key of :data:`~smcimm.targets.boards.BOARDS`.
    steps : int
        Closed-loop steps of the soak (:data:`MIN_STEPS` to :data:`MAX_STEPS`).
    seed : int
        Seed of the driver's generator (0 to 2**32 - 1): the run is a function of it.
    opt : str
        Optimisation flag of every build.
    precision : {"single", "double"} or None
        The embedded API; None: the board's (single on the M4F).
    work : Path or None
        Parent of the temporary build directory.
    watchdog_steps : int
        Steps of a non-finite IMM estimate after which the driver re-initialises the IMM state, as an
        application's watchdog would (0: never; the estimate's episodes then last as the firmware
        makes them).

    Returns
    -------
    dict
        The content of ``soak.json``.
    """
    if not MIN_STEPS <= steps <= MAX_STEPS:
        raise build.TargetError(f"steps: expected an integer in [{MIN_STEPS}, {MAX_STEPS}], got {steps}")
    if not 0 <= seed < 2**32:
        raise build.TargetError(f"seed: expected an integer in [0, 2**32 - 1], got {seed}")
    if not 0 <= watchdog_steps <= MAX_STEPS:
        raise build.TargetError(
            f"watchdog steps: expected an integer in [0, {MAX_STEPS}], got {watchdog_steps}"
        )
    board = BOARDS[name]
    tools = build.find_toolchain()
    api = _choose_api(board, precision)
    with tempfile.TemporaryDirectory(prefix=f"smcimm-soak-{name}-", dir=work) as tmp:
        work_dir = Path(tmp)
        built = build.cross_build(
            board, api, tools, work_dir, opt, {"nominal": (_NOMINAL_STEPS, False, True)}, []
        )
        n_modes = load_manifest(build.GENERATED_DIR).n_modes
        nominal = qemu.parse_driver_output(qemu.run_qemu(board, built["nominal"]), api.real, n_modes)["stack"]
        elf = _soak_elf(board, api, tools, work_dir, opt, steps, seed, watchdog_steps)
        bound = _static_bound(tools, elf, work_dir, api.prefix)
        start = time.perf_counter()
        stdout = qemu.run_qemu(board, elf)
        seconds = time.perf_counter() - start
    return _result(board, api, tools, opt, parse_soak_output(stdout), bound, nominal, seconds)


def host_soak(
    steps: int,
    seed: int,
    work: Path,
    precision: str = "single",
    print_rng: int = 0,
    watchdog_steps: int = DEFAULT_WATCHDOG_STEPS,
) -> str:
    """stdout of the soak driver compiled for the host (``$CC``, else cc or gcc; no stack painting):
    the same generator, faults and corruptions as on the target, for tests and for a quick look."""
    api = build.api_files(precision)
    if api is None:
        raise build.TargetError(
            f"{build.GENERATED_DIR}: no {precision}-precision embedded API; run python -m codegen"
        )
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        raise build.TargetError("no host C compiler (cc or gcc) for the soak driver")
    exe = Path(work) / f"soak_host_{precision}"
    _compile(
        [
            compiler,
            "-O2",
            *build.HOST_FLAGS,
            "-Werror",
            "-I",
            str(api.header.parent),
            "-I",
            str(build.GENERATED_DIR),
            *_defines(api, steps, seed, False, watchdog_steps, print_rng),
            DRIVER_SOURCE,
            api.source,
            "-lm",
            "-o",
            exe,
        ],
        Path(work),
    )
    done = subprocess.run([str(exe)], capture_output=True, text=True, check=False)
    if done.returncode != 0 or not done.stdout.rstrip().endswith("done"):
        raise build.TargetError(f"{exe.name} failed (exit {done.returncode})")
    return done.stdout


def write_soak_json(result: dict, out: Path) -> Path:
    """Write ``out/soak.json`` atomically (temp file, then rename)."""
    return write_file_atomically(Path(out) / SOAK_JSON, json.dumps(result, indent=2) + "\n")
