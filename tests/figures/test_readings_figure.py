"""The scatter figure of the modelling-error readings: target region, one point per reading."""

from __future__ import annotations

import pytest

from smcimm.figures.readings import scatter_figure
from smcimm.report.readings import IMPROVEMENT_BAND, MODE_ACCURACY_MIN, ErrorReading


def _summary(**readings):
    return {n: {"improvement_position": imp, "mode_accuracy": acc} for n, (imp, acc) in readings.items()}


def test_figure_shows_the_target_region_and_one_point_per_reading(tmp_path):
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    readings = [
        ErrorReading("a", "plant", {"M": 0.8}, "c1"),
        ErrorReading("b", "controller", {"B": 1.2}, "c2"),
        ErrorReading("c", "plant", {"M": 0.8, "B": 1.2}, "c3"),
    ]
    summary = _summary(
        a=((2.0, 1.9, 2.1), (0.5, 0.49, 0.51)),
        b=((4.0, 3.9, 4.1), (0.95, 0.94, 0.96)),
        c=((1.5, 1.4, 1.6), (0.4, 0.39, 0.41)),
    )
    fig = scatter_figure(summary, readings)
    ax = fig.axes[0]
    regions = [p for p in ax.patches if isinstance(p, Rectangle) and p.get_alpha()]
    assert len(regions) == 1
    region = regions[0]
    assert region.get_x() == IMPROVEMENT_BAND[0] and region.get_y() == MODE_ACCURACY_MIN
    assert region.get_x() + region.get_width() == pytest.approx(IMPROVEMENT_BAND[1])
    assert [t.get_text() for t in ax.texts] == ["M 0.8", "all", "B 1.2"]
    assert len(ax.containers) == 3  # one errorbar per reading
    fig.savefig(tmp_path / "f.png")
    plt.close(fig)
    assert (tmp_path / "f.png").stat().st_size > 1000


def test_coincident_readings_share_one_label():
    readings = [
        ErrorReading("a", "controller", {"B0": 0.8}, "c1"),
        ErrorReading("b", "controller", {"B0": 1.2}, "c2"),
    ]
    same = ((10.5, 10.4, 10.6), (1.0, 1.0, 1.0))
    fig = scatter_figure(_summary(a=same, b=same), readings)
    assert [t.get_text() for t in fig.axes[0].texts] == ["B0 0.8, B0 1.2"]
