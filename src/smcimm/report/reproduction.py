"""REPRODUCTION.md: every claim of the paper against what the sweep measured.

Reads the sweep's results table (CSV of :mod:`smcimm.sweep.runner`) and the generated matrices, writes the
report and its figures. Numbers come only from those two sources; each claims row names its command.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from model import load_parameters
from smcimm.figures.options import FigureOptions
from smcimm.io import resources
from smcimm.io.matrices import load_matrices, state_names
from smcimm.io.output_paths import write_file_atomically
from smcimm.io.provenance import provenance_markdown
from smcimm.report.readings import error_section
from smcimm.sim.variant_trees import relinearised_modes
from smcimm.study.statistics import ci95, format_stat, markdown_table, summarise
from smcimm.sweep.runner import read_results

__all__ = ["ci95", "summarise", "matrix_claims", "write_report"]

SWEEP_COMMAND = "python -m smcimm sweep --grid model/eha/sweeps/readings.toml --seeds 100"
REPORT_COMMAND = "python -m smcimm report (runs the missing cells of the sweep first)"
MATRIX_COMMAND = "python -m codegen (pytest tests/codegen/design/test_linearise.py)"
REFERENCE_VARIANT = "paper-default"
# Printed values of (5.4)-(5.9) (third rows; the first two rows are reproduced exactly).
_PRINTED = {
    "F1": (-41.0258, 0.6099),
    "F2": (-51.8627, 0.2226),
    "F3": (-73.5364, 0.6015),
    "F_tilde_max": (8.6695, 0.3099),
}


def matrix_claims() -> list[tuple[str, str, str, str, str]]:
    """Claims rows for (5.4)-(5.9): (claim, paper, measured, holds, command)."""
    m = load_matrices()
    ours = {
        "F1": m.F[0][2, 1:],
        "F2": m.F[1][2, 1:],
        "F3": m.F[2][2, 1:],
        "F_tilde_max": m.F_tilde_max[2, 1:],
    }
    rows = []
    for key, printed in _PRINTED.items():
        value = ours[key]
        holds = np.all(np.abs(value - printed) <= 0.5e-4)
        rows.append(
            (
                f"{key} third row ({'5.9' if key == 'F_tilde_max' else '5.' + str(3 + int(key[1]))})",
                f"{printed[0]}, {printed[1]}",
                f"{value[0]:.4f}, {value[1]:.4f}",
                "holds" if holds else "does not hold",
                MATRIX_COMMAND,
            )
        )
    tripled = relinearised_modes(load_parameters(), ("normal",), {"B": 3.0})[0][0]
    rows.append(
        (
            "friction fault = friction 'increased 3 times' gives (5.5)",
            "-51.8627, 0.2226",
            f"3 x B: {tripled[2, 1]:.4f}, {tripled[2, 2]:.4f}; 2 x B reproduces (5.5)",
            "does not hold",
            MATRIX_COMMAND,
        )
    )
    rows.append(
        (
            "G (5.7) from Table 1",
            "0.0135",
            f"{m.G[0][2]:.7f}",
            "does not hold (Dp = 6.8e-7 gives 0.01351)",
            MATRIX_COMMAND,
        )
    )
    return rows


def _verdict(ok: bool) -> str:
    return "holds" if ok else "does not hold"


def simulation_claims(summary: dict) -> list[tuple[str, str, str, str, str]]:
    """Claims rows measured by the sweep's reference variant (mean [95% CI] over seeds)."""
    ref = summary[REFERENCE_VARIANT]
    n, cmd = ref["n"], REPORT_COMMAND
    imp = ref["improvement_position"]
    acc, near, mae = ref["mode_accuracy"], ref["misclassified_near_3s"], ref["normal_probability_mae"]
    smc_peak, imm_peak = ref["smc_switch_peak_position"], ref["smc_imm_switch_peak_position"]
    return [
        (
            "Fig. 6: estimated normal-mode probability closely follows the truth",
            "qualitative",
            f"mode accuracy {format_stat(acc)}, mean abs(mu_normal - truth) {format_stat(mae)} (n = {n})",
            _verdict(acc[1] > 0.9),
            cmd,
        ),
        (
            "Fig. 6: normal mode misclassified around 3 s",
            "qualitative",
            f"misclassified fraction in 2.8-3.3 s {format_stat(near)} vs overall {1 - acc[0]:.3g}",
            _verdict(near[1] > 2 * (1 - acc[0])),
            cmd,
        ),
        (
            "Sec. 5.2: tracking accuracy improved 'nearly 4 times'",
            "about 4 (3.5-4)",
            f"position RMSE ratio {format_stat(imp)}; velocity {format_stat(ref['improvement_velocity'])}; "
            f"acceleration {format_stat(ref['improvement_acceleration'])}",
            _verdict(imp[2] >= 3.5 and imp[1] <= 4.0),
            cmd,
        ),
        (
            "Sec. 6: tracking error 'reduced by over 4 times'",
            "> 4",
            f"position RMSE ratio {format_stat(imp)}",
            _verdict(imp[1] > 4.0),
            cmd,
        ),
        (
            "Sec. 5.2: error spikes at the faults considerably smaller with SMC-IMM",
            "qualitative",
            f"peak position error in 0.2 s after a switch: SMC {format_stat(smc_peak)} m, "
            f"SMC-IMM {format_stat(imm_peak)} m",
            _verdict(imm_peak[2] < smc_peak[1]),
            cmd,
        ),
    ]


