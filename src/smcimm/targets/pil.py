"""Processor in the loop: the paper's experiment with the firmware step on the emulated MCU.

``python -m smcimm pil BOARD`` draws one seed's inputs of the scenario (trajectory, noise, fault
schedule) on the host exactly as :func:`smcimm.sim.simulate.simulate` does, writes them to a file
that the PIL driver (``pil_driver.c``, package data) reads through semihosting on QEMU's board, and
reads the target's per-step outputs back: plant state, input and mode probabilities of both closed
loops. The controller is the generated embedded API of the board's precision, cross-compiled as the
``target`` command builds it; the plant runs on the target too, in double, from the same generated
statements as the host's rollouts (``generated/smcimm_plant.h``). The trajectory is compared with
the host's compiled backend of the same precision (single: the float32 API in the C loop of
:mod:`smcimm.sim.compiled.single`; double: CasADi's step, :mod:`smcimm.sim.compiled.rollout`) and
its metrics are those :mod:`smcimm.study.metrics` computes from a run.

Each step's instructions are counted by a QEMU TCG plugin (``insn_plugin.c``, compiled with the host
C compiler) between the driver's markers around the step call, with the sequence of executed
blocks of each distinct path.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smcimm.io.generated_manifest import load_manifest
from smcimm.io.output_paths import write_file_atomically
from smcimm.io.provenance import provenance
from smcimm.sim.compiled.rollout import ImmInit, Tuning, closed_loop_state, tuning_vector
from smcimm.sim.compiled.single import single_tuning_vector
from smcimm.sim.run_setup import run_setup
from smcimm.sim.simulate import controller_setup, get_backend, rollout_inputs, simulate
from smcimm.sim.variant_trees import needs_variant
from smcimm.study.metrics import aggregate_metrics, seed_metrics
from smcimm.targets import build, qemu
from smcimm.targets.boards import BOARDS, Board
from smcimm.targets.pil_cycles import disassemble, pil_cycles

__all__ = [
    "PilResult",
    "INPUT_DTYPE",
    "output_dtype",
    "DEFAULT_BLOCK",
    "HOST_EXP",
    "qemu_version",
    "run_pil",
    "build_driver",
    "build_plugin",
    "run_driver",
    "plugin_argument",
    "pil_inputs",
    "compare_runs",
    "instruction_statistics",
    "read_paths",
    "write_pil_outputs",
    "load_instructions",
]

#: First word of the driver's input file ("SPIL"), its PIL_MAGIC.
_MAGIC = 0x4C495053
#: Field order of the API's tuning struct, in which the driver unpacks the packed tuning vector.
_TUNING_ORDER = ("epsilon", "u_max", "v_max", "mu_floor", "use_estimate", "z_limit", "transition", "Q", "R")
#: One step's inputs as the driver reads them (``struct pil_input``): x_(d,k+1), v_k, w_k, mode_k.
INPUT_DTYPE = np.dtype(
    [("xd_next", "<f8", 3), ("v", "<f8", 3), ("w", "<f8", 3), ("mode", "<i4"), ("pad", "<i4")]
)
#: Steps per semihosting exchange. One: every step reads its inputs and writes its outputs with a
#: SYS_READ and a SYS_WRITE of its own (measured: docs/pil.md).
DEFAULT_BLOCK = 1
#: Rows of the plant coefficient table the driver holds (its PIL_MAX_PLANT).
MAX_PLANT_ROWS = 8
#: The driver's failure codes (its "error CODE STEP" line).
_DRIVER_ERRORS = {
    3: "cannot open pil_in.bin or pil_out.bin through semihosting",
    4: "pil_in.bin's header or constants do not match the build (modes, tuning size, real type)",
    5: "the firmware's init rejected the tuning or the initial state",
    6: "pil_in.bin ends before the last step",
    7: "a mode index outside the plant table",
    8: "a firmware step returned an error",
    9: "cannot write pil_out.bin",
}
#: The exp of the host backend of each precision (:func:`run_pil`'s default ``exp``).
HOST_EXP = {"single": "own", "double": "libm"}
_TIMEOUT_S = 900
_PLUGIN_SOURCE = build.PACKAGE_DIR / "insn_plugin.c"
_DRIVER_SOURCE = build.PACKAGE_DIR / "pil_driver.c"


def output_dtype(n_modes: int) -> np.dtype:
    """One step's outputs as the driver writes them (``struct pil_output``)."""
    return np.dtype(
        [
            ("x_smc", "<f8", 3),
            ("x_imm", "<f8", 3),
            ("u_smc", "<f8"),
            ("u_imm", "<f8"),
            ("mu", "<f8", n_modes),
            ("skipped", "<i4"),
            ("pad", "<i4"),
        ]
    )


