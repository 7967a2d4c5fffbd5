"""Command line (python -m smcimm reproduce): outputs, exit status, atomic writing."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

import smcimm.cli.main
from smcimm.cli.main import main
from smcimm.figures.paper import FIGURE_FILES
from smcimm.sim.scenario import to_toml
from smcimm.sim.simulate import TIMESERIES_KEYS
from tests.conftest import mode_names, scenario_data

STEPS = 2000
EXPECTED_FILES = {"metrics.json", "timeseries.npz", *FIGURE_FILES.values(), "sliding_layer_at_switches.png"}


def _write_scenario(path, **changes) -> str:
    """The paper scenario adapted to the generated modes and shortened to STEPS steps (every mode in
    turn), plus ``changes`` per section."""
    data = scenario_data(STEPS, intervals=len(mode_names()))
    for section, values in changes.items():
        data[section].update(values)
    path.write_text(to_toml(data), encoding="utf-8")
    return str(path)


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    base = tmp_path_factory.mktemp("cli")
    scenario = _write_scenario(base / "short.toml")
    out = base / "results"
    status = main(["reproduce", "--scenario", scenario, "--seeds", "2", "--out", str(out)])
    return status, base, out


def test_reproduce_writes_every_file(reproduced):
    status, base, out = reproduced
    assert status == 0
    assert {p.name for p in out.iterdir()} == EXPECTED_FILES
    assert sorted(p.name for p in base.iterdir()) == ["results", "short.toml"]  # no staging left over
    for name in FIGURE_FILES.values():
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_metrics_json_schema(reproduced):
    metrics = json.loads((reproduced[2] / "metrics.json").read_text())
    assert list(metrics) == [
        "scenario",
        "steps",
        "seeds",
        "backend",
        "controllers",
        "improvement",
        "per_seed",
        "sliding",
        "provenance",
    ]
    assert (metrics["scenario"], metrics["steps"], metrics["seeds"], metrics["backend"]) == (
        "paper",
        STEPS,
        2,
        "compiled",
    )  # compiled is the default backend
    assert set(metrics["controllers"]["smc_imm"]) == {"rmse", "max_abs", "du_rms", "mode_accuracy"}
    assert set(metrics["improvement"]) == {"position", "velocity", "acceleration"}
    assert all(len(entry["ci95"]) == 2 for entry in metrics["improvement"].values())
    assert [entry["seed"] for entry in metrics["per_seed"]] == [0, 1]


def test_timeseries_npz_is_the_first_seed(reproduced):
    with np.load(reproduced[2] / "timeseries.npz") as data:
        assert set(data.files) == set(TIMESERIES_KEYS)
        assert data["smc_x"].shape == (STEPS, 3)
        metrics = json.loads((reproduced[2] / "metrics.json").read_text())
        error = data["xd"][:, 0] - data["smc_x"][:, 0]
        assert np.sqrt(np.mean(error**2)) == pytest.approx(metrics["per_seed"][0]["smc"]["rmse"]["position"])


def test_summary_is_printed(tmp_path, capsys, without_figures):
    scenario = _write_scenario(tmp_path / "short.toml")
    assert main(["reproduce", "--scenario", scenario, "--seeds", "1", "--out", str(tmp_path / "out")]) == 0
    captured = capsys.readouterr()
    assert "position [m]" in captured.out and "mode accuracy" in captured.out
    assert "improvement" in captured.out and "single seed" in captured.out
    assert main(["reproduce", "--scenario", scenario, "--out", str(tmp_path / "out20")]) == 0
    assert "Student t interval over 20 per-seed ratios" in capsys.readouterr().out  # default: 20 seeds


def test_bad_scenario_exits_2_and_writes_nothing(tmp_path, capsys):
    scenario = _write_scenario(tmp_path / "bad.toml", controller={"epsilon": -1.0})
    out = tmp_path / "out"
    assert main(["reproduce", "--scenario", scenario, "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1
    assert "bad.toml" in error and "controller.epsilon" in error and "expected a number > 0" in error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_missing_compiler_exits_2_and_reference_still_works(tmp_path, monkeypatch, capsys, without_figures):
    monkeypatch.setenv("SMCIMM_BUILD_DIR", str(tmp_path / "empty-build"))  # nothing built yet
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setenv("PATH", str(tmp_path))  # no cc, gcc or clang either
    out = tmp_path / "out"
    scenario = _write_scenario(tmp_path / "short.toml")
    assert main(["reproduce", "--backend", "compiled", "--scenario", scenario, "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "no C compiler found" in error and "--backend reference" in error
    assert not out.exists()
    argv = ["reproduce", "--backend", "reference", "--seeds", "1", "--scenario", scenario, "--out", str(out)]
    assert main(argv) == 0  # one seed: the numpy reference runs 2,000 steps in a second or two
    assert (out / "metrics.json").exists()


def test_a_failure_while_writing_leaves_nothing(tmp_path, monkeypatch):
    import smcimm.figures.paper

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(smcimm.figures.paper, "write_figures", broken)
    scenario = _write_scenario(tmp_path / "short.toml")
    with pytest.raises(OSError, match="disk full"):
        main(["reproduce", "--scenario", scenario, "--out", str(tmp_path / "out")])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["short.toml"]


def test_build_without_compiler_is_an_error_exit_2(tmp_path, monkeypatch, capsys):
    """`smcimm build` with CC naming a missing compiler: one error line naming it, exit 2, no library."""
    monkeypatch.setenv("SMCIMM_BUILD_DIR", str(tmp_path / "build"))
    monkeypatch.setenv("CC", "no-such-cc-smcimm")
    assert main(["build"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("smcimm build: error: ") and "no-such-cc-smcimm" in err[0]
    assert not list((tmp_path / "build").glob("*.so"))


def test_build_compiles_the_library_into_the_build_dir(tmp_path, monkeypatch, capsys):
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("SMCIMM_BUILD_DIR", str(tmp_path / "build"))
    assert main(["build"]) == 0
    built = capsys.readouterr().out.strip()
    assert (
        built.startswith(f"built {tmp_path / 'build'}/libsmcimm_")
        and len(list((tmp_path / "build").glob("*.so"))) == 1
    )


def test_module_entry_point_and_subcommands():
    parser = smcimm.cli.main.build_parser()
    assert "reproduce" in smcimm.cli.main.SUBCOMMANDS
    with pytest.raises(SystemExit):
        parser.parse_args([])
    result = subprocess.run(
        [sys.executable, "-m", "smcimm", "reproduce", "--help"], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0 and "--backend" in result.stdout


def test_reproduce_with_sensor_faults_reports_each_against_its_fault_free_run(
    tmp_path, capsys, without_figures
):
    """A scenario extending a short base with a sensor fault: the summary line and the metrics block,
    each fault's numbers beside those of the same seeds run without it."""
    _write_scenario(tmp_path / "short.toml")
    faulty = tmp_path / "faulty.toml"
    faulty.write_text(
        'extends = "short"\nname = "short + dropout"\n[[sensor_faults]]\nchannel = "position"\n'
        'kind = "dropout"\nstart = 0.02\nend = 0.03\nvalue = "nan"\n',
        encoding="utf-8",
    )
    out = tmp_path / "out"
    assert main(["reproduce", "--scenario", str(faulty), "--seeds", "2", "--out", str(out)]) == 0
    assert "sensor fault dropout:position@0.02s (100 steps): held 100 / 100" in capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics)[-3:] == ["sliding", "sensor_faults", "provenance"]
    (fault,) = metrics["sensor_faults"]
    assert (fault["steps"], fault["smc_imm"]["imm_skipped_steps"]) == (100, 100.0)
    assert fault["smc_imm"]["fault_free"]["held_steps"] == 0.0
    assert fault["smc_imm"]["plant_fault_taken_during"] is not None
    assert [len(seed["sensor_faults"]) for seed in metrics["per_seed"]] == [1, 1]
