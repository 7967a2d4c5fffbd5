"""Single-precision simulation backend: the closed loop through the firmware's float32 API.

The controller runs as ``generated/smcimm_embedded_f32.c``, the exact file a Cortex-M4F compiles
(every controller operation in IEEE-754 binary32); the plant (5.1)-(5.3) stays in double, with the
double rollout's coefficient table and statements (``generated/smcimm_plant.h``, emitted from the same
CasADi graph; it is the simulated physics, not firmware).
The loop is C (``c/f32_rollout.c``, shipped with this package), compiled once with
:mod:`smcimm.sim.compiled.toolchain` into ``<build dir>/libsmcimm_f32_<source hash>_<digest>.so`` and
called with ctypes on numpy arrays: no Python per step. Outputs have the shapes and dtypes of the
double rollouts (:func:`smcimm.sim.compiled.rollout.rollout_compiled`).

Tuning: the double tuning of the setup, rounded to float once. The float API accepts
``z_limit <= `` its manifest bound (``embedded.single.max_z_limit``, 500); a larger setting (the
paper's 1e6) is capped to that bound, as the API's default tuning does. Where host and MCU can still
differ: the float math library (``expf``, ``sqrtf``; glibc vs newlib, at most an ulp).
"""

from __future__ import annotations

import ctypes
import hashlib
import sys
from pathlib import Path

import numpy as np

from smcimm.io.generated_manifest import Manifest, check_current, load_manifest
from smcimm.sim.compiled.backend import CompiledBackend
from smcimm.sim.compiled.library import LibraryError, LibraryPolicy, LibraryRefusedError
from smcimm.sim.compiled.rollout import (
    ImmInit,
    RolloutError,
    Tuning,
    closed_loop_state,
    rollout_arrays,
    tuning_vector,
)
from smcimm.sim.compiled.toolchain import STRICT_FLAGS, CompileError, compile_c, find_compiler

__all__ = [
    "LOOP_SOURCE",
    "single_library_for",
    "single_tuning_vector",
    "SingleClosedLoop",
    "rollout_single",
    "SinglePrecisionBackend",
    "single_backend",
]

#: The runtime's C loop around the float API (package data).
LOOP_SOURCE = Path(__file__).resolve().parent / "c" / "f32_rollout.c"
#: Field order of the float API's tuning struct, which the loop unpacks from the double vector.
_TUNING_ORDER = ("epsilon", "u_max", "v_max", "mu_floor", "use_estimate", "z_limit", "transition", "Q", "R")
_DOUBLE_P = ctypes.POINTER(ctypes.c_double)


def _embedded(manifest: Manifest) -> dict:
    try:
        return manifest.document["embedded"]["single"]
    except KeyError:
        raise LibraryError(
            f"{manifest.directory}: the manifest lists no single-precision embedded API; "
            "run `python -m codegen`"
        ) from None


def single_library_for(
    generated_dir: str | Path | None = None, policy: LibraryPolicy = LibraryPolicy()
) -> Path:
    """The library of the float API of a (current) generated tree and :data:`LOOP_SOURCE`, built when
    missing unless ``policy.build`` is False. Its name carries the tree's source hash and a digest of
    the sources and flags (a path never changes content).

    Raises
    ------
    smcimm.io.generated_manifest.StaleGeneratedError, LibraryError, LibraryRefusedError,
    smcimm.sim.compiled.toolchain.CompileError
    """
    manifest = load_manifest(generated_dir)
    check_current(manifest)
    names = [n for n in _embedded(manifest)["files"] if n.endswith(".c")]
    sources = [manifest.directory / n for n in names] + [LOOP_SOURCE]
    missing = [str(p) for p in sources if not p.is_file()]
    if missing:
        raise LibraryError(f"{missing[0]}: missing; run `python -m codegen`")
    flags = [f for f in STRICT_FLAGS if f != "-O2"]
    digest = hashlib.sha256()
    headers = [n for n in _embedded(manifest)["files"] if n.endswith(".h")] + [manifest.plant_header]
    for path in [*sources, *(manifest.directory / n for n in headers)]:
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    digest.update(b"\0".join(f.encode() for f in (*flags, *policy.settings.flags)))
    source = manifest.source_hash[len("sha256:") :][:16]
    path = policy.library_dir / f"libsmcimm_f32_{source}_{digest.hexdigest()[:16]}.so"
    if path.is_file():
        return path
    if not policy.build:
        raise LibraryRefusedError(
            f"--no-build: no single-precision library of the current sources in "
            f"{policy.library_dir}: expected {path.name}; drop --no-build"
        )
    find_compiler(policy.settings)
    print(
        f"smcimm: compiling the single-precision closed loop into {path.parent} ...",
        file=sys.stderr,
        flush=True,
    )
    try:
        compile_c(
            sources,
            path,
            shared=True,
            flags=flags,
            include_dirs=[manifest.directory],
            settings=policy.settings,
        )
    except CompileError:
        if policy.settings.portable() == policy.settings:
            raise
        compile_c(
            sources,
            path,
            shared=True,
            flags=flags,
            include_dirs=[manifest.directory],
            settings=policy.settings.portable(),
        )
    return path


