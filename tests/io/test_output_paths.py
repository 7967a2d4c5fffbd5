"""Bad output paths and horizons: one line, exit 2, before any work; staged writing leaves nothing
half-written."""

from __future__ import annotations

import os

import pytest
import tomllib

import smcimm.cli.main
import smcimm.sim.simulate
from codegen.cli import main as codegen_main
from smcimm.cli.main import main
from smcimm.io.output_paths import OutputPathError, check_output_dir, check_output_file, write_outputs
from smcimm.sim.memory_estimate import available_memory, format_bytes, memory_problem, run_bytes
from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, to_toml
from tests.conftest import mode_names


@pytest.fixture
def no_simulation(monkeypatch):
    """Any simulation fails the test: the checks must come first."""

    def forbidden(*args, **kwargs):
        raise AssertionError("the simulation ran before the bad input was reported")

    monkeypatch.setattr(smcimm.sim.simulate, "simulate", forbidden)
    monkeypatch.setattr(smcimm.cli.main, "_run_seeds", forbidden)


def _one_line_error(capsys, *fragments) -> str:
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1, error
    for fragment in fragments:
        assert fragment in error, error
    return error


def _scenario_with_steps(path, steps: int) -> str:
    data = tomllib.loads(DEFAULT_SCENARIO_FILE.read_text(encoding="utf-8"))
    data["time"]["steps"] = steps
    data["faults"][-1]["end"] = steps * data["time"]["sample_time_s"]  # a schedule that ends at N T
    path.write_text(to_toml(data), encoding="utf-8")
    return str(path)


def test_reproduce_out_an_existing_file_exits_2_before_simulating(tmp_path, capsys, no_simulation):
    target = tmp_path / "F"
    target.write_text("keep me")
    assert main(["reproduce", "--seeds", "2", "--out", str(target)]) == 2
    _one_line_error(capsys, str(target), "expected a writable directory", "an existing file")
    assert target.read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["F"]


def test_out_below_a_file_exits_2(tmp_path, capsys, no_simulation):
    (tmp_path / "F").write_text("")
    assert main(["reproduce", "--out", str(tmp_path / "F" / "results")]) == 2
    _one_line_error(capsys, "is a file, not a directory")


@pytest.mark.parametrize(
    "command",
    [
        ["sweep", "--results", "{dir}"],
        ["report", "--no-sweep", "--out", "{file}/REPRODUCTION.md"],
        ["bench", "--out", "{file}"],
        ["target", "cortex-m7", "--out", "{file}"],
    ],
)
def test_other_commands_check_their_output_path_first(command, tmp_path, capsys, no_simulation):
    (tmp_path / "F").write_text("")
    argv = [a.format(dir=tmp_path, file=tmp_path / "F") for a in command]
    assert main(argv) == 2
    _one_line_error(capsys, "expected a writable")


def test_codegen_out_an_existing_file_exits_2(tmp_path, capsys):
    target = tmp_path / "F"
    target.write_text("keep me")
    assert codegen_main(["--out", str(target), "--quiet"]) == 2
    _one_line_error(capsys, str(target), "expected a writable directory")
    assert target.read_text() == "keep me" and sorted(p.name for p in tmp_path.iterdir()) == ["F"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_unwritable_directory_is_refused(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    with pytest.raises(OutputPathError, match="not writable"):
        check_output_dir(locked / "results")
    with pytest.raises(OutputPathError, match="not writable"):
        check_output_file(locked / "sweep.csv", "--results")


@pytest.mark.parametrize("steps", [10**10, 10**13])
def test_a_horizon_beyond_memory_is_one_line_naming_the_bytes(steps, tmp_path, capsys, no_simulation):
    scenario = _scenario_with_steps(tmp_path / "long.toml", steps)
    assert main(["reproduce", "--scenario", scenario, "--out", str(tmp_path / "out")]) == 2
    error = _one_line_error(capsys, "long.toml", "time.steps", "fit in memory", "available")
    assert format_bytes(run_bytes(steps, len(mode_names()))) in error
    assert not (tmp_path / "out").exists()


def test_bench_steps_beyond_memory_exits_2(capsys, no_simulation):
    assert main(["bench", "--steps", str(10**12)]) == 2
    _one_line_error(capsys, "--steps", "fit in memory")


def test_memory_estimate_grows_with_steps_runs_and_backend():
    assert run_bytes(2000, runs=2) == 2 * run_bytes(2000)
    assert run_bytes(2000, backend="reference") > run_bytes(2000, backend="compiled")
    assert run_bytes(2000, kept=1) > run_bytes(2000) and run_bytes(2000, n_modes=5) > run_bytes(2000)
    available = available_memory()
    assert available is not None and available > 0
    assert memory_problem(80_000, run_bytes(80_000)) is None  # the paper's horizon fits
    assert "need about" in memory_problem(10**13, run_bytes(10**13))


def test_write_outputs_interrupted_midway_leaves_previous_results(tmp_path):
    out = tmp_path / "results"
    out.mkdir()
    (out / "metrics.json").write_text("previous")

    def interrupted(directory):
        (directory / "metrics.json").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_outputs(out, {"metrics.json": interrupted})
    assert (out / "metrics.json").read_text() == "previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]  # no staging directory left
