"""The whole closed loop in compiled C: :func:`rollout_compiled` and the ``"compiled"`` backend.

One call runs N steps of plant + controller inside C (the generated loops of
``generated/smcimm_rollout.c``, loaded with ``casadi.external``); a horizon is split into chunks of
10^4, 10^3, ... steps (its decimal digits), each continuing from the previous chunk's final state.
Inputs and outputs are passed as numpy memory (no per-step Python).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from codegen import closed_loop as cl
from codegen.cgen import ROLLOUT_CHUNKS, rollout_name
from codegen.controller import ControllerModel, tuning_layout, tuning_size
from codegen.embedded import MAX_Z_LIMIT as _MAX_Z_LIMIT   # the embedded API's bound, the same check
from smcimm.compiled.library import library_for_model, load_function

__all__ = ["RolloutError", "Tuning", "ImmInit", "rollout_compiled", "default_model"]


class RolloutError(RuntimeError):
    """The compiled rollout rejected its inputs (e.g. a mode index outside the plant table)."""


def _default_transition(r: int) -> np.ndarray:
    if r == 1:
        return np.ones((1, 1))
    Pi = np.full((r, r), (1.0 - 0.999) / (r - 1))
    np.fill_diagonal(Pi, 0.999)
    return Pi


@dataclass(frozen=True, eq=False)
class Tuning:
    """Runtime settings of the compiled steps (no recompilation when they change).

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
    transition : ndarray (r, r) or None
        Markov matrix (rows = from); default 0.999 on the diagonal.
    Q, R : ndarray (3, 3)
        IMM process and measurement noise covariances (symmetric).
    z_limit : float
        Measurement validity bound (issue 5): a component with ``|z_i| > z_limit`` is treated like a
        non-finite one (held, IMM update skipped, flagged); ``0 < z_limit <= 1e10``.
    """

    epsilon: float = 0.01
    u_max: float = 1000.0
    v_max: np.ndarray = field(default_factory=lambda: np.full(3, 3e-3))
    mu_floor: float = 1e-6
    use_estimate: bool = False
    transition: np.ndarray | None = None
    Q: np.ndarray = field(default_factory=lambda: 1e-6 * np.eye(3))
    R: np.ndarray = field(default_factory=lambda: 1e-6 * np.eye(3))
    z_limit: float = 1e6

    def vector(self, n_modes: int) -> np.ndarray:
        """The packed tuning vector of :func:`codegen.controller.tuning_layout`."""
        layout, v = tuning_layout(n_modes), np.zeros(tuning_size(n_modes))
        Pi = _default_transition(n_modes) if self.transition is None else np.asarray(self.transition, float)
        values = {"epsilon": self.epsilon, "u_max": self.u_max, "v_max": self.v_max,
                  "mu_floor": self.mu_floor, "use_estimate": 1.0 if self.use_estimate else 0.0,
                  "transition": Pi.reshape(-1), "Q": np.asarray(self.Q, float).reshape(-1),
                  "R": np.asarray(self.R, float).reshape(-1), "z_limit": self.z_limit}
        for name, value in values.items():
            v[layout[name]] = value
        if not 0.0 < self.z_limit <= _MAX_Z_LIMIT:          # first: names z_limit even if it is NaN
            raise ValueError(f"tuning: z_limit must be in (0, {_MAX_Z_LIMIT:g}], got {self.z_limit!r}")
        if not np.isfinite(v).all() or self.epsilon <= 0 or self.u_max <= 0 or (v[layout["v_max"]] < 0).any():
            raise ValueError("tuning: epsilon and u_max must be > 0, v_max >= 0, all finite")
        if not np.allclose(Pi.sum(axis=1), 1.0, rtol=0, atol=1e-9) or (Pi < 0).any():
            raise ValueError("tuning: transition rows must be >= 0 and sum to 1")
        return v

    @classmethod
    def from_models(cls, models) -> "Tuning":
        """From a ``smcimm.simulate.ControllerModels``."""
        if models.smc.z_limit != models.imm.z_limit:
            raise ValueError("tuning: the compiled steps have one z_limit; the SMC and IMM configs differ "
                             f"({models.smc.z_limit!r} != {models.imm.z_limit!r})")
        return cls(epsilon=models.smc.epsilon, u_max=models.smc.u_max, v_max=np.array(models.smc.v_max),
                   mu_floor=models.imm.mu_floor, use_estimate=models.controller_input == "estimate",
                   transition=np.array(models.imm.transition), Q=np.array(models.imm.Q),
                   R=np.array(models.imm.R), z_limit=models.imm.z_limit)


@dataclass(frozen=True, eq=False)
class ImmInit:
    """Initial IMM state: every mode filter at ``(x0_est, P0)``, probabilities ``mu0``."""

    x0_est: np.ndarray
    P0: np.ndarray = field(default_factory=lambda: 1e-6 * np.eye(3))
    mu0: np.ndarray | None = None


def default_model() -> ControllerModel:
    """The controller constants of ``generated/eha_matrices.json``."""
    from smcimm.matrices import load_matrices

    return ControllerModel.from_document(load_matrices())


def _initial_state(controller: str, x0: np.ndarray, imm: ImmInit, r: int) -> np.ndarray:
    x0_est = np.asarray(imm.x0_est, float).reshape(3)
    if controller == "smc":
        return cl.initial_state(controller, x0, x0_est)
    mu0 = np.eye(r)[0] if imm.mu0 is None else np.asarray(imm.mu0, float).reshape(r)
    if (mu0 < 0).any() or not np.isclose(mu0.sum(), 1.0, rtol=0, atol=1e-9):
        raise ValueError("mu0 must be >= 0 and sum to 1")
    return cl.initial_state(controller, x0, x0_est, mu0 / mu0.sum(), imm.P0)


def _arrays(xd, W, V, mode_index, n_plant: int) -> tuple[np.ndarray, ...]:
    """Validated C-contiguous float arrays: numpy (N, 3) is CasADi's column-major 3 x N, no copy."""
    xd, W, V = (np.ascontiguousarray(a, dtype=float) for a in (xd, W, V))
    n = len(W)
    if xd.shape != (n + 1, 3) or W.shape != (n, 3) or V.shape != (n, 3) or np.shape(mode_index) != (n,):
        raise ValueError(f"expected xd (N+1, 3), W, V (N, 3), mode_index (N,); got {xd.shape}, "
                         f"{W.shape}, {V.shape}, {np.shape(mode_index)}")
    given = np.asarray(mode_index)
    mode = np.ascontiguousarray(given, dtype=float)
    # Integer input needs no integrality test (the pass over N that would cost most of this check).
    fractional = not np.issubdtype(given.dtype, np.integer) and bool((mode != np.round(mode)).any())
    if n and (mode.min() < 0 or mode.max() >= n_plant or fractional):
        raise ValueError(f"mode_index must be integers in [0, {n_plant})")
    return xd, W, V, mode