@dataclass(frozen=True)
class PilResult:
    """One PIL run.

    Attributes
    ----------
    metrics : dict
        The ``metrics.json`` document: the run's metrics (:func:`smcimm.study.metrics.aggregate_metrics`
        of the target's trajectory, one seed) with its ``provenance`` and the ``pil`` block.
    instructions : ndarray of uint32, shape (N, 2) or None
        Executed instructions of each step's SMC-IMM (column 0) and SMC (column 1) call; None without
        the plugin.
    paths : ndarray of uint32, shape (N, 2) or None
        Index of each call's executed block sequence in ``path_blocks``.
    path_blocks : list of ndarray or None
        Per distinct path, (blocks, 2) uint32: block start address, instructions in the block.
    elf : bytes
        The driver executable that ran (its disassembly gives each block's instructions).
    """

    metrics: dict
    instructions: np.ndarray | None
    paths: np.ndarray | None
    path_blocks: list | None
    elf: bytes


def _run(command, cwd: Path | None = None, timeout: float | None = None) -> subprocess.CompletedProcess:
    try:
        done = subprocess.run(
            list(map(str, command)), cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False
        )
    except OSError as exc:
        raise build.TargetError(f"cannot run {command[0]}: {exc}") from None
    except subprocess.TimeoutExpired:
        raise build.TargetError(f"{Path(str(command[0])).name} did not finish in {timeout} s") from None
    return done


def _checked(command, cwd: Path | None = None) -> str:
    done = _run(command, cwd)
    if done.returncode != 0:
        first = (done.stderr.strip() or done.stdout.strip() or "no output").splitlines()
        raise build.TargetError(
            f"{Path(str(command[0])).name} failed (exit {done.returncode}): {' | '.join(first[:3])}"
        )
    return done.stdout


def _host_compiler() -> str | None:
    """The host C compiler, as the ``target`` command's host build finds it: ``$CC``, else cc or gcc."""
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def build_driver(
    board: Board, api: build.ApiFiles, tools: dict, work: Path, opt: str, block: int, libm_exp: bool
) -> Path:
    """The PIL driver, the controller and the start-up linked for ``board``: ``work/pil.elf``.

    Parameters
    ----------
    board, api, tools
        The board, the embedded API (:func:`smcimm.targets.build.api_files`) and the toolchain
        (:func:`smcimm.targets.build.find_toolchain`).
    work : Path
        Build directory.
    opt : str
        Optimisation flag; the other flags are :func:`smcimm.targets.build.target_flags`'.
    block : int
        Steps per semihosting exchange (the driver's ``DRIVER_BLOCK``).
    libm_exp : bool
        Define ``SMCIMM_LIBM_EXP`` (the C library's exp in the firmware).
    """
    gcc = tools["arm-none-eabi-gcc"]
    flags = build.target_flags(board, opt)
    defines = [*api.defines, *(["-DSMCIMM_LIBM_EXP"] if libm_exp else [])]
    include = ["-I", str(api.header.parent), "-I", str(build.GENERATED_DIR), "-I", str(build.PACKAGE_DIR)]
    objects = []
    for source, extra in (
        (api.source, defines),
        (build.PACKAGE_DIR / "startup.c", ["-Werror"]),
        (
            _DRIVER_SOURCE,
            [
                "-Werror",
                f'-DDRIVER_API_HEADER="{api.header.name}"',
                f"-DDRIVER_API_PREFIX={api.prefix}",
                f"-DDRIVER_REAL={api.real}",
                f"-DDRIVER_BLOCK={block}",
            ],
        ),
    ):
        obj = work / (Path(source).stem + ".o")
        _checked([gcc, *flags, *extra, *include, "-c", source, "-o", obj], cwd=work)
        objects.append(obj)
    elf = work / "pil.elf"
    link = ["--specs=rdimon.specs", "-nostartfiles", "-T", build.PACKAGE_DIR / board.linker_script]
    _checked([gcc, *flags, *link, *objects, "-lm", "-o", elf], cwd=work)
    return elf


