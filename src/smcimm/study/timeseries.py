"""The timeseries of one run (both controllers on identical noise), and ``timeseries.npz``.

:class:`Timeseries` is the one definition of the file's keys: its fields, in file order, are the
arrays of the ``.npz`` (``numpy.savez``, one array per field, uncompressed), so any reader may open the
file with ``numpy.load`` and the keys below. ``r`` is the number of plant modes, N the number of steps.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

__all__ = ["TIMESERIES_KEYS", "TimeseriesFileError", "RunMarks", "RunMeasures", "ControllerLog", "Timeseries"]


@dataclass(frozen=True, eq=False)
class RunMarks:
    """Steps of a run that its measures refer to (the same for every seed of a scenario).

    Attributes
    ----------
    switches : ndarray of int64
        :func:`fault_switch_steps`.
    switch_modes : tuple of int
        The mode each switch enters.
    window : int
        Steps of the peak window after a switch (``SWITCH_WINDOW_S``).
    near : tuple of int
        [first, end) steps of t in ``NEAR_3S``.
    steps : int
        N.
    first_mode : int
        The true mode at k = 0.
    """

    switches: np.ndarray
    switch_modes: tuple[int, ...]
    window: int
    near: tuple[int, int]
    steps: int
    first_mode: int

    def vector(self) -> np.ndarray:
        """The marks as the C rollout reads them."""
        return np.array([len(self.switches), self.window, *self.near, *self.switches], dtype=np.int64)

    def mode_steps(self, first: int, end: int, n_modes: int) -> list[int]:
        """Steps k in [first, end) of each true mode (from the switches: no pass over the sequence)."""
        starts, modes = (0, *(int(k) for k in self.switches)), (self.first_mode, *self.switch_modes)
        counts = [0] * n_modes
        for start, stop, mode in zip(starts, (*starts[1:], self.steps), modes):
            counts[mode] += max(0, min(stop, end) - max(start, first))
        return counts


@dataclass(frozen=True, eq=False)
class RunMeasures:
    """The measures of one run: ``values[controller]`` (the layout of :mod:`smcimm.study.metrics_in_c`) over
    ``steps`` steps, ``n_modes`` plant modes, ``audited[controller]`` False where the law's input is not
    recorded."""

    steps: int
    n_modes: int
    marks: RunMarks
    values: Mapping[str, np.ndarray]
    audited: Mapping[str, bool]


class TimeseriesFileError(ValueError):
    """A timeseries file is missing, unreadable or lacks a key (one line: the file and the key)."""


@dataclass(frozen=True, eq=False)
class ControllerLog:
    """One controller's arrays of a run (:meth:`Timeseries.log`).

    Attributes
    ----------
    x, z : ndarray, shape (N, 3)
        True state x_k and measurement z_k [m, m/s, m/s^2].
    u : ndarray, shape (N,)
        Applied input u_k [rad/s].
    """

    x: np.ndarray
    z: np.ndarray
    u: np.ndarray


@dataclass(frozen=True, eq=False)
class Timeseries(Mapping):
    """One run as logged (:func:`smcimm.sim.simulate.simulate`), and the content of ``timeseries.npz``.

    Also a read-only mapping from the keys (:data:`TIMESERIES_KEYS`) to the arrays, so code written for
    the file's ``numpy.load`` works on a run unchanged (``measures`` is not a key).

    Attributes
    ----------
    t : ndarray, shape (N,)
        t_k = k T [s].
    mode : ndarray of int64, shape (N,)
        True plant mode index of step k.
    xd : ndarray, shape (N, 3)
        Desired state x_{d,k} [m, m/s, m/s^2].
    smc_x, smc_z : ndarray, shape (N, 3)
        Standard SMC: true state x_k and measurement z_k = x_k + v_k [m, m/s, m/s^2].
    smc_u : ndarray, shape (N,)
        Standard SMC: applied input u_k [rad/s].
    smc_imm_x, smc_imm_z, smc_imm_u : as ``smc_*``
        The same of SMC-IMM.
    smc_imm_mu : ndarray, shape (N, r)
        Mode probabilities SMC-IMM used at step k (mu[0] = mu_0).
    smc_imm_skipped : ndarray of bool, shape (N,)
        Steps whose IMM measurement update was skipped (an invalid measurement).
    imm_F : ndarray, shape (r, 3, 3)
        The controllers' mode models F_i, (5.4)-(5.6).
    imm_G : ndarray, shape (r, 3)
        Their input matrices G_i [m, m/s, m/s^2 per rad/s], (5.7).
    imm_Q, imm_R : ndarray, shape (3, 3)
        IMM process and measurement noise covariances.
    imm_transition : ndarray, shape (r, r)
        Mode transition probabilities (rows: from).
    imm_mu0 : ndarray, shape (r,)
        mu_0.
    imm_x0 : ndarray, shape (3,)
        Initial estimate x0_est (also the initial hold vector) [m, m/s, m/s^2].
    imm_P0 : ndarray, shape (3, 3)
        Initial covariance of every mode filter.
    xd_final : ndarray, shape (3,)
        x_{d,N}, the desired state after the last step.
    tuning_sliding_surface : ndarray, shape (3,)
        C of (2.3), (5.8).
    tuning_F_tilde_max : ndarray, shape (3, 3)
        F~_max of (2.9)-(2.10).
    tuning_G_tilde_max : ndarray, shape (3,)
        G~_max.
    tuning_u_max : ndarray, shape ()
        Input bound u_max [rad/s].
    tuning_v_max : ndarray, shape (3,)
        Noise bound v_max [m, m/s, m/s^2].
    tuning_epsilon : ndarray, shape ()
        Boundary-layer parameter epsilon of (2.10).
    tuning_use_estimate : ndarray, shape ()
        1.0 if SMC-IMM acts on the IMM estimate, 0.0 on the held measurement.
    tuning_gain_offset : ndarray, shape ()
        Added switching gain (0 for the paper's gain).
    tuning_z_limit : ndarray, shape ()
        The measurement validity bound the controller applied (the scenario's, or the backend's cap).
    measures : RunMeasures or None
        The run's metrics as the compiled backend accumulated them while it ran (None from other
        backends, from a file, or for a run with a non-finite value); not saved. The tuning entries let
        s_k and psi_k of (2.3), (2.10) be recomputed from the file (:mod:`smcimm.study.sliding_audit`).
    """

    t: np.ndarray
    mode: np.ndarray
    xd: np.ndarray
    smc_x: np.ndarray
    smc_z: np.ndarray
    smc_u: np.ndarray
    smc_imm_x: np.ndarray
    smc_imm_z: np.ndarray
    smc_imm_u: np.ndarray
    smc_imm_mu: np.ndarray
    smc_imm_skipped: np.ndarray
    imm_F: np.ndarray
    imm_G: np.ndarray
    imm_Q: np.ndarray
    imm_R: np.ndarray
    imm_transition: np.ndarray
    imm_mu0: np.ndarray
    imm_x0: np.ndarray
    imm_P0: np.ndarray
    xd_final: np.ndarray
    tuning_sliding_surface: np.ndarray
    tuning_F_tilde_max: np.ndarray
    tuning_G_tilde_max: np.ndarray
    tuning_u_max: np.ndarray
    tuning_v_max: np.ndarray
    tuning_epsilon: np.ndarray
    tuning_use_estimate: np.ndarray
    tuning_gain_offset: np.ndarray
    tuning_z_limit: np.ndarray
    measures: RunMeasures | None = field(default=None, repr=False, metadata={"saved": False})

    # identity semantics (the mapping mixin would compare arrays)
    __eq__ = object.__eq__
    __hash__ = object.__hash__

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in _KEY_SET:
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(TIMESERIES_KEYS)

    def __len__(self) -> int:
        return len(TIMESERIES_KEYS)

    def log(self, controller: str) -> ControllerLog:
        """The arrays of ``controller`` ("smc" or "smc_imm"): its ``<controller>_x``, ``_z``, ``_u``."""
        if controller not in ("smc", "smc_imm"):
            raise ValueError(f"controller {controller!r}: expected 'smc' or 'smc_imm'")
        return ControllerLog(*(getattr(self, f"{controller}_{name}") for name in ("x", "z", "u")))

    def save(self, path: str | Path) -> None:
        """Write ``timeseries.npz``: one array per key (:data:`TIMESERIES_KEYS`, in that order)."""
        np.savez(path, **{key: getattr(self, key) for key in TIMESERIES_KEYS})

    @classmethod
    def load(cls, path: str | Path) -> Timeseries:
        """Read a file written by :meth:`save` (every key required; ``measures`` None).

        Raises
        ------
        TimeseriesFileError
            The file cannot be read as ``.npz``, or a key is missing.
        """
        try:
            data = np.load(path)
        except (OSError, ValueError) as exc:
            raise TimeseriesFileError(f"{path}: expected a timeseries .npz ({exc})") from None
        if not hasattr(data, "files"):  # a .npy file: one array, not an archive of keys
            raise TimeseriesFileError(f"{path}: expected a timeseries .npz (got a single array)")
        with data:
            missing = [key for key in TIMESERIES_KEYS if key not in data.files]
            if missing:
                raise TimeseriesFileError(f"{path}: key '{missing[0]}': expected an array (key is missing)")
            return cls(**{key: data[key] for key in TIMESERIES_KEYS})


#: The keys of ``timeseries.npz`` (and of the mapping :class:`Timeseries`), in file order.
TIMESERIES_KEYS = tuple(f.name for f in fields(Timeseries) if f.metadata.get("saved", True))
_KEY_SET = frozenset(TIMESERIES_KEYS)
