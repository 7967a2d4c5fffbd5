"""REPRODUCTION.md section "Where the 20% error sits": every placement of the paper's modelling error
against its two headline claims.

Section 5.1 of the paper adds "a modelling error of 20% ... for both controllers" without naming the
parameter, the place (true plant or controller model) or the sign. The grid
``model/eha/sweeps/modelling_error.toml`` tries each; this module turns its rows of the sweep's results
table into one table row per reading, a scatter figure (position improvement against mode accuracy,
the claims as a shaded region) and a verdict computed from the same numbers.

The claims as tested here:

- Sec. 5.2 "improves the trajectory tracking accuracy by nearly 4 times" and Sec. 6 "reduced by over 4
  times": the position RMSE ratio SMC / SMC-IMM in :data:`IMPROVEMENT_BAND` = [3.5, 4.5], a band
  around 4 that holds both wordings.
- Fig. 6 "the estimated normal mode probability closely follows the true": mode accuracy (argmax mu =
  true mode) of at least :data:`MODE_ACCURACY_MIN` = 0.9.

A reading is within a claim when its 95% CI reaches the target (the benefit of the doubt goes to the
paper). Its distance from the target region is the Euclidean norm of the two shortfalls of the CI
from the targets, each as a fraction of the target (4 for the improvement, 0.9 for the accuracy), so
that it is zero exactly when both claims are met.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model import load_parameters
from smcimm.figures.options import FigureOptions
from smcimm.io import resources
from smcimm.io.matrices import state_names
from smcimm.sim.variant_trees import relinearised_modes
from smcimm.study.statistics import (
    IMPROVEMENT_BAND,
    MODE_ACCURACY_MIN,
    ErrorReading,
    format_stat,
    markdown_table,
    summarise,
)
from smcimm.sweep.runner import apply_overrides

__all__ = [
    "IMPROVEMENT_BAND",
    "MODE_ACCURACY_MIN",
    "DEFAULT_ERROR_GRID",
    "ErrorReading",
    "error_readings",
    "claim_distance",
    "meets_improvement",
    "meets_mode_accuracy",
    "Verdict",
    "verdict",
    "verdict_text",
    "worsening_factors",
    "linear_model_change",
    "error_section",
]

DEFAULT_ERROR_GRID = resources.sweeps_dir() / "modelling_error.toml"
_FIGURE = "modelling_error.png"
#: Relative difference of two mean improvements below which they count as equal (means of identical
#: runs summed in another order differ by a few ulp).
_TIE_RTOL = 1e-9
_GRID_COMMAND = "python -m smcimm sweep --grid model/eha/sweeps/modelling_error.toml --seeds 100"


def error_readings(grid) -> list[ErrorReading]:
    """The readings of a grid, with their effective place and factors.

    Parameters
    ----------
    grid : smcimm.sweep.runner.Grid
        A loaded grid (:func:`smcimm.sweep.runner.load_grid`).

    Returns
    -------
    list of ErrorReading
        In grid order; ``where`` and ``factors`` are the base scenario's ``modelling_error`` with the
        variant's overrides applied.
    """
    readings = []
    for variant in grid.variants:
        error = apply_overrides(grid.base_data, variant.overrides, grid.path)["modelling_error"]
        readings.append(
            ErrorReading(
                variant.name,
                str(error["where"]),
                {k: float(v) for k, v in error["factors"].items()},
                variant.cell,
            )
        )
    return readings


def meets_improvement(stat: tuple[float, float, float]) -> bool:
    """The 95% CI (mean, lo, hi) of the position improvement reaches :data:`IMPROVEMENT_BAND`."""
    return stat[2] >= IMPROVEMENT_BAND[0] and stat[1] <= IMPROVEMENT_BAND[1]


def meets_mode_accuracy(stat: tuple[float, float, float]) -> bool:
    """The 95% CI of the mode accuracy reaches :data:`MODE_ACCURACY_MIN`."""
    return stat[2] >= MODE_ACCURACY_MIN


def claim_distance(improvement: tuple[float, float, float], accuracy: tuple[float, float, float]) -> float:
    """Distance of a reading from the claims' target region (module docstring).

    Parameters
    ----------
    improvement, accuracy : tuple of float
        (mean, lo, hi) of the position improvement and of the mode accuracy [-].

    Returns
    -------
    float
        Norm of the CI shortfalls as fractions of the targets [-]; 0 exactly when both claims are met.
    """
    low, high = IMPROVEMENT_BAND
    improvement_short = max(0.0, low - improvement[2], improvement[1] - high) / (0.5 * (low + high))
    accuracy_short = max(0.0, MODE_ACCURACY_MIN - accuracy[2]) / MODE_ACCURACY_MIN
    return math.hypot(improvement_short, accuracy_short)


@dataclass(frozen=True)
class Verdict:
    """Which readings meet which claim, and the one closest to meeting both."""

    meets_both: tuple[str, ...]
    meets_improvement: tuple[str, ...]
    meets_mode_accuracy: tuple[str, ...]
    closest: str
    distance: float


def verdict(summary: dict) -> Verdict:
    """Which readings meet which claim, and the closest to both.

    Parameters
    ----------
    summary : dict
        Reading name -> ``improvement_position`` and ``mode_accuracy`` as (mean, lo, hi).

    Returns
    -------
    Verdict
        Names in ``summary``'s order; ties in distance go to the first.

    Raises
    ------
    ValueError
        If ``summary`` is empty.
    """
    if not summary:
        raise ValueError("no readings to judge")
    improvement = tuple(n for n, s in summary.items() if meets_improvement(s["improvement_position"]))
    accuracy = tuple(n for n, s in summary.items() if meets_mode_accuracy(s["mode_accuracy"]))
    distances = {n: claim_distance(s["improvement_position"], s["mode_accuracy"]) for n, s in summary.items()}
    closest = min(distances, key=distances.get)
    return Verdict(
        tuple(n for n in improvement if n in accuracy), improvement, accuracy, closest, distances[closest]
    )


def worsening_factors(readings: list[ErrorReading], summary: dict, where: str) -> dict[str, float]:
    """The factors that worsen the nominal model, per parameter, from the single-parameter readings.

    Parameters
    ----------
    readings : list of ErrorReading
    summary : dict
        Reading name -> ``improvement_position`` (mean, lo, hi).
    where : {"plant", "controller"}

    Returns
    -------
    dict of str -> float
        Per parameter with single-parameter readings in ``where``: the factor whose reading has the
        lower mean position improvement (the sign that hurts SMC-IMM's advantage more); on equal means
        (to ``_TIE_RTOL``: a parameter the linear models do not contain, such as B0 in the controllers,
        gives identical runs) the larger factor.
    """
    by_parameter: dict[str, list[tuple[float, float]]] = {}
    for reading in readings:
        if reading.where == where and len(reading.factors) == 1 and reading.name in summary:
            ((parameter, factor),) = reading.factors.items()
            mean = summary[reading.name]["improvement_position"][0]
            by_parameter.setdefault(parameter, []).append((mean, factor))
    chosen = {}
    for parameter, pairs in by_parameter.items():
        lowest = min(mean for mean, _ in pairs)
        tied = [f for mean, f in pairs if mean - lowest <= _TIE_RTOL * abs(lowest)]
        chosen[parameter] = max(tied)
    return chosen


def linear_model_change(factors: dict) -> float:
    """How much ``factors`` change the nominal linear model, the one the standard SMC uses.

    Parameters
    ----------
    factors : dict of str -> float
        Parameter multipliers (names of ``model/eha/eha.toml``).

    Returns
    -------
    float
        Largest relative change of the entries of the normal mode's F1[2, 1:] and G[2] (the only
        entries the parameters reach) [-]; 0 for a parameter the linear model does not contain (B0).
    """
    parameters = load_parameters()
    (F0,), (G0,) = relinearised_modes(parameters, ("normal",), {})
    (F1,), (G1,) = relinearised_modes(parameters, ("normal",), factors)
    before = np.append(F0[2, 1:], G0[2])
    after = np.append(F1[2, 1:], G1[2])
    return float(np.max(np.abs(after - before) / np.abs(before)))


def _summary_by_reading(rows: list[dict], readings: list[ErrorReading]) -> dict:
    """:func:`smcimm.study.statistics.summarise` of the rows of the readings' cells, keyed by reading name in
    grid order (a cell shared with another grid may carry that grid's variant name in the table). Rows
    are taken in seed order, so the means do not depend on the order in which the sweep's tasks ended."""
    names = {r.cell: r.name for r in readings}
    ours = sorted((row for row in rows if row["cell"] in names), key=lambda row: (row["cell"], row["seed"]))
    summary = summarise([{**row, "variant": names[row["cell"]]} for row in ours])
    return {r.name: summary[r.name] for r in readings if r.name in summary}


def _misclassified_near_3s(s: dict) -> bool:
    """The paper's "misclassified around 3 s", with the rule of the claims table: the lower CI bound of
    the 2.8-3.3 s misclassified fraction above twice the overall misclassified fraction."""
    return s["misclassified_near_3s"][1] > 2.0 * (1.0 - s["mode_accuracy"][0])


def _claims_met(s: dict) -> str:
    met = (meets_improvement(s["improvement_position"]), meets_mode_accuracy(s["mode_accuracy"]))
    return {(True, True): "both", (True, False): "improvement", (False, True): "mode accuracy"}.get(
        met, "neither"
    )


def _factors_text(factors: dict) -> str:
    return ", ".join(f"{p} x {f:g}" for p, f in factors.items()) or "none"


def _table_rows(summary: dict, readings: list[ErrorReading], changes: dict[str, float]) -> list[tuple]:
    rows = []
    for reading in readings:
        if reading.name not in summary:
            continue
        s = summary[reading.name]
        acc = s["mode_accuracy"]
        rows.append(
            (
                f"`{reading.name}`",
                reading.where,
                _factors_text(reading.factors),
                s["n"],
                *(format_stat(s[f"improvement_{state}"]) for state in state_names()),
                format_stat(acc),
                format_stat(s["misclassified_near_3s"]),
                format_stat((1 - acc[0], 1 - acc[2], 1 - acc[1])),
                f"{changes[reading.name]:.3f}",
                _claims_met(s),
                f"{claim_distance(s['improvement_position'], acc):.3f}",
            )
        )
    return rows


def _seeds_text(summary: dict) -> str:
    counts = sorted({s["n"] for s in summary.values()})
    return str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"


def _names(names) -> str:
    return ", ".join(f"`{n}`" for n in names) if names else "none"


def _numbers(s: dict) -> str:
    return (
        f"position improvement {format_stat(s['improvement_position'])}, "
        f"velocity {format_stat(s['improvement_velocity'])}, "
        f"acceleration {format_stat(s['improvement_acceleration'])}, "
        f"mode accuracy {format_stat(s['mode_accuracy'])}, "
        f"misclassified in 2.8-3.3 s {format_stat(s['misclassified_near_3s'])} against "
        f"{1 - s['mode_accuracy'][0]:.3g} overall"
    )


def verdict_text(summary: dict) -> str:
    """The section's verdict paragraph, computed by :func:`verdict` from ``summary`` (reading ->
    :func:`smcimm.study.statistics.summarise` entry)."""
    judged = verdict(summary)
    if judged.meets_both:
        head = (
            f"**{len(judged.meets_both)} of {len(summary)} readings meet both claims:** "
            + "; ".join(f"`{n}` ({_numbers(summary[n])})" for n in judged.meets_both)
            + "."
        )
    else:
        head = (
            f"**No reading meets both claims.** Closest to both: `{judged.closest}` "
            f"({_numbers(summary[judged.closest])}; distance {judged.distance:.3f})."
        )
    near = [n for n, s in summary.items() if _misclassified_near_3s(s)]
    return (
        f"{head} Within the improvement claim: {_names(judged.meets_improvement)}. Within the "
        f"mode-accuracy claim: {_names(judged.meets_mode_accuracy)}. The normal mode is misclassified "
        "mostly around 3 s, as Fig. 6 also reports (2.8-3.3 s fraction above twice the overall one, the "
        f"rule of the claims table), in {len(near)} of {len(summary)} readings: {_names(near)}; among "
        f"those meeting both claims: {_names([n for n in judged.meets_both if n in near])}.\n"
    )


def _change_text(summary: dict, changes: dict[str, float]) -> str:
    """How far the readings that meet both claims change the nominal linear model, against the rest."""
    meeting = verdict(summary).meets_both
    if not meeting:
        return ""
    largest = max(changes[n] for n in meeting)
    changed = [n for n in summary if n not in meeting and changes[n] > 0.0]
    as_small = [n for n in changed if changes[n] <= largest * (1 + _TIE_RTOL)]
    return (
        "Linear model change of the readings that meet both claims: "
        + ", ".join(f"`{n}` {changes[n]:.3f}" for n in meeting)
        + f"; of the {len(changed)} other readings that change the linear model, {len(as_small)} change it "
        f"as little or less: {_names(as_small)}.\n"
    )


def _worsening_text(summary: dict, readings: list[ErrorReading]) -> str:
    lines = []
    for reading in readings:
        if len(reading.factors) < 2:
            continue
        computed = worsening_factors(readings, summary, reading.where)
        differ = sorted(
            p for p in set(computed) | set(reading.factors) if computed.get(p) != reading.factors.get(p)
        )
        state = "agree" if not differ else f"differ in {', '.join(differ)}"
        lines.append(
            f"`{reading.name}` uses {_factors_text(reading.factors)}; the single-parameter readings "
            f"in the {reading.where} give {_factors_text(computed)}: {state}."
        )
    return " ".join(lines)


def _method_text(grid, summary: dict, missing: list[str]) -> str:
    """What the grid varies, how "worsens" and the claims are defined."""
    low, high = IMPROVEMENT_BAND
    return (
        f"`model/eha/sweeps/{grid.path.name}` places the paper's '20% modelling error' on each parameter of "
        "Table 1 that (5.1)-(5.3) use, x 0.8 and x 1.2, in the true plant (the controllers keep the "
        "generated matrices) or in the controllers (the plant is exact, the controllers' and the IMM's "
        "matrices are re-linearised), and on all of them at once with, per parameter, the factor whose "
        "single-parameter reading in the same place gave the lower mean position improvement (the sign "
        "that hurts SMC-IMM's advantage more; on equal means the larger factor). B0 multiplies only "
        "the sign(x2) term of (5.3), which the linear models omit: in the controllers it changes nothing, "
        "so those two readings are the error-free case. "
        f"{len(summary)} readings x {_seeds_text(summary)} seeds (`{_GRID_COMMAND}`)"
        + (f"; not yet run: {_names(missing)}" if missing else "")
        + ". Improvement = SMC RMSE / SMC-IMM "
        "RMSE of each state. Linear model change: the largest relative change of the entries of the "
        "normal mode's F1[2, 1:] and G[2] (all the parameters reach) under the reading's factors.\n\n"
        f"The claims as tested: position improvement in [{low:g}, {high:g}], a band about 4 that holds both "
        "'nearly 4 times' (Sec. 5.2) and 'over 4 times' (Sec. 6); mode accuracy (argmax mu = true mode) >= "
        f"{MODE_ACCURACY_MIN:g} for Fig. 6's 'closely follows'. A reading is within a claim when its 95% CI "
        "reaches the target. Distance: Euclidean norm of the two shortfalls of the CIs from the targets, "
        f"each as a fraction of the target ({0.5 * (low + high):g} and {MODE_ACCURACY_MIN:g}); 0 when both "
        "claims are met.\n"
    )


def error_section(rows: list[dict], grid, out: str | Path, figures=None) -> str:
    """The markdown of the section, and its figure ``reproduction/modelling_error.png`` beside ``out``.

    Parameters
    ----------
    rows : list of dict
        Rows of the results table (:func:`smcimm.sweep.runner.read_results`); those of cells outside ``grid``
        are ignored.
    grid : smcimm.sweep.runner.Grid
        The modelling-error grid.
    out : path
        The report being written (the figure goes to ``reproduction/`` beside it).
    figures : smcimm.figures.options.FigureOptions, optional
        Format and resolution of the figure (default PNG at the default dpi).
    """
    # matplotlib: loaded only when the section's figure is drawn (the CLI imports this module at start)
    from smcimm.figures.readings import scatter_plot

    figures = figures or FigureOptions()

    readings = error_readings(grid)
    summary = _summary_by_reading(rows, readings)
    changes = {r.name: linear_model_change(r.factors) for r in readings if r.name in summary}
    title = "## Where the 20% error sits\n"
    if not summary:
        return f"{title}\nNo rows of `{grid.path.name}` in the results table; run `{_GRID_COMMAND}`.\n"
    figure = (Path(out).parent / "reproduction" / _FIGURE).with_suffix(f".{figures.fmt}")
    figure.parent.mkdir(parents=True, exist_ok=True)
    scatter_plot(summary, readings, figure, figures)
    parts = [
        title,
        _method_text(grid, summary, [r.name for r in readings if r.name not in summary]),
        verdict_text(summary),
        _change_text(summary, changes),
        _worsening_text(summary, readings) + "\n",
        markdown_table(
            (
                "reading",
                "place",
                "factors",
                "seeds",
                *state_names(),
                "mode accuracy",
                "misclassified 2.8-3.3 s",
                "misclassified overall",
                "linear model change",
                "claims met",
                "distance",
            ),
            _table_rows(summary, readings, changes),
        ),
        f"![modelling error]({figure.relative_to(Path(out).parent).as_posix()})\n",
    ]
    return "\n".join(parts)
