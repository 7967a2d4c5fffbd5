"""The modelling-error grid and its report section: grid contents, verdict logic, figure, report hook."""

from __future__ import annotations

import csv

import pytest
import tomllib

from smcimm.report.readings import (
    DEFAULT_ERROR_GRID,
    ErrorReading,
    claim_distance,
    error_readings,
    error_section,
    linear_model_change,
    meets_improvement,
    meets_mode_accuracy,
    verdict,
    verdict_text,
    worsening_factors,
)
from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, to_toml
from smcimm.sweep.runner import load_grid, run_cells, variant_trees
from tests.conftest import mode_names

# The grids' base scenario is model/eha/scenarios/paper.toml as written: its fault schedule must name
# modes the model has (a model without the friction or leakage mode needs a schedule of its own).
_SCHEDULED = {f["mode"] for f in tomllib.loads(DEFAULT_SCENARIO_FILE.read_text(encoding="utf-8"))["faults"]}
pytestmark = pytest.mark.skipif(
    not _SCHEDULED <= set(mode_names()),
    reason="the paper scenario's fault schedule names modes the model does not have",
)

PARAMETERS = {"A", "Dp", "M", "V0", "beta_e", "B", "B0", "L"}


def test_grid_has_every_parameter_both_signs_both_places_and_the_combined_readings():
    grid = load_grid(DEFAULT_ERROR_GRID)
    readings = error_readings(grid)
    assert len(readings) >= 33 and grid.seeds == 100  # run_sweep runs grid.seeds for every variant
    singles = {(r.where, *r.factors.items()) for r in readings if len(r.factors) == 1}
    assert singles == {(w, (p, f)) for w in ("plant", "controller") for p in PARAMETERS for f in (0.8, 1.2)}
    combined = [r for r in readings if len(r.factors) > 1]
    assert {r.where for r in combined} == {"plant", "controller"}
    for reading in combined:
        assert set(reading.factors) == PARAMETERS and set(reading.factors.values()) <= {0.8, 1.2}
    assert len({r.cell for r in readings}) == len(readings)


def test_cells_shared_with_the_readings_grid_carry_the_same_name_and_factor():
    """A row names the variant and factor of the grid that ran it; a shared cell must read the same
    in the sensitivity table whichever grid ran it first."""
    from smcimm.sweep.runner import DEFAULT_GRID_FILE

    readings = {v.cell: v for v in load_grid(DEFAULT_GRID_FILE).variants}
    shared = [v for v in load_grid(DEFAULT_ERROR_GRID).variants if v.cell in readings]
    assert shared  # the four placements readings.toml already had
    for variant in shared:
        assert (variant.name, variant.factor) == (readings[variant.cell].name, readings[variant.cell].factor)


def _summary(**readings):
    """name -> (position improvement (mean, lo, hi), mode accuracy (mean, lo, hi))."""
    return {n: {"improvement_position": imp, "mode_accuracy": acc} for n, (imp, acc) in readings.items()}


def test_verdict_finds_the_readings_meeting_both_claims_and_the_closest():
    summary = _summary(
        far=((10.0, 9.9, 10.1), (1.0, 1.0, 1.0)),
        imp_only=((3.9, 3.8, 4.0), (0.7, 0.69, 0.71)),
        acc_only=((3.0, 2.9, 3.1), (0.95, 0.94, 0.96)),
        edge=((3.45, 3.4, 3.5), (0.89, 0.88, 0.9)),
    )  # both CIs just reach the targets
    judged = verdict(summary)
    assert judged.meets_both == ("edge",) and judged.closest == "edge" and judged.distance == 0.0
    assert judged.meets_improvement == ("imp_only", "edge") and judged.meets_mode_accuracy == (
        "far",
        "acc_only",
        "edge",
    )
    del summary["edge"]
    judged = verdict(summary)
    assert judged.meets_both == ()
    # shortfalls as fractions of the targets: acc_only (3.5 - 3.1) / 4 = 0.1; imp_only (0.9 - 0.71) / 0.9
    assert judged.closest == "acc_only" and judged.distance == pytest.approx(0.1)
    assert claim_distance(*summary["imp_only"].values()) == pytest.approx(0.19 / 0.9)
    assert claim_distance(*summary["far"].values()) == pytest.approx((9.9 - 4.5) / 4.0)
    with pytest.raises(ValueError):
        verdict({})


