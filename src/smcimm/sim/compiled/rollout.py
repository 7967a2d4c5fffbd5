"""The whole closed loop in compiled C: :func:`rollout_compiled`.

One call runs N steps of plant + controller inside C (the generated loops of
``generated/smcimm_rollout.c``, loaded with ``casadi.external``); a horizon is split into chunks of
10^4, 10^3, ... steps (its decimal digits; the manifest lists them), each continuing from the previous
chunk's final state. Inputs and outputs are passed as numpy memory (no per-step Python). Every layout
(tuning vector, closed-loop state, per-step outputs) is read from the tree's manifest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smcimm.io.generated_manifest import Manifest, load_manifest
from smcimm.sim.compiled.library import library_for, load_function

__all__ = [
    "RolloutError",
    "Tuning",
    "ImmInit",
    "tuning_vector",
    "closed_loop_state",
    "rollout_arrays",
    "output_arrays",
    "named_outputs",
    "ClosedLoopStream",
    "rollout_compiled",
    "chunk_calls",
]


class RolloutError(RuntimeError):
    """The compiled rollout rejected its inputs (e.g. a mode index outside the plant table)."""


@dataclass(frozen=True, eq=False)
class Tuning:
    """Runtime settings of the compiled steps (no recompilation when they change). A field left None
    takes the manifest's default (``model/eha/scenarios/paper.toml``, [controller] and [imm]).

    Attributes
    ----------
    epsilon, u_max : float
        (2.9)-(2.10) constant (> 0) and input saturation [rad/s] (> 0).
    v_max : ndarray (3,)
        Noise bound of (2.10).
    mu_floor : float
        Mode-probability floor.
    use_estimate : bool
        SMC-IMM acts on the IMM combined estimate (3.9) instead of the held measurement.
    transition : ndarray (r, r)
        Markov matrix (rows = from).
    Q, R : ndarray (3, 3)
        IMM process and measurement noise covariances (symmetric).
    z_limit : float
        Measurement validity bound: a component with ``|z_i| > z_limit`` is treated like a non-finite
        one (held, IMM update skipped, flagged); ``0 < z_limit <=`` the manifest's ``max_z_limit``.
    """

    epsilon: float | None = None
    u_max: float | None = None
    v_max: Any = None
    mu_floor: float | None = None
    use_estimate: bool | None = None
    transition: Any = None
    Q: Any = None
    R: Any = None
    z_limit: float | None = None

    def values(self, manifest: Manifest) -> dict[str, Any]:
        """Every field, None replaced by the manifest's default."""
        defaults = manifest.default_tuning
        return {
            name: defaults[name] if getattr(self, name) is None else getattr(self, name)
            for name in manifest.tuning_layout
        }

    def vector(self, manifest: Manifest | None = None) -> np.ndarray:
        """The packed tuning vector of ``manifest``'s layout (default: the generated tree's)."""
        return tuning_vector(self.values(manifest or load_manifest()), manifest or load_manifest())

    @classmethod
    def from_setup(cls, setup) -> Tuning:
        """From a ``smcimm.sim.run_setup.ControllerSetup``."""
        if setup.smc.z_limit != setup.imm.z_limit:
            raise ValueError(
                "tuning: the compiled steps have one z_limit; the SMC and IMM configs differ "
                f"({setup.smc.z_limit!r} != {setup.imm.z_limit!r})"
            )
        return cls(
            epsilon=setup.smc.epsilon,
            u_max=setup.smc.u_max,
            v_max=np.array(setup.smc.v_max),
            mu_floor=setup.imm.mu_floor,
            use_estimate=setup.controller_input == "estimate",
            transition=np.array(setup.imm.transition),
            Q=np.array(setup.imm.Q),
            R=np.array(setup.imm.R),
            z_limit=setup.imm.z_limit,
        )


