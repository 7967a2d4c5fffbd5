"""A compiled rollout with stuck sensors: :func:`rollout_stuck`.

A stuck channel reads a constant c, which the C loop cannot form from the noise array alone: the
noise that makes x_k + v'_k read c is c - x_k, and x_k is known only once the loop reaches step k. So
the loop runs block after block (a :class:`~smcimm.sim.compiled.rollout.ClosedLoopStream`, or the
single-precision :class:`~smcimm.sim.compiled.single.SingleClosedLoop`): the steps between stuck
windows in one block, each stuck step alone, its v'_k set from the plant state the stream reports
(:func:`smcimm.sim.sensor_faults.stuck_noise`, which the numpy reference applies in its loop too: the
same doubles, the same z_k). Consecutive blocks are one closed loop, so the outputs are those of one
rollout over the corrected noise.
"""

from __future__ import annotations

import numpy as np

from smcimm.sim.sensor_faults import stuck_noise

__all__ = ["rollout_stuck"]


def _stuck_steps(windows, n: int) -> np.ndarray:
    """Whether each of the n steps is inside a stuck window."""
    stuck = np.zeros(n, dtype=bool)
    for window in windows:
        stuck[window.first : window.end] = True
    return stuck


def rollout_stuck(stream, inputs) -> dict[str, np.ndarray]:
    """Run ``inputs`` (``smcimm.sim.simulate.RolloutInputs`` with ``stuck`` windows) on ``stream``.

    Parameters
    ----------
    stream : ClosedLoopStream or SingleClosedLoop
        At step 0 of the run, with ``advance`` and ``plant_state``.
    inputs : RolloutInputs

    Returns
    -------
    dict of ndarray
        ``x``, ``z`` (the readings the controller saw), ``u``[, ``mu``, ``skipped``] as the stream's
        ``advance`` returns them, over the whole run.
    """
    xd, W, mode, n = inputs.desired, inputs.process_noise, inputs.mode_index, inputs.steps
    V = np.array(inputs.measurement_noise, dtype=float)
    stuck = _stuck_steps(inputs.stuck, n)
    # block boundaries: where a step's stuck flag differs from the step before
    edges = [0, *(np.flatnonzero(stuck[1:] != stuck[:-1]) + 1).tolist(), n]
    pieces, held, last_z = [], {}, None
    for first, end in zip(edges[:-1], edges[1:]):
        if not stuck[first]:
            pieces.append(stream.advance(xd[first : end + 1], W[first:end], V[first:end], mode[first:end]))
            last_z = pieces[-1]["z"][-1]
            continue
        for k in range(first, end):
            row = V[k].tolist()
            stuck_noise(inputs.stuck, k, stream.plant_state().tolist(), row, last_z, held)
            V[k] = row
            pieces.append(stream.advance(xd[k : k + 2], W[k : k + 1], V[k : k + 1], mode[k : k + 1]))
            last_z = pieces[-1]["z"][-1]
    return {key: np.concatenate([piece[key] for piece in pieces]) for key in pieces[0]}