def _host_driver_outputs(
    api: build.ApiFiles, work: Path, opt: str, block: int, libm_exp: bool, dtype: np.dtype
) -> tuple[np.ndarray, str]:
    """The same driver and controller built with the host C compiler (flags of the ``target``
    command's host reference, :data:`smcimm.targets.build.HOST_FLAGS`) and run on the same input file:
    (the outputs of the same C on the host, the compiler)."""
    compiler = _host_compiler()
    if not compiler:
        raise build.TargetError("no host C compiler found for the host build of the PIL driver")
    host = work / "host"
    host.mkdir()
    shutil.copyfile(work / "pil_in.bin", host / "pil_in.bin")
    exe = host / "pil_host"
    _checked(
        [
            compiler,
            opt,
            *build.HOST_FLAGS,
            "-I",
            str(api.header.parent),
            "-I",
            str(build.GENERATED_DIR),
            *api.defines,
            *(["-DSMCIMM_LIBM_EXP"] if libm_exp else []),
            f'-DDRIVER_API_HEADER="{api.header.name}"',
            f"-DDRIVER_API_PREFIX={api.prefix}",
            f"-DDRIVER_REAL={api.real}",
            f"-DDRIVER_BLOCK={block}",
            _DRIVER_SOURCE,
            api.source,
            "-lm",
            "-o",
            exe,
        ],
        cwd=host,
    )
    if not _checked([exe], cwd=host).rstrip().endswith("done"):
        raise build.TargetError("the host build of the PIL driver did not finish")
    return np.fromfile(host / "pil_out.bin", dtype=dtype), compiler


def build_plugin(work: Path) -> tuple[Path | None, str | None]:
    """The instruction-counting plugin built with the host C compiler; (None, reason) if it cannot be."""
    compiler = _host_compiler()
    if not compiler:
        return None, "no host C compiler for the QEMU plugin"
    plugin = work / "insn_plugin.so"
    done = _run([compiler, "-shared", "-fPIC", "-O2", "-std=c11", _PLUGIN_SOURCE, "-o", plugin])
    if done.returncode != 0:
        return None, f"the QEMU plugin does not compile: {(done.stderr.strip().splitlines() or ['?'])[0]}"
    return plugin, None


def plugin_argument(plugin: Path, tools: dict, elf: Path, work: Path) -> str:
    """The ``-plugin`` argument counting ``elf``'s marked steps: the markers' addresses (``nm``, Thumb
    bit cleared) and the output files ``work/counts.bin``, ``work/paths.bin``."""
    nm = Path(tools["arm-none-eabi-gcc"]).with_name("arm-none-eabi-nm")
    symbols = {}
    for line in _checked([nm, elf]).splitlines():
        fields = line.split()
        if len(fields) == 3:
            symbols[fields[2]] = int(fields[0], 16) & ~1
    return (
        f"{plugin},begin={symbols['drv_mark_begin']:x},end={symbols['drv_mark_end']:x},"
        f"counts={work / 'counts.bin'},paths={work / 'paths.bin'}"
    )


def qemu_version() -> str:
    """``qemu-system-arm --version``'s first line."""
    return _checked(["qemu-system-arm", "--version"]).splitlines()[0].strip()