def _load(library: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(library))
    lib.smcimm_f32_loop_size.restype = ctypes.c_size_t
    lib.smcimm_f32_loop_init.argtypes = [ctypes.c_void_p, ctypes.c_int, *[_DOUBLE_P] * 5]
    lib.smcimm_f32_loop_run.argtypes = [
        ctypes.c_void_p,
        ctypes.c_long,
        _DOUBLE_P,
        ctypes.c_int,
        _DOUBLE_P,
        _DOUBLE_P,
        _DOUBLE_P,
        ctypes.POINTER(ctypes.c_int),
        _DOUBLE_P,
        _DOUBLE_P,
        _DOUBLE_P,
        ctypes.POINTER(ctypes.c_uint8),
        _DOUBLE_P,
    ]
    return lib


def single_tuning_vector(tuning: Tuning, manifest: Manifest) -> np.ndarray:
    """The double tuning vector (validated as for the double steps) with z_limit capped to the float
    API's bound; raises ValueError if the manifest's layout is not the float struct's field order."""
    layout = manifest.tuning_layout
    if tuple(sorted(layout, key=lambda name: layout[name].start)) != _TUNING_ORDER:
        raise ValueError(
            f"{manifest.directory}: tuning layout {tuple(layout)} is not the float API's {_TUNING_ORDER}"
        )
    values = tuning.values(manifest)
    values["z_limit"] = single_z_limit(values["z_limit"], manifest)
    return tuning_vector(values, manifest)


def single_z_limit(z_limit: float, manifest: Manifest) -> float:
    """The measurement validity bound the float API applies: ``z_limit`` capped at its bound."""
    return min(float(z_limit), float(_embedded(manifest)["max_z_limit"]))


def _ptr(array: np.ndarray | None, kind=_DOUBLE_P):
    return None if array is None else array.ctypes.data_as(kind)


