"""Desired trajectory of Section 5.1 (Figures 3-5): a sine position and its exact derivatives."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SineTrajectory", "desired_trajectory"]


@dataclass(frozen=True)
class SineTrajectory:
    """x_{d,1}(t) = offset + amplitude sin(2 pi t / period).

    Attributes
    ----------
    offset : float
        Mean position [m].
    amplitude : float
        Position amplitude [m].
    period : float
        Period [s], > 0.
    """

    offset: float
    amplitude: float
    period: float


def desired_trajectory(trajectory: SineTrajectory, sample_time: float, steps: int) -> np.ndarray:
    """Sample the desired state x_{d,k} at t_k = k T, k = 0..N (including x_{d,N}).

    Position, velocity and acceleration are exactly consistent: x_{d,2} = d x_{d,1}/dt and
    x_{d,3} = d x_{d,2}/dt analytically, with omega = 2 pi / period:
    ``[offset + a sin(omega t), a omega cos(omega t), -a omega^2 sin(omega t)]``.

    Parameters
    ----------
    trajectory : SineTrajectory
    sample_time : float
        T [s].
    steps : int
        N; the controller at step N-1 needs x_{d,N}.

    Returns
    -------
    ndarray, shape (N+1, 3)
        Columns [m, m/s, m/s^2].
    """
    omega = 2.0 * math.pi / trajectory.period
    t = np.arange(steps + 1) * sample_time
    sine, cosine = np.sin(omega * t), np.cos(omega * t)
    a = trajectory.amplitude
    return np.column_stack([trajectory.offset + a * sine, a * omega * cosine, -a * omega**2 * sine])