def pil_inputs(scenario, seed: int, precision: str, steps: int) -> tuple[bytes, np.ndarray, dict]:
    """The driver's input file of the first ``steps`` steps of ``scenario``'s run ``seed``.

    Returns
    -------
    header : bytes
        ``struct pil_header`` and the constants (tuning vector, plant table, x0, x0_est, P0, mu0, x_(d,0)).
    records : ndarray of :data:`INPUT_DTYPE`, shape (steps,)
    context : dict
        ``setup`` and ``run`` (:func:`smcimm.sim.simulate.controller_setup`,
        :func:`smcimm.sim.run_setup.run_setup`), ``inputs`` (:func:`smcimm.sim.simulate.rollout_inputs`).
    """
    setup = controller_setup(scenario)
    run = run_setup(scenario, setup)
    inputs = rollout_inputs(scenario, seed, run)
    manifest = load_manifest(setup.generated_dir)
    layout = manifest.tuning_layout
    if tuple(sorted(layout, key=lambda name: layout[name].start)) != _TUNING_ORDER:
        raise build.TargetError(
            f"{manifest.directory}: tuning layout {tuple(layout)} is not the API struct's {_TUNING_ORDER}"
        )
    tuning = Tuning.from_setup(setup)
    if precision == "single":
        vector = single_tuning_vector(tuning, manifest)
    else:
        vector = tuning_vector(tuning.values(manifest), manifest)
    state = closed_loop_state(manifest, "smc_imm", inputs.initial_state, _imm_init(inputs, setup))
    mu0 = state[manifest.state_layout("smc_imm")["mu"]]
    table = np.ascontiguousarray(inputs.plant_coefficients, dtype="<f8")
    if len(table) > MAX_PLANT_ROWS:
        raise build.TargetError(
            f"{scenario.path}: {len(table)} plant modes; the PIL driver holds at most {MAX_PLANT_ROWS}"
        )
    real_bytes = 4 if precision == "single" else 8
    head = np.array(
        [_MAGIC, steps, manifest.n_modes, manifest.tuning_size, len(table), table.shape[1], real_bytes, 0],
        dtype="<u4",
    )
    constants = np.concatenate(
        [
            vector,
            table.reshape(-1),
            inputs.initial_state,
            inputs.initial_estimate,
            np.asarray(setup.initial_covariance, float).reshape(9),
            mu0,
            inputs.desired[0],
        ]
    ).astype("<f8")
    records = np.zeros(steps, dtype=INPUT_DTYPE)
    records["xd_next"] = inputs.desired[1 : steps + 1]
    records["v"] = inputs.measurement_noise[:steps]
    records["w"] = inputs.process_noise[:steps]
    records["mode"] = inputs.mode_index[:steps]
    return head.tobytes() + constants.tobytes(), records, {"setup": setup, "run": run, "inputs": inputs}


def _imm_init(inputs, setup) -> ImmInit:
    """The compiled rollouts' initial IMM state, as the backend builds it."""
    return ImmInit(inputs.initial_estimate, setup.initial_covariance, setup.mode_probabilities0)


def run_driver(board: Board, elf: Path, work: Path, plugin_args: str | None) -> float:
    """Run the driver in ``work`` (its semihosting files there); the wall time of QEMU [s]."""
    command = qemu.qemu_command(board, elf)
    if plugin_args is not None:
        command += ["-plugin", plugin_args]
    start = time.perf_counter()
    done = _run(command, cwd=work, timeout=_TIMEOUT_S)
    wall = time.perf_counter() - start
    if done.returncode != 0 or not done.stdout.rstrip().endswith("done"):
        tail = (done.stderr.strip() or done.stdout.strip()[-200:] or "no output").splitlines()[-1]
        fields = tail.split()
        if fields[:1] == ["error"] and len(fields) == 3 and fields[1].isdigit():
            step = "" if fields[2] == "-1" else f" at step {fields[2]}"
            tail = f"{_DRIVER_ERRORS.get(int(fields[1]), 'error ' + fields[1])}{step}"
        raise build.TargetError(
            f"{elf.name} on qemu-system-arm -M {board.machine} failed (exit {done.returncode}): {tail}"
        )
    return wall


