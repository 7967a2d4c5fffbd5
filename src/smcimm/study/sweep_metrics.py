"""Per-run measures of the reproduction study, beyond the headline RMSEs of ``metrics``.

Every function takes the timeseries of :func:`smcimm.sim.simulate.simulate` and returns plain floats; one that
carries its run's ``measures`` (the compiled backend, :mod:`smcimm.study.metrics_in_c`) gives the same numbers
from them, and only the chattering measure (an FFT of u) passes over an array.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from smcimm.io.matrices import state_names
from smcimm.study.metrics import CONTROLLERS, seed_metrics
from smcimm.study.metrics_in_c import (
    NEAR_3S,
    SWITCH_WINDOW_S,
    fault_switch_steps,
    sliding_audit_of,
    study_measures_of,
)
from smcimm.study.sliding_audit import sliding_audit

if TYPE_CHECKING:
    from smcimm.study.timeseries import Timeseries

__all__ = [
    "CONTROLLERS",
    "SWITCH_WINDOW_S",
    "NEAR_3S",
    "fault_switch_steps",
    "high_frequency_rms",
    "study_row",
]
#: Cut-off of the chattering measure [Hz]: the trajectory has no content there (period >= 1 s).
HIGH_FREQUENCY_HZ = 50.0


def high_frequency_rms(u: np.ndarray, sample_time: float, cutoff_hz: float = HIGH_FREQUENCY_HZ) -> float:
    """RMS of the part of ``u`` above ``cutoff_hz`` (an FFT high-pass: the bins below it zeroed): the
    input's chattering [rad/s].

    By Parseval's theorem from the spectrum ``X = rfft(u - mean u)`` of the N samples: the mean square of
    the high-passed signal is ``(2 sum |X_k|^2 over the kept bins between 0 and N/2, plus Re(X_k)^2 of a
    kept bin 0 or N/2) / N^2``, the number ``irfft`` of the zeroed spectrum would give without
    computing it (to rounding, the sums taken in another order).
    """
    n = len(u)
    spectrum = np.fft.rfft(u - u.mean())
    first = int(np.searchsorted(np.fft.rfftfreq(n, sample_time), cutoff_hz))  # first bin >= cutoff
    last = n // 2 if n % 2 == 0 else len(spectrum)  # bins [1, last) appear twice in u
    middle = spectrum[max(first, 1) : last].view(np.float64)  # re, im interleaved
    # einsum's own loop, not a BLAS dot: a threaded BLAS call on a busy machine costs many times the sum
    energy = 2.0 * float(np.einsum("i,i->", middle, middle))
    if first == 0:
        energy += float(spectrum[0].real) ** 2
    if n % 2 == 0 and first <= n // 2:
        energy += float(spectrum[n // 2].real) ** 2
    return float(np.sqrt(energy / n / n))


def _controller_measures(ts: Timeseries, prefix: str, sample_time: float, switches: np.ndarray) -> dict:
    log = ts.log(prefix)
    u = log.u
    measures = ts.measures
    if measures is not None:
        row = {
            f"{prefix}_{key}": value
            for key, value in study_measures_of(measures, prefix).items()
            if key.startswith("switch_peak_")
        }
    else:
        error = ts.xd - log.x
        window = int(round(SWITCH_WINDOW_S / sample_time))
        row = {}
        for i, state in enumerate(state_names()):
            peaks = [np.abs(error[k : k + window, i]).max() for k in switches]
            row[f"{prefix}_switch_peak_{state}"] = float(np.mean(peaks)) if peaks else float("nan")
    row[f"{prefix}_u_hf_rms"] = high_frequency_rms(u, sample_time)
    return row


def study_row(ts: Timeseries) -> dict[str, float]:
    """All measures of one run, as a flat row.

    Parameters
    ----------
    ts : smcimm.study.timeseries.Timeseries
        Of :func:`smcimm.sim.simulate.simulate`; its ``measures`` when it carries them.

    Returns
    -------
    dict of str -> float
        ``{smc,smc_imm}_rmse_{state}`` [m, m/s, m/s^2]; ``improvement_{state}`` (SMC RMSE / SMC-IMM
        RMSE); ``{..}_switch_peak_{state}``: mean over fault switches of the peak |error| in the
        0.2 s after the switch; ``{..}_du_rms`` and ``{..}_u_hf_rms`` (RMS of the input increments and
        of its content above 50 Hz) [rad/s]; ``mode_accuracy`` (argmax mu = true mode);
        ``misclassified_near_3s`` (fraction of 2.8-3.3 s with argmax mu != true mode);
        ``normal_probability_mae`` (mean |mu_normal - [true mode is normal]|); ``{..}_violation_fraction``,
        ``{..}_in_layer_fraction``, ``{..}_max_excursion`` of the sliding audit over the whole run.
    """
    sample_time = float(ts.t[1] - ts.t[0])
    switches = fault_switch_steps(ts.mode)
    headline = seed_metrics(ts, seed=0)
    row: dict[str, float] = {}
    for prefix in CONTROLLERS:
        controller = getattr(headline, prefix)
        row.update({f"{prefix}_rmse_{s}": v for s, v in controller.rmse.items()})
        row[f"{prefix}_du_rms"] = controller.du_rms
        row.update(_controller_measures(ts, prefix, sample_time, switches))
    row.update({f"improvement_{s}": v for s, v in headline.improvement.items()})
    row["mode_accuracy"] = headline.smc_imm.mode_accuracy
    if ts.measures is not None:
        row.update(
            {
                key: value
                for key, value in study_measures_of(ts.measures, "smc_imm").items()
                if not key.startswith("switch_peak_")
            }
        )
    else:
        correct = np.argmax(ts.smc_imm_mu, axis=1) == ts.mode
        near = (ts.t >= NEAR_3S[0]) & (ts.t < NEAR_3S[1])
        row["misclassified_near_3s"] = float(1.0 - correct[near].mean()) if near.any() else float("nan")
        row["normal_probability_mae"] = float(np.mean(np.abs(ts.smc_imm_mu[:, 0] - (ts.mode == 0))))
    row.update(_sliding_measures(ts))
    return row


def _sliding_measures(ts: Timeseries) -> dict[str, float]:
    """``{..}_violation_fraction``, ``{..}_in_layer_fraction``, ``{..}_max_excursion`` over every step
    (:func:`smcimm.study.sliding_audit.sliding_audit`, entry ``"all"``); NaN where the law's input is not
    recorded."""
    names = tuple(str(i) for i in range(len(ts.imm_F)))
    if ts.measures is not None:
        audit = sliding_audit_of(ts.measures, names)
    else:
        audit = sliding_audit(ts, names)
    row = {}
    for prefix in CONTROLLERS:
        for key in ("violation_fraction", "in_layer_fraction", "max_excursion"):
            values = audit[key][prefix]
            value = None if values is None else values["all"]
            row[f"{prefix}_{key}"] = float("nan") if value is None else value
    return row
