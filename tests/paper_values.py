"""The paper's model, written down once: Table 1, the sample time and fault modes of Section 5.1, the
sliding surface (5.8), the F_tilde_max rule that reproduces (5.9), and the printed matrices (5.4)-(5.9).

Tests marked ``paper`` compare with these values; ``conftest.py`` skips them when ``model/eha/eha.toml``
or the generated matrices describe another model. The fault multipliers are this repository's reading
of the text (friction x2, not the printed "3 times", is what reproduces (5.5); see docs/experiment.md).
"""

from __future__ import annotations

__all__ = [
    "TABLE_1",
    "SAMPLE_TIME",
    "MODES",
    "SLIDING_SURFACE",
    "BOUND_RULE",
    "PAPER_F",
    "PAPER_F_TILDE_MAX",
    "PRINTED_HALF_UNIT",
]

#: Table 1 (appendix), SI units.
TABLE_1 = {
    "A": 1.52e-3,
    "Dp": 6.876e-7,
    "M": 7.376,
    "V0": 2.1789e-4,
    "stroke": 0.14335,
    "beta_e": 2.1e8,
    "B": 28569.0,
    "B0": 25.0,
    "B2": 0.0,
    "L": 2.903e-11,
}
#: T [s], Section 5.1.
SAMPLE_TIME = 1.0e-4
#: Fault modes in order, name -> parameter multipliers (Section 5.1).
MODES = {"normal": {}, "friction": {"B": 2.0}, "leakage": {"L": 4.0}}
#: C of (5.8).
SLIDING_SURFACE = (2500.0, 100.0, 1.0)
#: (rule, mode, factor) that reproduces (5.9): 0.8 |F_friction - F_normal|.
BOUND_RULE = ("mode_deviation", "friction", 0.8)

#: Printed values of (5.4)-(5.6) and (5.9), 4 decimals: compare to half a unit of the last place.
PAPER_F = {
    "normal": [[1, 0.0001, 0], [0, 1, 0.0001], [0, -41.0258, 0.6099]],
    "friction": [[1, 0.0001, 0], [0, 1, 0.0001], [0, -51.8627, 0.2226]],
    "leakage": [[1, 0.0001, 0], [0, 1, 0.0001], [0, -73.5364, 0.6015]],
}
PAPER_F_TILDE_MAX = [[0, 0, 0], [0, 0, 0], [0, 8.6695, 0.3099]]
PRINTED_HALF_UNIT = 0.5e-4