def read_paths(path: Path) -> list[np.ndarray]:
    """The plugin's paths file: per distinct path, (blocks, 2) uint32 (start address, instructions)."""
    data = np.fromfile(path, dtype="<u4")
    paths, i = [], 0
    while i < len(data):
        n = int(data[i])
        paths.append(data[i + 1 : i + 1 + 2 * n].reshape(n, 2))
        i += 1 + 2 * n
    return paths


def compare_runs(target: dict, host) -> dict:
    """Largest |target - host| of each logged array, and whether every one is bit-identical.

    Parameters
    ----------
    target : dict
        ``smc_x``, ``smc_u``, ``smc_imm_x``, ``smc_imm_u``, ``smc_imm_mu``, ``smc_imm_skipped`` of the
        target, N steps.
    host : Timeseries
        The host backend's run (its first N steps are compared).

    Returns
    -------
    dict
        ``bit_identical`` (every array equal bit for bit: the same IEEE bit patterns, so -0 differs from
        0 and NaNs must match), ``max_abs_difference`` per array, ``first_differing_step`` (None if
        identical).
    """
    n = len(target["smc_u"])
    differences, first = {}, None
    identical = True
    for key, value in target.items():
        reference = np.asarray(host[key])[:n]
        if value.dtype == bool or reference.dtype == bool:
            same = value.astype(bool) == reference.astype(bool)
            differences[key] = int((~same).sum())
        else:
            same = value.view(np.uint64) == np.ascontiguousarray(reference, dtype=np.float64).view(np.uint64)
            with np.errstate(invalid="ignore"):
                differences[key] = float(np.nanmax(np.abs(value - reference))) if n else 0.0
        rows = same.reshape(n, -1).all(axis=1)
        if not rows.all():
            identical = False
            step = int(np.argmax(~rows))
            first = step if first is None else min(first, step)
    return {"bit_identical": identical, "max_abs_difference": differences, "first_differing_step": first}


def instruction_statistics(counts: np.ndarray, kinds: np.ndarray) -> dict:
    """mean, p99 and max of each kind's instructions per step.

    Parameters
    ----------
    counts : ndarray (N, 2)
        SMC-IMM and SMC calls' instructions of each step.
    kinds : ndarray of str (N,)
        ``smc_imm_first``, ``smc_imm_valid`` or ``smc_imm_held`` for each step's SMC-IMM call.
    """
    groups = {kind: counts[kinds == kind, 0] for kind in ("smc_imm_first", "smc_imm_valid", "smc_imm_held")}
    groups["smc"] = counts[:, 1]
    return {
        kind: {
            "steps": int(len(values)),
            "mean": float(values.mean()),
            "p99": float(np.percentile(values, 99)),
            "min": int(values.min()),
            "max": int(values.max()),
        }
        for kind, values in groups.items()
        if len(values)
    }


