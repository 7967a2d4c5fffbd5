"""The captions of every figure the commands draw: the question of a reader of the paper each answers,
and how to read the answer off it. One source for the figures' titles and the gallery
(:mod:`smcimm.figures.gallery`, ``docs/gallery.md``); no matplotlib, so that the gallery's markdown is
written without drawing.

The readings describe the paper's scenario (``model/eha/scenarios/paper.toml``, seed 0), the run the
gallery shows; the numbers a figure prints on itself (ratios, percentages) are measured each run.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Caption", "CAPTIONS", "REPORT_CAPTIONS"]


@dataclass(frozen=True)
class Caption:
    """The caption of one figure.

    Attributes
    ----------
    stem : str
        File name without its suffix (the format's), e.g. ``fig6_mode_probabilities``.
    title : str
        First line of the figure's title (the scenario and seed follow on a second line).
    question : str
        The reader's question the figure answers, one sentence ending in "?".
    reading : str
        How to read the answer off the figure, one line (the gallery's reading).
    """

    stem: str
    title: str
    question: str
    reading: str


#: Figures of ``reproduce`` (of seed 0's timeseries): key -> caption, in the order of the paper.
CAPTIONS = {
    3: Caption(
        "fig3_desired_position",
        "Figure 3: desired EHA position trajectory",
        "Which position does the actuator track, and when are the faults?",
        "A sinusoid between about 0.02 and 0.12 m; the shaded intervals are the true fault modes "
        "(friction, leakage, friction) that Figures 6-9 refer to.",
    ),
    4: Caption(
        "fig4_desired_velocity",
        "Figure 4: desired EHA velocity trajectory",
        "How fast does the desired trajectory move when each fault starts?",
        "The switches meet it at different velocities: at rest at 3 s, about ±0.056 m/s at 1.5 and 4.5 s, "
        "at its extreme -0.079 m/s at 6 s.",
    ),
    5: Caption(
        "fig5_desired_acceleration",
        "Figure 5: desired EHA acceleration trajectory",
        "Which acceleration does the trajectory demand of the actuator?",
        "A sinusoid of amplitude about 0.12 m/s²: the acceleration error of Figure 9 (RMS about 2.6 m/s²) "
        "is measurement noise through the controllers, twenty times the reference itself.",
    ),
    6: Caption(
        "fig6_mode_probabilities",
        "Figure 6: true and estimated mode probabilities (IMM)",
        "Does the IMM find the true mode, and how soon after each switch?",
        "The estimate (mean over 50 ms) moves to the new mode within a few tens of ms of every switch; "
        "leakage is told apart best, friction keeps about 0.35 on leakage, and near 1 and 7 s the normal "
        "plant is briefly taken for leakage (bottom: fraction of steps misclassified).",
    ),
    7: Caption(
        "fig7_position_error",
        "Figure 7: position tracking error $e = x_d - x$, SMC and SMC-IMM",
        "How much does the mode estimate reduce the position error (the paper's 'nearly 4 times')?",
        "In the fault intervals the SMC's error reaches 0.5 mm (friction) and 1.3 mm (leakage), the "
        "SMC-IMM's stays below 0.4 mm: RMS ratio about 4 there (bottom panel), 1.2-1.5 outside them.",
    ),
    8: Caption(
        "fig8_velocity_error",
        "Figure 8: velocity tracking error $e = x_d - x$, SMC and SMC-IMM",
        "Does the velocity error improve too, and where?",
        "Only at the switches, where the SMC's error peaks higher (RMS over 100 ms up to 7 mm/s against "
        "5 mm/s at 4.5 s); per interval the RMS ratio stays within 0.95-1.15.",
    ),
    9: Caption(
        "fig9_acceleration_error",
        "Figure 9: acceleration tracking error $e = x_d - x$, SMC and SMC-IMM",
        "Does the mode estimate change the acceleration error?",
        "Hardly: its RMS over 100 ms is measurement noise of about 2.5 m/s² in both controllers; only in "
        "the friction intervals is the SMC's 5-8 % higher (bottom panel).",
    ),
    "sliding": Caption(
        "sliding_layer_at_switches",
        "Sliding variable $s_k$ and boundary layer $\\pm\\psi_k$ around the fault switches",
        "Does the sliding variable leave the boundary layer when a fault switches on or off (2.10)?",
        "No more than elsewhere: about 1 % of steps lie outside the layer after each switch, as over the "
        "whole run; the fault shows as a shift of the mean of s_k (up to 0.3 ψ for the SMC), which the "
        "SMC-IMM keeps within 0.1 ψ.",
    ),
}

#: Figures of ``report`` (of the sweep's results table), written to ``reproduction/`` beside
#: REPRODUCTION.md: key -> caption.
REPORT_CAPTIONS = {
    "sensitivity": Caption(
        "sensitivity",
        "Position improvement per variant of the open choices",
        "Which of the paper's unstated choices does its 'nearly 4 times' depend on?",
        "Most variants give 2-4 against the paper's 4 (dashed); the noise model, the input limits and "
        "the modelling error move it by an order of magnitude, from 1 to 70 (log axis).",
    ),
    "modelling_error": Caption(
        "modelling_error",
        "Where the 20% modelling error sits",
        "Which reading of the paper's 20% modelling error reproduces its claims?",
        "One point per reading, position improvement against mode accuracy: only the readings with the "
        "error on L land in the shaded rectangle where both of the paper's claims hold.",
    ),
}
