"""`python -m codegen`: regeneration, --check, byte-identical re-runs and every bad-input case."""

from __future__ import annotations

import subprocess
import sys

import pytest

from codegen.cli import main
from codegen.emit import check_tree, write_tree
from codegen.generate import build_outputs
from codegen.settings import DEFAULT_OUT_DIR
from conftest import REPOSITORY, set_parameter
from model import load_parameters


def _snapshot(directory):
    return {p.relative_to(directory).as_posix(): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


def test_committed_generated_tree_passes_check():
    assert main(["--check"]) == 0, "generated/ is stale: run `python -m codegen`"


def test_regenerate_into_tmp_equals_committed_tree(tmp_path):
    assert main(["--out", str(tmp_path / "gen"), "--quiet"]) == 0
    assert _snapshot(tmp_path / "gen") == _snapshot(DEFAULT_OUT_DIR)


def test_reruns_are_byte_identical_and_carry_banner(tmp_path):
    first, _, document = build_outputs(load_parameters())
    second, _, _ = build_outputs(load_parameters())
    assert first == second
    digest = document["source_hash"]
    assert digest.startswith("sha256:") and len(digest) == 7 + 64
    for name, content in first.items():
        head = content[:400].decode()
        assert "DO NOT EDIT" in head and digest in head and "python -m codegen" in head, name


def test_check_reports_modified_missing_and_unexpected_files(tmp_path, capsys):
    out = tmp_path / "gen"
    assert main(["--out", str(out), "--quiet"]) == 0
    (out / "eha_matrices.h").write_text("// edited by hand\n")
    (out / "stray.txt").write_text("x")
    (out / "eha_matrices.json").unlink()
    assert main(["--out", str(out), "--check"]) == 1
    err = capsys.readouterr().err
    assert "differs:    eha_matrices.h" in err
    assert "missing:    eha_matrices.json" in err
    assert "unexpected: stray.txt" in err


def test_other_parameter_file_regenerates_other_matrices(tmp_path, default_params_text, write_params):
    params = write_params(set_parameter(default_params_text, "B", "30000.0"))
    assert main(["--params", str(params), "--out", str(tmp_path / "gen"), "--quiet"]) == 0
    assert _snapshot(tmp_path / "gen")["eha_matrices.json"] != _snapshot(DEFAULT_OUT_DIR)["eha_matrices.json"]
    assert main(["--params", str(params), "--out", str(tmp_path / "gen"), "--check"]) == 0
    assert main(["--out", str(tmp_path / "gen"), "--check"]) == 1


def test_write_tree_failure_leaves_previous_tree(tmp_path):
    out = tmp_path / "gen"
    write_tree({"a.txt": b"old"}, out)
    with pytest.raises(TypeError):
        write_tree({"a.txt": b"new", "b.txt": None}, out)  # fails midway through writing
    assert _snapshot(out) == {"a.txt": b"old"}
    assert check_tree({"a.txt": b"old"}, out) == []
    assert [p.name for p in tmp_path.iterdir()] == ["gen"]  # no staging directory left behind


def _bad(text, name, value):
    return set_parameter(text, name, value)


BAD_INPUTS = {
    "missing key": (lambda t: t.replace('M      = { value = 7.376,     unit = "kg",     description = "load mass" }\n', ""), "parameters.M"),
    "unknown parameter": (lambda t: t.replace("[parameters]\n", "[parameters]\nC_d = { value = 1.0, unit = \"-\" }\n"), "parameters.C_d"),
    "unknown top-level key": (lambda t: "extra = 1\n" + t, "extra"),
    "unknown key in mode": (lambda t: t.replace("[modes.leakage]\n", "[modes.leakage]\nLx = 2.0\n"), "modes.leakage.Lx"),
    "non-numeric": (lambda t: _bad(t, "B", '"lots"'), "parameters.B.value"),
    "boolean": (lambda t: _bad(t, "B", "true"), "parameters.B.value"),
    "infinite": (lambda t: _bad(t, "beta_e", "inf"), "parameters.beta_e.value"),
    "nan": (lambda t: _bad(t, "L", "nan"), "parameters.L.value"),
    "wrong unit": (lambda t: t.replace('unit = "kg"', 'unit = "g"'), "parameters.M.unit"),
    "zero M": (lambda t: _bad(t, "M", "0.0"), "parameters.M.value"),
    "negative V0": (lambda t: _bad(t, "V0", "-2.1789e-4"), "parameters.V0.value"),
    "zero beta_e": (lambda t: _bad(t, "beta_e", "0"), "parameters.beta_e.value"),
    "negative A": (lambda t: _bad(t, "A", "-1.52e-3"), "parameters.A.value"),
    "zero Dp": (lambda t: _bad(t, "Dp", "0.0"), "parameters.Dp.value"),
    "zero T": (lambda t: t.replace("value = 1.0e-4", "value = 0.0"), "sample_time.value"),
    "negative T": (lambda t: t.replace("value = 1.0e-4", "value = -1.0e-4"), "sample_time.value"),
    "negative friction": (lambda t: _bad(t, "B", "-1.0"), "parameters.B.value"),
    "zero fault multiplier": (lambda t: t.replace("B = 2.0", "B = 0.0"), "modes.friction.B"),
    "negative fault multiplier": (lambda t: t.replace("L = 4.0", "L = -4.0"), "modes.leakage.L"),
    "zero velocity operating point": (lambda t: t.replace("[0.0, 1.0e-3, 0.0]", "[0.0, 0.0, 0.0]"), "linearisation.operating_point[1]"),
    "bad bound rule": (lambda t: t.replace('rule = "mode_deviation"', 'rule = "guess"'), "bounds.rule"),
    "bound mode unknown": (lambda t: t.replace('mode = "friction"', 'mode = "wear"'), "bounds.mode"),
    "C G = 0": (lambda t: t.replace("[2500.0, 100.0, 1.0]", "[2500.0, 100.0, 0.0]"), "controller.sliding_surface"),
    "unstable discretisation (friction x10 at T = 0.1 ms)": (lambda t: t.replace("B = 2.0", "B = 10.0"), "modes.friction"),
    "not TOML": (lambda t: t + "\n[[[", "(file)"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_one_line_error_exit_2_nothing_written(case, tmp_path, default_params_text, write_params, capsys):
    mutate, key = BAD_INPUTS[case]
    params = write_params(mutate(default_params_text))
    out = tmp_path / "gen"
    assert main(["--out", str(out), "--quiet"]) == 0
    before = _snapshot(out)
    assert main(["--params", str(params), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("codegen: error: "), err
    assert str(params) in err and f"key '{key}'" in err and "expected" in err, err
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gen", "params.toml"]


def test_missing_parameter_file_exit_2(tmp_path, capsys):
    assert main(["--params", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "gen")]) == 2
    assert "nope.toml" in capsys.readouterr().err
    assert not (tmp_path / "gen").exists()


def test_build_without_compiler_is_an_error_exit_2(tmp_path, monkeypatch, capsys):
    """--build with CC naming a missing compiler: one error line naming it, exit 2; generation stands."""
    from smcimm.compiled import library

    monkeypatch.setattr(library, "BUILD_DIR", tmp_path / "build")
    monkeypatch.setenv("CC", "no-such-cc-smcimm")
    assert main(["--out", str(tmp_path / "gen"), "--build", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("codegen: error: --build: ") and "no-such-cc-smcimm" in err[0]
    assert (tmp_path / "gen" / "smcimm_step.c").is_file()
    assert not list((tmp_path / "build").glob("*.so"))


def test_module_entry_point_help_documents_every_option():
    result = subprocess.run([sys.executable, "-m", "codegen", "--help"], capture_output=True, text=True,
                            cwd=REPOSITORY, check=True)
    for option in ("--params", "--out", "--check", "--build", "--quiet"):
        assert option in result.stdout


def test_run_killed_between_renames_is_recovered(tmp_path):
    """A crash after `DIR -> .DIR.previous` but before `staging -> DIR` leaves the old tree aside;
    --check still sees it and the next run restores and replaces it."""
    out = tmp_path / "gen"
    assert main(["--out", str(out), "--quiet"]) == 0
    before = _snapshot(out)
    out.rename(tmp_path / ".gen.previous")
    assert main(["--out", str(out), "--check"]) == 0
    assert main(["--out", str(out), "--quiet"]) == 0
    assert _snapshot(out) == before and not (tmp_path / ".gen.previous").exists()
    assert (out.stat().st_mode & 0o777) != 0o700