def _run_on_target(
    board: Board,
    api: build.ApiFiles,
    tools: dict,
    input_file: bytes,
    n: int,
    r: int,
    opt: str,
    block: int,
    libm_exp: bool,
    count: bool,
    work: Path | None,
) -> dict:
    """Build the driver (and the plugin), run it on QEMU and the same C on the host, in a temporary
    directory under ``work``.

    Returns
    -------
    dict
        ``out`` (n,) of :func:`output_dtype`, the target's; ``host_build``, the same from the host
        build, and ``host_compiler``; ``instructions``, ``paths`` (n, 2) and ``path_blocks`` (None
        without counts) and ``plugin_problem`` (why not, else None); ``elf`` (bytes); ``qemu_wall``,
        ``build_wall`` [s]; ``code``, the ELF's instructions by address
        (:func:`smcimm.targets.pil_cycles.disassemble`; None without counts).
    """
    with tempfile.TemporaryDirectory(prefix=f"smcimm-pil-{board.name}-", dir=work) as tmp:
        tmp = Path(tmp)
        build_started = time.perf_counter()
        elf = build_driver(board, api, tools, tmp, opt, block, libm_exp)
        plugin, plugin_problem = build_plugin(tmp) if count else (None, "counting not asked for (--no-count)")
        build_wall = time.perf_counter() - build_started
        (tmp / "pil_in.bin").write_bytes(input_file)
        plugin_args = None if plugin is None else plugin_argument(plugin, tools, elf, tmp)
        try:
            qemu_wall = run_driver(board, elf, tmp, plugin_args)
        except build.TargetError as exc:
            # a QEMU built without plugin support: the run without counts
            if plugin_args is None or "plugin" not in str(exc).lower():
                raise
            plugin, plugin_problem = None, f"qemu-system-arm did not load the plugin: {exc}"
            qemu_wall = run_driver(board, elf, tmp, None)
        out = np.fromfile(tmp / "pil_out.bin", dtype=output_dtype(r))
        if len(out) != n:
            raise build.TargetError(f"the target wrote {len(out)} steps of {n}")
        host_build, host_compiler = _host_driver_outputs(api, tmp, opt, block, libm_exp, output_dtype(r))
        instructions = paths = path_blocks = code = None
        if plugin is not None:
            raw = np.fromfile(tmp / "counts.bin", dtype="<u4").reshape(-1, 2)
            if len(raw) != 2 * n:
                raise build.TargetError(f"the plugin counted {len(raw)} step calls, expected {2 * n}")
            instructions, paths = raw[:, 0].reshape(n, 2), raw[:, 1].reshape(n, 2)
            path_blocks = read_paths(tmp / "paths.bin")
            code = disassemble(tools["arm-none-eabi-objdump"], elf)
        return {
            "out": out,
            "host_build": host_build,
            "host_compiler": host_compiler,
            "instructions": instructions,
            "paths": paths,
            "path_blocks": path_blocks,
            "code": code,
            "plugin_problem": plugin_problem,
            "elf": elf.read_bytes(),
            "qemu_wall": qemu_wall,
            "build_wall": build_wall,
        }