def _sensitivity_rows(summary: dict) -> list[tuple]:
    rows = []
    for name, s in summary.items():
        rows.append(
            (
                s["factor"],
                name,
                s["n"],
                *(format_stat(s[f"improvement_{state}"]) for state in state_names()),
                format_stat(s["mode_accuracy"]),
                PLAUSIBILITY.get(s["factor"], ""),
            )
        )
    return rows


def _sensitivity_plot(summary: dict, path: Path, figures: FigureOptions) -> None:
    # matplotlib: loaded only when the report draws its figures (the CLI imports this module at start)
    from matplotlib.figure import Figure  # no pyplot: the figure is only written to a file

    from smcimm.figures.canvas import figure_bytes

    names = list(summary)
    means = np.array([summary[n]["improvement_position"][0] for n in names])
    lo = means - np.array([summary[n]["improvement_position"][1] for n in names])
    hi = np.array([summary[n]["improvement_position"][2] for n in names]) - means
    fig = Figure(figsize=(8, 0.35 * len(names) + 1.5))
    ax = fig.subplots()
    ax.barh(range(len(names)), means, xerr=[lo, hi], color="tab:blue", alpha=0.7, capsize=3)
    ax.axvline(4.0, color="tab:red", linestyle="--", label="paper: 'nearly 4 times'")
    ax.axvline(1.0, color="black", linewidth=0.8)
    ax.set_xscale("log")  # ratios from ~1 to ~60
    ax.set_yticks(range(len(names)), names)
    ax.invert_yaxis()
    ax.set_xlabel("position RMSE ratio SMC / SMC-IMM (mean, 95% CI) [-]")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.set_dpi(figures.dpi)
    write_file_atomically(path, figure_bytes(fig, figures.fmt))


#: How plausible each open choice's variants are as readings of the paper's text (our judgement, given
#: with its reason so that a reader can disagree).
PLAUSIBILITY = {
    "reference": "our reading: every choice from the text where it speaks, the mildest assumption where not",
    "trajectory": "plausible: the paper shows the trajectory only as Figures 3-5; any smooth profile inside "
    "the stroke with low velocity near 3 s fits the text",
    "modelling_error": "open: '20% modelling error ... for both controllers' names no parameter, place "
    "or sign",
    "controller_input": "less likely: Figure 2 feeds the measurement to the SMC; filtering is the paper's "
    "future work",
    "transition": "plausible: the transition matrix is not given; 0.99-0.99999 are all common IMM priors",
    "epsilon": "plausible: epsilon is 'an arbitrary positive constant'",
    "u_max": "plausible but harmful: u_max is not given; 300 rad/s is a realistic pump limit but saturates "
    "the noise-driven input",
    "v_max": "unlikely: v_max is 'the maximum noise amplitude', and the noise is not zero",
    "gain": "beyond the paper: the corrected sufficient gain (docs/stability.md) instead of (2.9)-(2.10)",
    "noise": "'additive' contradicts the printed T w_k of (5.1)-(5.3); R = 1e-8 contradicts the stated "
    "R = 1e-6 I",
}