def _full(imp, acc, near):
    """A summarise() entry with the columns the verdict text reads."""
    return {
        "improvement_position": imp,
        "improvement_velocity": (1.1, 1.0, 1.2),
        "improvement_acceleration": (1.0, 1.0, 1.0),
        "mode_accuracy": acc,
        "misclassified_near_3s": near,
    }


def test_verdict_text_names_the_readings_meeting_both_or_the_closest_with_numbers():
    summary = {
        "fits": _full((3.93, 3.92, 3.95), (0.955, 0.95, 0.96), (0.2, 0.19, 0.21)),
        "fits-too": _full((3.7, 3.6, 3.8), (0.97, 0.96, 0.98), (0.01, 0.0, 0.02)),
        "off": _full((2.0, 1.9, 2.1), (0.5, 0.49, 0.51), (0.4, 0.39, 0.41)),
    }
    text = verdict_text(summary)
    assert text.startswith(
        "**2 of 3 readings meet both claims:** `fits` (position improvement 3.93 [3.92, 3.95]"
    )
    assert "`fits-too` (position improvement 3.7 [3.6, 3.8]" in text and "Closest" not in text
    # misclassified around 3 s: 0.19 > 2 x 0.045 holds for `fits`, 0.0 > 2 x 0.03 fails for `fits-too`
    assert text.endswith("in 1 of 3 readings: `fits`; among those meeting both claims: `fits`.\n")
    del summary["fits"], summary["fits-too"]
    summary["near"] = _full((3.3, 3.2, 3.4), (0.95, 0.94, 0.96), (0.0, 0.0, 0.0))
    text = verdict_text(summary)
    assert text.startswith(
        "**No reading meets both claims.** Closest to both: `near` (position improvement 3.3 [3.2, 3.4]"
    )
    assert "distance 0.025" in text  # (3.5 - 3.4) / 4


def test_claim_checks_use_the_ci_against_the_band():
    assert meets_improvement((4.6, 4.5, 4.7)) and not meets_improvement((4.7, 4.51, 4.8))
    assert meets_improvement((3.45, 3.4, 3.5)) and not meets_improvement((3.4, 3.3, 3.49))
    assert meets_mode_accuracy((0.89, 0.88, 0.9)) and not meets_mode_accuracy((0.89, 0.88, 0.8999))


def test_worsening_factor_is_the_sign_with_the_lower_improvement_ties_to_the_larger():
    readings = [
        ErrorReading(f"{w}-{p}-{f}", w, {p: f}, f"{w}{p}{f}")
        for w in ("plant", "controller")
        for p in ("M", "B0")
        for f in (0.8, 1.2)
    ]
    summary = {
        r.name: {"improvement_position": (imp, imp, imp)}
        for r, imp in zip(
            readings,
            (
                2.0,
                3.0,
                5.0,
                5.0,  # plant: M 0.8 lower; B0 tie
                4.0,
                1.0,
                2.0,
                1.5,
            ),
        )
    }  # controller: M 1.2 lower; B0 1.2 lower
    assert worsening_factors(readings, summary, "plant") == {"M": 0.8, "B0": 1.2}
    assert worsening_factors(readings, summary, "controller") == {"M": 1.2, "B0": 1.2}
    summary["plant-B0-1.2"] = {
        "improvement_position": (5.0 + 2e-15,) * 3
    }  # identical runs, another sum order
    assert worsening_factors(readings, summary, "plant")["B0"] == 1.2
    summary["plant-B0-1.2"] = {"improvement_position": (5.0 + 1e-6,) * 3}
    assert worsening_factors(readings, summary, "plant")["B0"] == 0.8


def test_linear_model_change_of_the_users_parameters():
    from model import load_parameters

    p = load_parameters().physical
    assert linear_model_change({"B0": 1.2}) == 0.0  # only in the sign(x2) term, absent from F and G
    # M divides F1[2, 1] and G[2] whole: 1 / 0.8 - 1; L reaches F1[2, 1] only through B L
    assert linear_model_change({"M": 0.8}) == pytest.approx(0.25, rel=1e-9)
    stiffness_share = p["B"] * p["L"] / (p["A"] ** 2 + p["B"] * p["L"])
    assert linear_model_change({"L": 1.2}) == pytest.approx(0.2 * stiffness_share, rel=1e-6)