def run_pil(
    board_name: str,
    scenario,
    steps: int | None = None,
    seed: int = 0,
    precision: str | None = None,
    opt: str = "-O2",
    block: int = DEFAULT_BLOCK,
    count: bool = True,
    exp: str | None = None,
    command: str = "python -m smcimm pil",
    work: Path | None = None,
) -> PilResult:
    """Run the experiment with the firmware step on ``board_name``'s QEMU board and compare it with the
    host backend of the same precision.

    Parameters
    ----------
    board_name : str
        A key of :data:`smcimm.targets.boards.BOARDS`.
    scenario : smcimm.sim.scenario.Scenario
        The experiment (its controller must be the generated tree's: no controller-side variant).
    steps : int or None
        Steps run (the first ones of the scenario's horizon); None: all of it.
    seed : int
        Noise seed (:func:`smcimm.sim.plant.draw_noise`).
    precision : {"single", "double"} or None
        The embedded API; None: the board's (:attr:`Board.precision`).
    opt : str
        Optimisation flag of the target build.
    block : int
        Steps per semihosting exchange (1: one read and one write per step).
    count : bool
        Count each step's instructions with the QEMU plugin.
    exp : {"own", "libm"} or None
        The firmware's exp: the file's own (``smcimm_exp``, as shipped) or the C library's
        (``-DSMCIMM_LIBM_EXP``); None: the one the host backend of ``precision`` runs (single: the
        file's own, the single backend compiles the same file; double: the library's, CasADi's step
        calls ``exp``), so that the comparison is of the same arithmetic.
    command : str
        The command line recorded in the provenance.
    work : Path or None
        Parent of the temporary build directory.
    """
    started = time.perf_counter()
    board = BOARDS[board_name]
    tools = build.find_toolchain()
    precision = precision or board.precision
    exp = exp or HOST_EXP[precision]
    libm_exp = exp == "libm"
    api = build.api_files(precision)
    if api is None:
        raise build.TargetError(
            f"{build.GENERATED_DIR}: no {precision}-precision embedded API; run python -m codegen"
        )
    if needs_variant(scenario):
        raise build.TargetError(
            f"{scenario.path}: the firmware is the generated tree's controller; a scenario whose "
            "controller needs a variant tree (modelling_error.where = 'controller' or controller.gain "
            "= 'certified') cannot run in the loop"
        )
    n = scenario.time.steps if steps is None else int(steps)
    if not 1 <= n <= scenario.time.steps:
        raise build.TargetError(f"steps: expected 1..{scenario.time.steps}, got {n}")
    header, records, context = pil_inputs(scenario, seed, precision, n)
    backend = get_backend("compiled", precision=precision)
    host_started = time.perf_counter()
    host = simulate(scenario, seed, backend=backend, setup=context["setup"], run=context["run"])
    host_wall = time.perf_counter() - host_started
    r = host.smc_imm_mu.shape[1]
    ran = _run_on_target(
        board, api, tools, header + records.tobytes(), n, r, opt, block, libm_exp, count, work
    )
    out, instructions, path_blocks = ran["out"], ran["instructions"], ran["path_blocks"]
    target = {
        "smc_x": out["x_smc"],
        "smc_u": out["u_smc"],
        "smc_imm_x": out["x_imm"],
        "smc_imm_u": out["u_imm"],
        "smc_imm_mu": out["mu"],
        "smc_imm_skipped": out["skipped"] != 0,
    }
    comparison = compare_runs(target, host)
    timeseries = _target_timeseries(host, target, context["inputs"], n)
    per_seed = [seed_metrics(timeseries, seed, mode_names=scenario.matrices.mode_names)]
    metrics = dataclasses.replace(
        aggregate_metrics(per_seed, scenario.name, n, f"pil:{board.name}"),
        provenance=_provenance(scenario, board, precision, command),
    )
    document = json.loads(json.dumps(_plain(metrics), allow_nan=True))
    kinds = np.where(
        np.arange(n) == 0,
        "smc_imm_first",
        np.where(target["smc_imm_skipped"], "smc_imm_held", "smc_imm_valid"),
    )
    pil = {
        "board": board.name,
        "machine": f"qemu-system-arm -M {board.machine}",
        "qemu_version": qemu_version(),
        "precision": precision,
        "compiler": build.compiler_version(tools["arm-none-eabi-gcc"]),
        "compiler_flags": [*build.target_flags(board, opt), *(["-DSMCIMM_LIBM_EXP"] if libm_exp else [])],
        "exp": "the C library's (-DSMCIMM_LIBM_EXP)" if libm_exp else "the file's own (smcimm_exp)",
        "steps": n,
        "seed": seed,
        "host_backend": f"compiled, precision {precision}",
        "bit_identical": comparison["bit_identical"],
        "max_abs_difference": comparison["max_abs_difference"],
        "first_differing_step": comparison["first_differing_step"],
        "host_build_bit_identical": ran["host_build"].tobytes() == out.tobytes(),
        "host_build": f"the same driver and controller compiled with {ran['host_compiler']} {opt} "
        f"{' '.join(build.HOST_FLAGS)} for the host, run on the same input file",
        "exchange": f"{block} step(s) per semihosting SYS_READ of inputs and SYS_WRITE of outputs",
        "plant": "on the target, double (generated/smcimm_plant.h)",
        "instructions_per_step": None
        if instructions is None
        else instruction_statistics(instructions, kinds),
        "instruction_counting": ran["plugin_problem"]
        or "QEMU TCG plugin (insn_plugin.c): executed blocks' instructions between drv_mark_begin and "
        "drv_mark_end around each step call (includes the call's argument set-up and result store)",
        "distinct_paths": None if path_blocks is None else len(path_blocks),
        "wall_time_s": {
            "total": None,
            "qemu": ran["qemu_wall"],
            "host_backend": host_wall,
            "build": ran["build_wall"],
        },
    }
    if instructions is not None:
        sample_time = load_manifest(context["setup"].generated_dir).sample_time
        pil |= pil_cycles(board, ran["code"], ran["paths"], path_blocks, kinds, sample_time, precision)
    pil["wall_time_s"]["total"] = time.perf_counter() - started
    document["pil"] = pil
    return PilResult(document, instructions, ran["paths"], path_blocks, ran["elf"])