def _output_arrays(n: int, rows: tuple[int, ...]) -> tuple[list[np.ndarray], np.ndarray]:
    """The per-step outputs (``(n, rows)``, or ``(n,)`` for one row) and z ``(n, 3)`` as views of one
    block. One large allocation gets transparent huge pages where the system offers them (numpy asks
    for them from 4 MiB): the first writes then fault far fewer pages than into separate small arrays
    (measured 0.14 ms instead of 1.8 ms for the 80,000-step outputs)."""
    block = np.empty(n * (sum(rows) + 3))
    views, start = [], 0
    for size in (*rows, 3):
        view = block[start:start + n * size]
        views.append(view.reshape(n, size) if size > 1 else view)
        start += n * size
    return views[:-1], views[-1]


def _run_chunks(library: Path, controller: str, state: np.ndarray, constants: tuple[np.ndarray, ...],
                sequences: tuple[np.ndarray, ...], outputs: list[np.ndarray]) -> np.ndarray:
    """Evaluate the chunk rollouts in place; returns the final closed-loop state."""
    xd, W, V, mode = sequences
    states = [np.array(state, dtype=float), np.empty_like(state, dtype=float)]
    k, n = 0, len(mode)
    for size in ROLLOUT_CHUNKS:
        if n - k < size:
            continue
        buffer, evaluate = load_function(str(library), rollout_name(controller, size)).buffer()
        for i, value in enumerate(constants, start=1):
            buffer.set_arg(i, memoryview(value))
        while n - k >= size:
            for i, value in enumerate((states[0], None, None, xd[k:k + size + 1], W[k:k + size],
                                       V[k:k + size], mode[k:k + size])):
                if value is not None:
                    buffer.set_arg(i, memoryview(value))
            for i, value in enumerate([*(o[k:k + size] for o in outputs), states[1]]):
                buffer.set_res(i, memoryview(value))
            evaluate()
            if buffer.ret() != 0:
                raise RolloutError(f"{rollout_name(controller, size)} failed at steps {k}..{k + size - 1}")
            states.reverse()
            k += size
    return states[0]


def rollout_compiled(controller: str, xd, W, V, mode_index, plant_coefficients, x0, imm: ImmInit,
                     tuning: Tuning = Tuning(), model: ControllerModel | None = None,
                     library: str | Path | None = None) -> dict[str, np.ndarray]:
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
        ``smcimm.plant.coefficient_table`` layout.
    x0 : ndarray (3,)
        Plant initial state.
    imm : ImmInit
        ``x0_est`` (also the initial hold vector of both controllers), ``P0``, ``mu0``.
    tuning : Tuning
    model : ControllerModel, optional
        Baked controller constants (default: the generated matrices); another model is compiled once.
    library : str or Path, optional
        A library built by :func:`smcimm.compiled.build_library` for ``model``.

    Returns
    -------
    dict of ndarray
        ``x`` (N, 3) state at step k, ``z`` (N, 3) = x + V, ``u`` (N,); SMC-IMM also ``mu`` (N, r)
        (``mu[0] = mu0``) and ``skipped`` (N,) bool (``skipped[0] = False``).
    """
    model = model if model is not None else default_model()
    r = model.n_modes
    table = np.ascontiguousarray(plant_coefficients, dtype=float)
    if table.ndim != 2 or table.shape != (r, cl.N_COEFFICIENTS):
        raise ValueError(f"plant_coefficients: expected shape ({r}, {cl.N_COEFFICIENTS}), got {table.shape}")
    sequences = _arrays(xd, W, V, mode_index, r)
    state = _initial_state(controller, np.asarray(x0, float).reshape(3), imm, r)
    n = len(sequences[3])
    outputs, z = _output_arrays(n, cl.output_rows(controller, r))
    if library is None:
        library = library_for_model(model)
    _run_chunks(Path(library), controller, state, (tuning.vector(r), table.reshape(-1)), sequences, outputs)
    np.add(outputs[0], sequences[2], out=z)
    result = {"x": outputs[0], "z": z, "u": outputs[1]}
    if controller == "smc_imm":
        result["mu"] = outputs[2]
        result["skipped"] = outputs[3] > 0.5
    return result
