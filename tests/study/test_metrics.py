"""The Student t quantile of the confidence intervals against scipy.stats."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import t as student_t

from smcimm.study.metrics import student_t_quantile


@pytest.mark.parametrize("p", [0.975, 0.995, 0.6])
def test_t_quantile_matches_scipy(p):
    """Relative agreement within 64 df eps times the quantile's condition number: the CDF is a sum of about
    df/2 positive terms, each rounded, and a CDF error dA moves t by dA / (2 pdf(t)) (large in the tail)."""
    eps = np.finfo(float).eps
    for df in [*range(1, 60), 99, 199, 499, 999]:
        expected = student_t.ppf(p, df)
        condition = (2 * p - 1) / (2 * student_t.pdf(expected, df) * expected)
        assert abs(student_t_quantile(p, df) - expected) <= 64 * df * eps * condition * expected, df


@pytest.mark.parametrize("p, df", [(0.5, 3), (1.0, 3), (0.9, 0), (0.9, 2.5), (float("nan"), 3)])
def test_t_quantile_rejects_bad_arguments(p, df):
    with pytest.raises(ValueError, match="student_t_quantile"):
        student_t_quantile(p, df)


def test_controller_metrics_are_the_plain_formulas_bit_for_bit():
    """The in-place pass gives exactly the numbers of the plain expressions (same sums, same order)."""
    from smcimm.io.matrices import state_names
    from smcimm.study.metrics import controller_metrics

    rng = np.random.default_rng(11)
    xd, x, u = (
        rng.standard_normal((997, 3)),
        rng.standard_normal((997, 3)) * [1.0, 1e-3, 1e3],
        rng.standard_normal(997),
    )
    error = xd - x
    got = controller_metrics(xd, x, u)
    assert [got["rmse"][s] for s in state_names()] == list(np.sqrt(np.mean(error**2, axis=0)))
    assert [got["max_abs"][s] for s in state_names()] == list(np.max(np.abs(error), axis=0))
    assert got["du_rms"] == float(np.sqrt(np.mean(np.diff(u) ** 2)))
    x[5, 1] = np.nan  # NaN propagates to that state's numbers only
    nan_case = controller_metrics(xd, x, u)
    assert np.isnan(nan_case["max_abs"]["velocity"]) and np.isnan(nan_case["rmse"]["velocity"])
    assert nan_case["max_abs"]["position"] == got["max_abs"]["position"]


def test_state_names_are_the_plants():
    """Metrics key their per-state values by the names the parameter file declares ([states])."""
    from model.parameters import load_parameters
    from smcimm.io.matrices import plant_states, state_names

    declared = load_parameters().states
    assert state_names() == tuple(v.name for v in declared)
    assert [(v.name, v.unit) for v in plant_states()] == [(v.name, v.unit) for v in declared]