def _plain(value):
    """Mappings and sequences of a metrics record as plain dicts and lists (non-finite floats: None)."""
    if isinstance(value, dict) or hasattr(value, "keys"):
        return {key: _plain(value[key]) for key in value.keys()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def _provenance(scenario, board: Board, precision: str, command: str) -> dict:
    """Provenance of the scenario files and the generated tree, as reproduce records it."""
    return provenance(scenario, f"pil:{board.name}", command, precision=precision)


def _target_timeseries(host, target: dict, inputs, n: int):
    """The host run's timeseries with the target's logged arrays (the first ``n`` steps), measures None."""
    sliced = {key: np.asarray(getattr(host, key))[:n] for key in ("t", "mode", "xd")}
    return dataclasses.replace(
        host,
        **sliced,
        smc_x=target["smc_x"],
        smc_z=target["smc_x"] + inputs.measurement_noise[:n],
        smc_u=target["smc_u"],
        smc_imm_x=target["smc_imm_x"],
        smc_imm_z=target["smc_imm_x"] + inputs.measurement_noise[:n],
        smc_imm_u=target["smc_imm_u"],
        smc_imm_mu=target["smc_imm_mu"],
        smc_imm_skipped=target["smc_imm_skipped"],
        xd_final=inputs.desired[n].copy(),
        measures=None,
    )


def write_pil_outputs(result: PilResult, out: Path) -> list[Path]:
    """Write into ``out``, each file atomically: ``metrics.json``; ``pil.elf``, the driver that ran;
    with counts, ``instructions.npz``: ``instructions`` (N, 2) uint32, ``paths`` (N, 2) uint32 (column
    0 the SMC-IMM call, column 1 the SMC call), ``path_blocks_offsets`` (P+1,) and ``path_blocks``
    (blocks, 2) uint32 (block start address, instructions): path p is rows offsets[p]:offsets[p+1]."""
    out = Path(out)
    written = [
        write_file_atomically(
            out / "metrics.json", json.dumps(result.metrics, indent=2, allow_nan=False) + "\n"
        ),
        write_file_atomically(out / "pil.elf", result.elf),
    ]
    if result.instructions is not None:
        offsets = np.cumsum([0, *(len(p) for p in result.path_blocks)])
        blocks = np.concatenate(result.path_blocks) if result.path_blocks else np.zeros((0, 2), np.uint32)
        archive = io.BytesIO()
        np.savez(
            archive,
            instructions=result.instructions,
            paths=result.paths,
            path_blocks_offsets=offsets,
            path_blocks=blocks,
        )
        written.append(write_file_atomically(out / "instructions.npz", archive.getvalue()))
    return written


def load_instructions(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Read an ``instructions.npz`` of :func:`write_pil_outputs`.

    Returns
    -------
    instructions, paths : ndarray of uint32, shape (N, 2)
        Per step, the SMC-IMM (column 0) and SMC (column 1) call's instructions and path index.
    path_blocks : list of ndarray of uint32, shape (blocks, 2)
        Per path, its executed blocks in order: start address, instructions.
    """
    with np.load(path) as data:
        offsets, blocks = data["path_blocks_offsets"], data["path_blocks"]
        return (
            data["instructions"],
            data["paths"],
            [blocks[offsets[p] : offsets[p + 1]] for p in range(len(offsets) - 1)],
        )
