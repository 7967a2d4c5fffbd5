"""Desired trajectory of Section 5.1 (Figures 3-5): a periodic position and its exact derivatives.

Two shapes: ``"sine"`` (the reference reading) and ``"quintic"``, rest-to-rest strokes between
``offset -+ amplitude`` along the quintic 10 s^3 - 15 s^4 + 6 s^5 (zero velocity and acceleration at
each turning point), a trajectory of the kind EHA tests use. Both turn at t = period/4 + k period/2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SHAPES", "DesiredTrajectory", "desired_trajectory"]

SHAPES = ("sine", "quintic")


@dataclass(frozen=True)
class DesiredTrajectory:
    """The desired position: ``offset + amplitude sin(2 pi t / period)`` (``"sine"``), or quintic
    rest-to-rest strokes between ``offset -+ amplitude`` turning at the same times (``"quintic"``).

    Attributes
    ----------
    offset : float
        Mean position [m].
    amplitude : float
        Position amplitude [m].
    period : float
        Period [s], > 0.
    shape : str
        One of :data:`SHAPES`.
    """

    offset: float
    amplitude: float
    period: float
    shape: str = "sine"


def desired_trajectory(trajectory: DesiredTrajectory, sample_time: float, steps: int) -> np.ndarray:
    """Sample the desired state x_{d,k} at t_k = k T, k = 0..N (including x_{d,N}).

    Position, velocity and acceleration are exactly consistent: x_{d,2} = d x_{d,1}/dt and
    x_{d,3} = d x_{d,2}/dt analytically, with omega = 2 pi / period:
    ``[offset + a sin(omega t), a omega cos(omega t), -a omega^2 sin(omega t)]``.

    Parameters
    ----------
    trajectory : DesiredTrajectory
    sample_time : float
        T [s].
    steps : int
        N; the controller at step N-1 needs x_{d,N}.

    Returns
    -------
    ndarray, shape (N+1, 3)
        Columns [m, m/s, m/s^2].
    """
    t = np.arange(steps + 1) * sample_time
    if trajectory.shape == "quintic":
        return _quintic(trajectory, t)
    omega = 2.0 * math.pi / trajectory.period
    sine, cosine = np.sin(omega * t), np.cos(omega * t)
    a = trajectory.amplitude
    return np.column_stack([trajectory.offset + a * sine, a * omega * cosine, -a * omega**2 * sine])


def _quintic(trajectory: DesiredTrajectory, t: np.ndarray) -> np.ndarray:
    """Rest-to-rest quintic strokes, turning where the sine turns (t = period/4 + k period/2)."""
    half = trajectory.period / 2.0
    shifted = t + trajectory.period / 4.0  # phase of the sine: rising through 0 at t = 0
    stroke_index = np.floor(shifted / half)
    s = shifted / half - stroke_index  # progress along the current stroke, [0, 1)
    direction = np.where(stroke_index % 2 == 0, 1.0, -1.0)  # up, then down
    a = trajectory.amplitude
    position = trajectory.offset + direction * a * (2.0 * (10 * s**3 - 15 * s**4 + 6 * s**5) - 1.0)
    velocity = direction * a * 2.0 * (30 * s**2 - 60 * s**3 + 30 * s**4) / half
    acceleration = direction * a * 2.0 * (60 * s - 180 * s**2 + 120 * s**3) / half**2
    return np.column_stack([position, velocity, acceleration])
