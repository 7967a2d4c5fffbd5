"""The measured rollout: a whole horizon of one controller in one C call, its metrics accumulated in the loop.

``smcimm_measured_rollout`` of ``generated/smcimm_rollout.c`` (a plain C function of the library the
chunk rollouts live in, called with ctypes on numpy memory) runs the same closed-loop steps as
:func:`smcimm.sim.compiled.rollout.rollout_compiled` (same outputs, bit for bit) and fills the measures of
:mod:`smcimm.study.metrics_in_c`. The noise, plant table, trajectory and integer mode sequence are read where
they are (numpy (N, 3) C order is the loop's 3 x N); logged outputs are views of one block.
"""

from __future__ import annotations

import ctypes
import functools
import threading

import numpy as np

from smcimm.io.generated_manifest import Manifest
from smcimm.sim.compiled.rollout import RolloutError, named_outputs, output_arrays
from smcimm.study.metrics_in_c import measures_size
from smcimm.study.timeseries import RunMarks

__all__ = ["SYMBOL", "measured_function", "measured_rollout"]

#: The entry point in the library.
SYMBOL = "smcimm_measured_rollout"
_SCRATCH = threading.local()


@functools.cache
def measured_function(library: str):
    """The library's measured rollout (ctypes), or None if the library has none (an older tree)."""
    try:
        function = getattr(ctypes.CDLL(str(library)), SYMBOL)
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int, ctypes.c_longlong] + [ctypes.c_void_p] * 18
    function.restype = ctypes.c_int
    return function


def _scratch(n: int) -> np.ndarray:
    """2 n doubles of this thread, reused across runs (the loop's per-step terms of its pairwise sums)."""
    buffer = getattr(_SCRATCH, "buffer", None)
    if buffer is None or len(buffer) < 2 * n:
        buffer = _SCRATCH.buffer = np.empty(2 * n)
    return buffer


def _pointer(array: np.ndarray | None) -> int | None:
    return None if array is None else array.ctypes.data


def measured_rollout(
    library: str,
    manifest: Manifest,
    controller: str,
    state: np.ndarray,
    constants,
    sequences,
    audit: np.ndarray,
    gain: np.ndarray,
    marks: RunMarks,
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Run one controller over the whole horizon; returns (logged outputs, measures).

    Parameters
    ----------
    library : str
        The library (:func:`smcimm.sim.compiled.library.library_for`), with :data:`SYMBOL`.
    manifest : Manifest
        Of the library's tree.
    controller : {"smc", "smc_imm"}
    state : ndarray
        Closed-loop state at k = 0 (:func:`smcimm.sim.compiled.rollout.closed_loop_state`).
    constants : (tuning vector, plant table (r, 15))
    sequences : (xd (N+1, 3), W (N, 3), V (N, 3), mode (N,) int64), C-contiguous float / int64
    audit : ndarray (12,)
        :func:`smcimm.study.metrics_in_c.audit_vector`.
    gain : ndarray (N,)
        :func:`smcimm.study.sliding_audit.trajectory_gain` of the run's x_d.
    marks : RunMarks

    Returns
    -------
    outputs : dict of ndarray
        ``x``, ``z``, ``u``[, ``mu``, ``skipped`` (bool)] as
        :func:`smcimm.sim.compiled.rollout.rollout_compiled`.
    measures : ndarray
        Layout of :mod:`smcimm.study.metrics_in_c`.
    """
    function = measured_function(library)
    tuning, table = constants
    xd, W, V, mode = sequences
    n, r = len(mode), manifest.n_modes
    if gain.shape != (n,) or gain.dtype != np.float64 or not gain.flags.c_contiguous:
        raise ValueError(
            f"gain: expected a contiguous float array of shape ({n},), got {gain.shape} {gain.dtype}"
        )
    arrays, z = output_arrays(n, manifest.output_rows(controller))  # x, u[, mu, skipped]
    pointers = [_pointer(a) for a in arrays] + [None] * (4 - len(arrays))
    measures = np.empty(measures_size(r, len(marks.switches)))
    state_final = np.empty(manifest.state_size(controller))
    marks_vector, scratch = marks.vector(), _scratch(n)  # referenced until the call returns
    status = function(
        int(controller == "smc_imm"),
        n,
        _pointer(state),
        _pointer(tuning),
        _pointer(table),
        _pointer(xd),
        _pointer(W),
        _pointer(V),
        _pointer(mode),
        *pointers,
        _pointer(z),
        _pointer(state_final),
        _pointer(audit),
        _pointer(gain),
        _pointer(marks_vector),
        _pointer(measures),
        _pointer(scratch),
    )
    if status != 0:
        raise RolloutError(f"{SYMBOL} ({controller}) failed: a mode index outside [0, {r}) or a failing step")
    return named_outputs(controller, arrays, z, r), measures