class SingleClosedLoop:
    """One continuous closed loop (float32 controller, double plant), run block after block.

    Parameters as :class:`smcimm.sim.compiled.rollout.ClosedLoopStream`; ``library`` defaults to
    :func:`single_library_for` of the tree. Consecutive :meth:`advance` calls are one rollout.
    """

    def __init__(
        self,
        controller: str,
        plant_coefficients,
        x0,
        imm: ImmInit,
        tuning: Tuning = Tuning(),
        generated_dir: str | Path | None = None,
        library: str | Path | None = None,
    ) -> None:
        manifest = load_manifest(generated_dir)
        if controller not in ("smc", "smc_imm"):
            raise ValueError(f"controller must be 'smc' or 'smc_imm', got {controller!r}")
        table = np.ascontiguousarray(plant_coefficients, dtype=float)
        if table.ndim != 2 or table.shape[1] != manifest.plant_coefficients or len(table) < 1:
            raise ValueError(
                f"plant_coefficients: expected shape (r, {manifest.plant_coefficients}), got {table.shape}"
            )
        self.manifest, self.controller, self.table = manifest, controller, table
        state = closed_loop_state(manifest, "smc_imm", x0, imm)  # validates mu0; its layout gives P0 and mu0
        self._lib = _load(Path(library) if library is not None else single_library_for(manifest.directory))
        self._buffer = ctypes.create_string_buffer(self._lib.smcimm_f32_loop_size())
        vector = single_tuning_vector(tuning, manifest)
        P0 = np.ascontiguousarray(np.asarray(imm.P0, float).reshape(9))
        x0 = np.ascontiguousarray(np.asarray(x0, float).reshape(3))
        x0_est = np.ascontiguousarray(np.asarray(imm.x0_est, float).reshape(3))
        mu0 = np.ascontiguousarray(state[manifest.state_layout("smc_imm")["mu"]])
        status = self._lib.smcimm_f32_loop_init(
            self._buffer,
            int(controller == "smc_imm"),
            _ptr(vector),
            _ptr(x0),
            _ptr(x0_est),
            _ptr(P0),
            _ptr(mu0),
        )
        if status:
            raise RolloutError(f"the float API rejected the tuning or initial state (status {status})")
        self._x = x0.copy()  # the plant state after the last block (the loop writes it at each run's end)

    def plant_state(self) -> np.ndarray:
        """x_k of the plant at the next step [m, m/s, m/s^2] (a copy)."""
        return self._x.copy()

    def advance(self, xd, W, V, mode_index) -> dict[str, np.ndarray]:
        """Run the next n steps; inputs and outputs as :func:`rollout_single`."""
        r = self.manifest.n_modes
        xd, W, V, mode = rollout_arrays(xd, W, V, mode_index, len(self.table))
        n = len(mode)
        modes = np.ascontiguousarray(mode, dtype=np.intc)
        x, u = np.empty((n, 3)), np.empty(n)
        imm = self.controller == "smc_imm"
        mu, skipped = (np.empty((n, r)), np.zeros(n, dtype=np.uint8)) if imm else (None, None)
        status = self._lib.smcimm_f32_loop_run(
            self._buffer,
            n,
            _ptr(self.table),
            len(self.table),
            _ptr(xd),
            _ptr(W),
            _ptr(V),
            _ptr(modes, ctypes.POINTER(ctypes.c_int)),
            _ptr(x),
            _ptr(u),
            _ptr(mu),
            _ptr(skipped, ctypes.POINTER(ctypes.c_uint8)),
            _ptr(self._x),
        )
        if status:
            raise RolloutError(f"the single-precision closed loop failed (status {status})")
        result = {"x": x, "z": x + V, "u": u}
        if imm:
            result["mu"], result["skipped"] = mu, skipped.view(bool)
        return result


def rollout_single(
    controller: str,
    xd,
    W,
    V,
    mode_index,
    plant_coefficients,
    x0,
    imm: ImmInit,
    tuning: Tuning = Tuning(),
    generated_dir: str | Path | None = None,
    library: str | Path | None = None,
) -> dict[str, np.ndarray]:
    """:func:`smcimm.sim.compiled.rollout.rollout_compiled` with the float32 controller of the firmware.

    Returns
    -------
    dict of ndarray
        ``x`` (N, 3), ``z`` (N, 3) = x + V (double), ``u`` (N,) (float values widened); SMC-IMM also
        ``mu`` (N, r) and ``skipped`` (N,) bool.
    """
    return SingleClosedLoop(controller, plant_coefficients, x0, imm, tuning, generated_dir, library).advance(
        xd, W, V, mode_index
    )


class SinglePrecisionBackend(CompiledBackend):
    """The ``compiled`` backend with ``precision="single"``: the float32 API in the loop."""

    precision = "single"
    build_library = staticmethod(single_library_for)
    rollout_function = staticmethod(rollout_single)
    stream_class = SingleClosedLoop

    def hold_limit(self, setup) -> float:
        """The measurement validity bound the float API applies (:func:`single_z_limit`)."""
        return single_z_limit(setup.smc.z_limit, load_manifest(setup.generated_dir))


def single_backend(policy: LibraryPolicy = LibraryPolicy()) -> SinglePrecisionBackend:
    """Factory: resolves (builds, unless ``policy.build`` is False) the library of generated/ up front."""
    backend = SinglePrecisionBackend(policy=policy)
    backend.library()
    return backend