def _closest_to_four(summary: dict) -> str:
    holds = [
        n for n, s in summary.items() if s["improvement_position"][1] <= 4.0 <= s["improvement_position"][2]
    ]
    best = min(summary, key=lambda n: abs(summary[n]["improvement_position"][0] - 4.0))
    text = (
        f"Readings whose 95% CI of the position improvement contains 4: "
        f"{', '.join(holds) if holds else 'none'}. Closest mean: `{best}` "
        f"({format_stat(summary[best]['improvement_position'])}); as a reading of the text it is "
        f"{PLAUSIBILITY.get(summary[best]['factor'], 'not rated')}. The reference reading gives "
        f"{format_stat(summary[REFERENCE_VARIANT]['improvement_position'])} in position, but only "
        f"{format_stat(summary[REFERENCE_VARIANT]['improvement_velocity'])} in velocity and "
        f"{format_stat(summary[REFERENCE_VARIANT]['improvement_acceleration'])} in acceleration: the paper's "
        "factor is a position claim at best."
    )
    return text


def _beyond_rows(summary: dict) -> list[tuple]:
    rows = []
    for name in (REFERENCE_VARIANT, "input-imm-estimate"):
        if name not in summary:
            continue
        s = summary[name]
        for prefix, label in (("smc", "SMC"), ("smc_imm", "SMC-IMM")):
            rows.append(
                (
                    name,
                    label,
                    *(format_stat(s[f"{prefix}_rmse_{st}"]) for st in state_names()),
                    format_stat(s[f"{prefix}_du_rms"]),
                    format_stat(s[f"{prefix}_u_hf_rms"]),
                    *(format_stat(s[f"{prefix}_switch_peak_{st}"]) for st in state_names()),
                )
            )
    return rows


CERTIFIED_VARIANT = "gain-certified"


def _stability_section(summary: dict) -> str:
    """The "Stability" section: the paper's gain against the certified one (the sliding audit)."""
    if CERTIFIED_VARIANT not in summary or "smc_in_layer_fraction" not in summary[REFERENCE_VARIANT]:
        return "Not measured: the results table has no rows of `gain-certified` with the sliding audit.\n"
    rows = []
    for name, gain in ((REFERENCE_VARIANT, "paper (2.9)-(2.10)"), (CERTIFIED_VARIANT, "certified")):
        s = summary[name]
        for prefix, label in (("smc", "SMC"), ("smc_imm", "SMC-IMM")):
            rows.append(
                (
                    gain,
                    label,
                    s["n"],
                    format_stat(s[f"{prefix}_violation_fraction"]),
                    format_stat(s[f"{prefix}_in_layer_fraction"]),
                    format_stat(s[f"{prefix}_max_excursion"]),
                    *(format_stat(s[f"{prefix}_rmse_{st}"]) for st in state_names()),
                    format_stat(s[f"{prefix}_du_rms"]),
                    format_stat(s[f"{prefix}_u_hf_rms"]),
                )
            )
    intro = (
        "The sliding condition |C w_k| <= gamma_k (docs/stability.md) guarantees that |s| falls by 2 epsilon "
        "per step outside the boundary layer |s| <= psi and stays inside it. The paper's gain (2.9)-(2.10) "
        "counts the measurement noise once and omits the Coulomb term and the process noise; its model "
        "bound F_tilde_max covers neither fault mode (`bound_coverage` in `generated/eha_matrices.json`). "
        'The certified gain (`controller.gain = "certified"`, variant `gain-certified`) adds them. '
        "Per run, over all steps: the fraction of steps with |C w_k| > gamma_k, the fraction of steps after "
        "the first entry with |s_k| <= psi_k, and the largest |s_k| / psi_k (means over seeds).\n"
    )
    return (
        intro
        + "\n"
        + markdown_table(
            (
                "gain",
                "controller",
                "seeds",
                "abs(C w) > gamma",
                "in layer",
                "max abs(s)/psi",
                "RMSE pos [m]",
                "RMSE vel [m/s]",
                "RMSE acc [m/s^2]",
                "du RMS [rad/s]",
                "u > 50 Hz RMS [rad/s]",
            ),
            rows,
        )
    )


def _display(path: str | Path) -> str:
    """``path`` relative to the checkout when inside it (no machine-specific prefixes in the report)."""
    root = resources.output_dir()
    try:
        return Path(path).resolve().relative_to(root).as_posix()
    except ValueError:
        return Path(path).name