def tuning_vector(values: dict[str, Any], manifest: Manifest) -> np.ndarray:
    """Validate and pack tuning ``values`` (every field of the layout) into the C steps' vector.

    Raises
    ------
    ValueError
        A value out of range (the message names it).
    """
    layout, v = manifest.tuning_layout, np.zeros(manifest.tuning_size)
    for name, value in values.items():
        if name == "use_estimate":
            value = 1.0 if value else 0.0
        v[layout[name]] = np.asarray(value, dtype=float).reshape(-1)
    z_limit, limit = values["z_limit"], manifest.max_z_limit
    if not 0.0 < z_limit <= limit:  # first: names z_limit even if it is NaN
        raise ValueError(f"tuning: z_limit must be in (0, {limit:g}], got {z_limit!r}")
    if (
        not np.isfinite(v).all()
        or values["epsilon"] <= 0
        or values["u_max"] <= 0
        or (v[layout["v_max"]] < 0).any()
    ):
        raise ValueError("tuning: epsilon and u_max must be > 0, v_max >= 0, all finite")
    Pi = v[layout["transition"]].reshape(manifest.n_modes, manifest.n_modes)
    if not np.allclose(Pi.sum(axis=1), 1.0, rtol=0, atol=1e-9) or (Pi < 0).any():
        raise ValueError("tuning: transition rows must be >= 0 and sum to 1")
    return v


@dataclass(frozen=True, eq=False)
class ImmInit:
    """Initial IMM state: every mode filter at ``(x0_est, P0)``, probabilities ``mu0`` (default mode 0)."""

    x0_est: np.ndarray
    P0: np.ndarray = field(default_factory=lambda: 1e-6 * np.eye(3))
    mu0: np.ndarray | None = None


def closed_loop_state(manifest: Manifest, controller: str, x0, imm: ImmInit) -> np.ndarray:
    """Closed-loop state at k = 0 in the manifest's layout: plant at ``x0``; SMC holds ``x0_est``;
    SMC-IMM has every mode filter at ``(x0_est, P0)``, probabilities ``mu0``, not started."""
    layout, r = manifest.state_layout(controller), manifest.n_modes
    x0_est = np.asarray(imm.x0_est, float).reshape(3)
    state = np.zeros(manifest.state_size(controller))
    state[layout["x"]], state[layout["y_hold"]] = np.asarray(x0, float).reshape(3), x0_est
    if controller == "smc":
        return state
    mu0 = np.eye(r)[0] if imm.mu0 is None else np.asarray(imm.mu0, float).reshape(r)
    if (mu0 < 0).any() or not np.isclose(mu0.sum(), 1.0, rtol=0, atol=1e-9):
        raise ValueError("mu0 must be >= 0 and sum to 1")
    P0 = np.asarray(imm.P0, float).reshape(3, 3)
    for j in range(r):
        state[layout[f"P{j}"]] = [P0[a, c] for a, c in manifest.covariance_upper]
        state[layout[f"x{j}"]] = x0_est
    state[layout["mu"]] = mu0 / mu0.sum()
    return state


def rollout_arrays(xd, W, V, mode_index, n_plant: int) -> tuple[np.ndarray, ...]:
    """Validated C-contiguous float arrays ``(xd, W, V, mode)``: numpy (N, 3) is CasADi's column-major
    3 x N, no copy. ``mode_index`` must hold integers in ``[0, n_plant)``."""
    xd, W, V = (np.ascontiguousarray(a, dtype=float) for a in (xd, W, V))
    n = len(W)
    if xd.shape != (n + 1, 3) or W.shape != (n, 3) or V.shape != (n, 3) or np.shape(mode_index) != (n,):
        raise ValueError(
            f"expected xd (N+1, 3), W, V (N, 3), mode_index (N,); got {xd.shape}, "
            f"{W.shape}, {V.shape}, {np.shape(mode_index)}"
        )
    given = np.asarray(mode_index)
    mode = np.ascontiguousarray(given, dtype=float)
    # Integer input needs no integrality test (the pass over N that would cost most of this check).
    fractional = not np.issubdtype(given.dtype, np.integer) and bool((mode != np.round(mode)).any())
    if n and (mode.min() < 0 or mode.max() >= n_plant or fractional):
        raise ValueError(f"mode_index must be integers in [0, {n_plant})")
    return xd, W, V, mode


