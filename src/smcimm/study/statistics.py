"""Statistics and formatting shared by the reports (:mod:`smcimm.report.reproduction`,
:mod:`smcimm.report.readings`) and their figures: per-variant means with 95% confidence intervals, their text
form, Markdown tables, the thresholds of the paper's simulation claims and the record of a modelling-error
reading."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

from smcimm.study.metrics import improvement_interval

__all__ = [
    "IMPROVEMENT_BAND",
    "MODE_ACCURACY_MIN",
    "ErrorReading",
    "ci95",
    "summarise",
    "format_stat",
    "markdown_table",
]

#: Position improvement the paper claims: "nearly 4 times" (Sec. 5.2) and "over 4 times" (Sec. 6).
IMPROVEMENT_BAND = (3.5, 4.5)
#: Mode accuracy taken as Fig. 6's "closely follows".
MODE_ACCURACY_MIN = 0.9


@dataclass(frozen=True)
class ErrorReading:
    """One variant of the modelling-error grid (:func:`smcimm.report.readings.error_readings`): where
    the factors act (``"plant"`` or ``"controller"``) and which they are (parameter -> factor)."""

    name: str
    where: str
    factors: dict
    cell: str

    @property
    def label(self) -> str:
        """Short plot label, e.g. ``M 0.8`` or ``all``."""
        if len(self.factors) == 1:
            ((parameter, factor),) = self.factors.items()
            return f"{parameter} {factor:g}"
        return "all"


def ci95(values) -> tuple[float, float, float]:
    """Mean and Student-t 95% confidence interval of the mean over seeds (:mod:`smcimm.study.metrics`)."""
    interval = improvement_interval(values)
    return interval.mean, interval.ci95[0], interval.ci95[1]


def summarise(rows: list[dict]) -> dict[str, dict[str, tuple[float, float, float]]]:
    """Per variant: every numeric column as (mean, lo, hi), plus ``n`` (seeds) and ``factor``."""
    by_variant: dict[str, list[dict]] = defaultdict(list)
    for row in rows:
        by_variant[row["variant"]].append(row)
    summary = {}
    for name, group in by_variant.items():
        numeric = [k for k, v in group[0].items() if isinstance(v, float) and k not in ("seed", "steps")]
        summary[name] = {k: ci95([g[k] for g in group]) for k in numeric}
        summary[name]["n"] = len(group)
        summary[name]["factor"] = group[0]["factor"]
    return summary


def format_stat(stat: tuple[float, float, float], digits: int = 3) -> str:
    """``mean [lo, hi]`` with ``digits`` significant digits."""
    mean, lo, hi = stat
    return f"{mean:.{digits}g} [{lo:.{digits}g}, {hi:.{digits}g}]"


def markdown_table(header: tuple[str, ...], rows) -> str:
    """A Markdown table (a ``|`` inside a cell becomes ``/``)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c).replace("|", "/") for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"