def _report_body(summary: dict, rows: list, results: str | Path, figure: str) -> str:
    """REPRODUCTION.md up to its optional sections: claims, sensitivity, the 4x reading, beyond the
    paper and stability, from the ``summary`` of ``rows`` (``figure``: the sensitivity PNG relative to
    the report)."""
    claims = matrix_claims() + simulation_claims(summary)
    return "\n".join(
        [
            "# Reproduction study\n",
            f"Generated by `python -m smcimm report` from `{_display(results)}` ({len(rows)} runs), "
            f"which `{SWEEP_COMMAND}` wrote. Do not edit by hand. Intervals are Student-t 95% confidence "
            "intervals of the mean over seeds. The backend and horizon of the rows: "
            f"{sorted({r['backend'] for r in rows})}, {sorted({int(r['steps']) for r in rows})} steps.\n",
            "## Claims of the paper\n",
            markdown_table(("claim", "paper", "measured", "verdict", "command"), claims),
            "## Sensitivity of the improvement to the open choices\n",
            "Each variant changes the reference reading (`model/eha/scenarios/paper.toml`) as listed in "
            "`model/eha/sweeps/readings.toml`. Improvement = SMC RMSE / SMC-IMM RMSE.\n",
            markdown_table(
                (
                    "open choice",
                    "variant",
                    "seeds",
                    *state_names(),
                    "mode accuracy",
                    "plausibility as a reading of the text",
                ),
                _sensitivity_rows(summary),
            ),
            f"![sensitivity]({figure})\n",
            "## Which reading gives about 4x\n",
            _closest_to_four(summary) + "\n",
            "## Beyond the paper\n",
            "(a) SMC-IMM acting on the IMM's combined estimate (3.9) instead of the raw measurement "
            "(`input-imm-estimate`); (b) chattering: RMS of the input increments and of the input above "
            "50 Hz; (c) mean over fault switches of the peak tracking error in the 0.2 s after the switch.\n",
            markdown_table(
                (
                    "variant",
                    "controller",
                    "RMSE pos [m]",
                    "RMSE vel [m/s]",
                    "RMSE acc [m/s^2]",
                    "du RMS [rad/s]",
                    "u > 50 Hz RMS [rad/s]",
                    "switch peak pos [m]",
                    "switch peak vel [m/s]",
                    "switch peak acc [m/s^2]",
                ),
                _beyond_rows(summary),
            ),
            "## Stability\n",
            _stability_section(summary),
        ]
    )


def write_report(
    results: str | Path,
    out: str | Path,
    cells: set[str] | None = None,
    command: str = REPORT_COMMAND,
    error_grid=None,
    figures: FigureOptions = FigureOptions(),
) -> Path:
    """Write REPRODUCTION.md (and ``reproduction/sensitivity.png`` beside it) from a results table.

    Parameters
    ----------
    results : path
        CSV written by ``python -m smcimm sweep``; must contain the reference variant.
    out : path
        Markdown file to write.
    cells : set of str, optional
        Cell hashes of the current grid; rows of other cells (a changed variant, older sources) are
        left out. Default: every row.
    command : str
        The command line, named in the report's provenance section.
    error_grid : smcimm.sweep.runner.Grid, optional
        The modelling-error grid: adds the section of :func:`smcimm.report.readings.error_section`
        (from its own cells' rows) and its figure.
    figures : smcimm.figures.options.FigureOptions
        Format (the suffix of the figures' files) and resolution of the figures.

    Returns
    -------
    Path
        The written report.
    """
    all_rows = read_results(results)
    rows = [r for r in all_rows if cells is None or r["cell"] in cells]
    summary = summarise(rows)
    if REFERENCE_VARIANT not in summary:
        raise ValueError(f"{results}: no rows of variant {REFERENCE_VARIANT!r}; run the sweep first")
    out = Path(out)
    figure = out.parent / "reproduction" / f"sensitivity.{figures.fmt}"
    figure.parent.mkdir(parents=True, exist_ok=True)
    _sensitivity_plot(summary, figure, figures)
    text = _report_body(summary, rows, results, figure.relative_to(out.parent).as_posix())
    if error_grid is not None:
        text += "\n" + error_section(all_rows, error_grid, out, figures)
    text += "\n" + provenance_markdown(all_rows, command)
    write_file_atomically(out, text)
    return out