def output_arrays(n: int, rows: tuple[int, ...]) -> tuple[list[np.ndarray], np.ndarray]:
    """The per-step outputs (``(n, rows)``, or ``(n,)`` for one row) and z ``(n, 3)`` as views of one
    block. One large allocation gets transparent huge pages where the system offers them (numpy asks
    for them from 4 MiB): the first writes then fault far fewer pages than into separate small arrays."""
    block = np.empty(n * (sum(rows) + 3))
    views, start = [], 0
    for size in (*rows, 3):
        view = block[start : start + n * size]
        views.append(view.reshape(n, size) if size > 1 else view)
        start += n * size
    return views[:-1], views[-1]


def named_outputs(
    controller: str, outputs: list[np.ndarray], z: np.ndarray, n_modes: int
) -> dict[str, np.ndarray]:
    """The rollout outputs of :func:`output_arrays` by name, as :func:`rollout_compiled` returns them:
    ``x``, ``z``, ``u``, and for SMC-IMM ``mu`` (n, r) for any r, one mode included, and ``skipped``
    (bool)."""
    result = {"x": outputs[0], "z": z, "u": outputs[1]}
    if controller == "smc_imm":
        result["mu"] = outputs[2].reshape(len(outputs[1]), n_modes)
        result["skipped"] = outputs[3] > 0.5
    return result


def _run_chunks(
    manifest: Manifest,
    library: Path,
    controller: str,
    state: np.ndarray,
    constants: tuple[np.ndarray, ...],
    sequences: tuple[np.ndarray, ...],
    outputs: list[np.ndarray],
) -> np.ndarray:
    """Evaluate the chunk rollouts in place; returns the final closed-loop state."""
    xd, W, V, mode = sequences
    states = [np.array(state, dtype=float), np.empty_like(state, dtype=float)]
    k, n = 0, len(mode)
    for size in manifest.chunks:
        if n - k < size:
            continue
        name = manifest.rollout_name(controller, size)
        buffer, evaluate = load_function(str(library), name).buffer()
        for i, value in enumerate(constants, start=1):
            buffer.set_arg(i, memoryview(value))
        while n - k >= size:
            for i, value in enumerate(
                (
                    states[0],
                    None,
                    None,
                    xd[k : k + size + 1],
                    W[k : k + size],
                    V[k : k + size],
                    mode[k : k + size],
                )
            ):
                if value is not None:
                    buffer.set_arg(i, memoryview(value))
            for i, value in enumerate([*(o[k : k + size] for o in outputs), states[1]]):
                buffer.set_res(i, memoryview(value))
            evaluate()
            if buffer.ret() != 0:
                raise RolloutError(f"{name} failed at steps {k}..{k + size - 1}")
            states.reverse()
            k += size
    return states[0]