STEPS = 400
GRID = """name = "mini"
base = "short.toml"
seeds = 2

[[variant]]
name = "paper-default"
factor = "reference"
set = {}

[[variant]]
name = "error-plant-M-0.8"
factor = "plant"
set = { "modelling_error.factors" = { M = 0.8 } }

[[variant]]
name = "error-controller-M-1.2"
factor = "controller"
set = { "modelling_error.where" = "controller", "modelling_error.factors" = { M = 1.2 } }

[[variant]]
name = "error-plant-all-worse"
factor = "plant"
set = { "modelling_error.factors" = { M = 0.8, B = 1.2 } }
"""


def _mini_results(tmp_path):
    data = tomllib.loads(DEFAULT_SCENARIO_FILE.read_text())
    data["time"]["steps"] = STEPS
    data["faults"] = [
        {"mode": "normal", "start": 0.0, "end": 0.02},
        {"mode": "friction", "start": 0.02, "end": STEPS * 1e-4},
    ]
    (tmp_path / "short.toml").write_text(to_toml(data))
    (tmp_path / "grid.toml").write_text(GRID)
    grid = load_grid(tmp_path / "grid.toml")
    trees = variant_trees(grid, {v.name for v in grid.variants})  # the controller-side readings' trees
    rows = [
        row
        for v in grid.variants
        for row in run_cells(
            grid.base_data, str(grid.base_path), v, [0, 1], "reference", generated_dir=trees.get(v.name)
        )
    ]
    results = tmp_path / "results.csv"
    with results.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return grid, results


def test_report_writes_the_section_from_the_grid_rows(tmp_path):
    from smcimm.report.reproduction import write_report

    grid, results = _mini_results(tmp_path)
    out = write_report(
        results, tmp_path / "REPRODUCTION.md", cells={v.cell for v in grid.variants}, error_grid=grid
    )
    text = out.read_text()
    section = text[text.index("## Where the 20% error sits") :]
    table = [line for line in section.splitlines() if line.startswith("| `")]
    assert len(table) == 4 and (
        "readings meet both claims:** `" in section
        or "No reading meets both claims.** Closest to both: `" in section
    )
    assert "`error-plant-all-worse` uses M x 0.8, B x 1.2" in section  # the computed sign check is stated
    assert (tmp_path / "reproduction" / "modelling_error.png").stat().st_size > 1000
    again = write_report(
        results, tmp_path / "REPRODUCTION.md", cells={v.cell for v in grid.variants}, error_grid=grid
    ).read_text()
    assert again == text  # deterministic


def test_section_without_rows_says_what_to_run(tmp_path):
    grid = load_grid(DEFAULT_ERROR_GRID)
    text = error_section([], grid, tmp_path / "REPRODUCTION.md")
    assert (
        "No rows of `modelling_error.toml`" in text and "--grid model/eha/sweeps/modelling_error.toml" in text
    )
    assert not (tmp_path / "reproduction").exists()


def test_report_with_a_missing_error_grid_exits_2_and_writes_nothing(tmp_path, capsys):
    from smcimm.cli.main import main

    out = tmp_path / "out" / "REPRODUCTION.md"
    status = main(["report", "--no-sweep", "--error-grid", str(tmp_path / "missing.toml"), "--out", str(out)])
    message = capsys.readouterr().err.strip()
    assert status == 2 and "missing.toml" in message and len(message.splitlines()) == 1
    assert not out.parent.exists()


def test_change_text_compares_the_readings_meeting_both_with_the_rest():
    from smcimm.report.readings import _change_text

    summary = _summary(
        fits=((4.0, 3.9, 4.1), (0.95, 0.94, 0.96)),
        weak=((3.0, 2.9, 3.1), (0.95, 0.94, 0.96)),
        strong=((2.0, 1.9, 2.1), (0.5, 0.49, 0.51)),
        none=((10.0, 9.9, 10.1), (1.0, 1.0, 1.0)),
    )
    changes = {"fits": 0.05, "weak": 0.05, "strong": 0.25, "none": 0.0}
    text = _change_text(summary, changes)
    assert text == (
        "Linear model change of the readings that meet both claims: `fits` 0.050; of the 2 other "
        "readings that change the linear model, 1 change it as little or less: `weak`.\n"
    )
    del summary["fits"]
    assert _change_text(summary, changes) == ""