class ClosedLoopStream:
    """One continuous closed loop in compiled C, run block after block (bounded memory for long runs).

    Each :meth:`advance` continues from the closed-loop state the previous block ended in (plant,
    filters, probabilities, held measurement, last input), so consecutive blocks are one rollout:
    the same outputs as :func:`rollout_compiled` over the concatenated inputs.

    Parameters
    ----------
    controller : {"smc", "smc_imm"}
    plant_coefficients : ndarray (r, 15)
        ``smcimm.sim.plant.coefficient_table`` layout.
    x0 : ndarray (3,)
        Plant initial state.
    imm : ImmInit
    tuning : Tuning
    generated_dir : str or Path, optional
        The generated tree whose controller runs (default generated/).
    library : str or Path, optional
        The library of that tree (default :func:`smcimm.sim.compiled.library.library_for`).

    Attributes
    ----------
    manifest, controller, library
        The tree's manifest, the controller and the library that runs it.
    state : ndarray
        The closed-loop state the next block starts from (:func:`closed_loop_state`).
    constants : tuple of ndarray
        The rollout's constant arguments: the tuning vector and the flattened plant table.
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
        r, width = manifest.n_modes, manifest.plant_coefficients
        table = np.ascontiguousarray(plant_coefficients, dtype=float)
        if table.ndim != 2 or table.shape != (r, width):
            raise ValueError(f"plant_coefficients: expected shape ({r}, {width}), got {table.shape}")
        self.manifest, self.controller = manifest, controller
        self.state = closed_loop_state(manifest, controller, x0, imm)
        self.library = Path(library if library is not None else library_for(manifest.directory))
        self.constants = (tuning_vector(tuning.values(manifest), manifest), table.reshape(-1))

    def plant_state(self) -> np.ndarray:
        """x_k of the plant at the next step [m, m/s, m/s^2] (a copy)."""
        return self.state[self.manifest.state_layout(self.controller)["x"]].copy()

    def advance(self, xd, W, V, mode_index) -> dict[str, np.ndarray]:
        """Run the next n steps; ``xd`` (n+1, 3), ``W``, ``V`` (n, 3), ``mode_index`` (n,) as in
        :func:`rollout_compiled`, whose outputs it returns for these steps."""
        manifest = self.manifest
        r = manifest.n_modes
        sequences = rollout_arrays(xd, W, V, mode_index, r)
        n = len(sequences[3])
        outputs, z = output_arrays(n, manifest.output_rows(self.controller))
        self.state = _run_chunks(
            manifest, self.library, self.controller, self.state, self.constants, sequences, outputs
        )
        np.add(outputs[0], sequences[2], out=z)
        return named_outputs(self.controller, outputs, z, r)


def rollout_compiled(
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
    """Run the N-step closed loop (plant (5.1)-(5.3) + controller) in compiled C.

    Parameters
    ----------
    controller : {"smc", "smc_imm"}
    xd : ndarray (N+1, 3)
        Desired states x_{d,k}, k = 0..N.
    W, V : ndarray (N, 3)
        Process noise (already scaled, added to x_{k+1}) and measurement noise (z_k = x_k + v_k).
    mode_index : ndarray of int (N,)
        True plant mode of each step (row of ``plant_coefficients``).
    plant_coefficients : ndarray (r, 15)
        ``smcimm.sim.plant.coefficient_table`` layout.
    x0 : ndarray (3,)
        Plant initial state.
    imm : ImmInit
        ``x0_est`` (also the initial hold vector of both controllers), ``P0``, ``mu0``.
    tuning : Tuning
    generated_dir : str or Path, optional
        The generated tree whose controller runs (default the generated/ tree; a variant's from
        :func:`smcimm.sim.variant_trees.generate_variant`).
    library : str or Path, optional
        The library of that tree (default :func:`smcimm.sim.compiled.library.library_for`).

    Returns
    -------
    dict of ndarray
        ``x`` (N, 3) state at step k, ``z`` (N, 3) = x + V, ``u`` (N,); SMC-IMM also ``mu`` (N, r)
        (``mu[0] = mu0``) and ``skipped`` (N,) bool (``skipped[0] = False``).
    """
    return ClosedLoopStream(controller, plant_coefficients, x0, imm, tuning, generated_dir, library).advance(
        xd, W, V, mode_index
    )


def chunk_calls(stream: ClosedLoopStream, xd, W, V, mode_index):
    """A callable running the C chunk calls alone of ``stream``'s next block, from its current state,
    over inputs validated and outputs allocated once beforehand (the state is not advanced): the
    intrinsic cost of a rollout, for benchmarks."""
    sequences = rollout_arrays(xd, W, V, mode_index, stream.manifest.n_modes)
    outputs, _ = output_arrays(len(sequences[3]), stream.manifest.output_rows(stream.controller))
    state = stream.state.copy()

    def run() -> None:
        _run_chunks(
            stream.manifest, stream.library, stream.controller, state, stream.constants, sequences, outputs
        )

    return run
