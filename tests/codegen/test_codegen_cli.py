"""`python -m codegen`: regeneration, --check, byte-identical re-runs and every bad-input case."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from codegen.cli import main
from codegen.emit.tree import check_tree, write_tree
from codegen.generate import build_outputs
from codegen.settings import DEFAULT_OUT_DIR
from model import load_parameters
from tests.conftest import REPOSITORY, set_parameter


def _snapshot(directory):
    return {
        p.relative_to(directory).as_posix(): p.read_bytes()
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


def _copy_of_generated(tmp_path):
    """``tmp_path/gen``: a copy of generated/, which is what `python -m codegen` writes (the two tests
    below check that), as the previous tree a failing run must leave as it was (a copy: no regeneration
    per case)."""
    return Path(shutil.copytree(DEFAULT_OUT_DIR, tmp_path / "gen"))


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
    out = _copy_of_generated(tmp_path)
    (out / "eha_matrices.h").write_text("// edited by hand\n")
    (out / "stray.txt").write_text("x")
    (out / "eha_matrices.json").unlink()
    assert main(["--out", str(out), "--check"]) == 1
    err = capsys.readouterr().err
    assert "differs:    eha_matrices.h" in err
    assert "missing:    eha_matrices.json" in err
    assert "unexpected: stray.txt" in err


@pytest.mark.slow  # two generations in subprocesses, about 7 s; the in-process ones stay quick
def test_other_parameter_file_regenerates_other_matrices(tmp_path, default_params_text, write_params):
    changed_B = repr(1.05 * load_parameters().physical["B"] + 1.0)  # differs from the file's B
    params = write_params(set_parameter(default_params_text, "B", changed_B))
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


def _sub(pattern: str, replacement: str):
    """A mutation replacing the one line matching ``pattern`` (fails if there is not exactly one)."""

    def mutate(text: str) -> str:
        new, count = re.subn(pattern, replacement, text, flags=re.M)
        assert count == 1, pattern
        return new

    return mutate


def _append(section: str):
    """A mutation appending a TOML table: written after the file's last table, valid for any model."""
    return lambda text: text + "\n" + section


def _bound_mode(mode: str):
    """Switch the F_tilde_max rule to "mode_deviation" about ``mode``, whatever the file's rule."""

    def mutate(text: str) -> str:
        head, bounds = text.split("[bounds]", 1)
        bounds = re.sub(r"^mode\s*=.*\n", "", bounds, flags=re.M)
        bounds, count = re.subn(
            r"^rule\s*=.*$", f'rule = "mode_deviation"\nmode = "{mode}"', bounds, flags=re.M
        )
        assert count == 1
        return head + "[bounds]" + bounds

    return mutate


def _mode_table_typo(text: str) -> str:
    """Misspell the last mode's table name (two letters swapped) while bounds.mode still names it."""
    name = re.findall(r"^\[modes\.(\w+)\]", text, flags=re.M)[-1]
    typo = name[0] + name[2] + name[1] + name[3:] if len(name) > 2 else name + "x"
    text = re.sub(rf"^\[modes\.{name}\]", f"[modes.{typo}]", text, flags=re.M)
    return _bound_mode(name)(text)


def _with_plausible(name: str, value: str):
    """Set (or add) the ``plausible`` range of parameter ``name`` to the TOML text ``value``."""

    def edit(match: re.Match) -> str:
        entry = re.sub(r",\s*plausible\s*=\s*\[[^\]]*\]", "", match.group(0))
        return re.sub(
            r'unit\s*=\s*"[^"]*"', lambda unit: f"{unit.group(0)}, plausible = {value}", entry, count=1
        )

    def mutate(text: str) -> str:
        new, count = re.subn(rf"^{re.escape(name)}\s*=\s*\{{.*$", edit, text, flags=re.M)
        assert count == 1, name
        return new

    return mutate


# Every mutation is written against the structure of the parameter file, not its values, so the
# cases hold for any model the file describes (any parameters, 1 to 8 modes).
BAD_INPUTS = {
    "missing key": (_sub(r"^M\s*=\s*\{.*\n", ""), "parameters.M"),
    "unknown parameter": (
        lambda t: t.replace("[parameters]\n", '[parameters]\nC_d = { value = 1.0, unit = "-" }\n'),
        "parameters.C_d",
    ),
    "unknown top-level key": (lambda t: "extra = 1\n" + t, "extra"),
    "unknown key in mode": (_append("[modes.wear]\nLx = 2.0\n"), "modes.wear.Lx"),
    "non-numeric": (lambda t: _bad(t, "B", '"lots"'), "parameters.B.value"),
    "boolean": (lambda t: _bad(t, "B", "true"), "parameters.B.value"),
    "infinite": (lambda t: _bad(t, "beta_e", "inf"), "parameters.beta_e.value"),
    "nan": (lambda t: _bad(t, "L", "nan"), "parameters.L.value"),
    "wrong unit": (_sub(r'unit = "kg"', 'unit = "g"'), "parameters.M.unit"),
    "zero M": (lambda t: _bad(t, "M", "0.0"), "parameters.M.value"),
    "negative V0": (lambda t: _bad(t, "V0", "-2.1789e-4"), "parameters.V0.value"),
    "zero beta_e": (lambda t: _bad(t, "beta_e", "0"), "parameters.beta_e.value"),
    "negative A": (lambda t: _bad(t, "A", "-1.52e-3"), "parameters.A.value"),
    "zero Dp": (lambda t: _bad(t, "Dp", "0.0"), "parameters.Dp.value"),
    "zero T": (_sub(r"(?<=^\[sample_time\]\nvalue = ).*$", "0.0"), "sample_time.value"),
    "negative T": (_sub(r"(?<=^\[sample_time\]\nvalue = ).*$", "-1.0e-4"), "sample_time.value"),
    "negative friction": (lambda t: _bad(t, "B", "-1.0"), "parameters.B.value"),
    "zero fault multiplier": (_append("[modes.wear]\nB = 0.0\n"), "modes.wear.B"),
    "negative fault multiplier": (_append("[modes.wear]\nL = -4.0\n"), "modes.wear.L"),
    "zero velocity operating point": (
        _sub(r"^operating_point\s*=.*$", "operating_point = [0.0, 0.0, 0.0]"),
        "linearisation.operating_point[1]",
    ),
    "state unit not the equations'": (
        _sub(r'(?<=^velocity)(\s*= \{ unit = )"m/s"', r'\1"mm/s"'),
        "states.velocity.unit",
    ),
    "missing state": (_sub(r"^acceleration\s*=.*\n", ""), "states"),
    "input without unit": (_sub(r'^(pump_speed\s*=) \{ unit = "rad/s",', r"\1 {"), "input.pump_speed.unit"),
    "bad bound rule": (_sub(r"^rule\s*=.*$", 'rule = "guess"'), "bounds.rule"),
    "bound mode unknown": (_bound_mode("no_such_mode"), "bounds.mode"),
    "C G = 0": (
        _sub(r"^sliding_surface\s*=.*$", "sliding_surface = [2500.0, 100.0, 0.0]"),
        "controller.sliding_surface",
    ),
    # friction x1000: F33 = 1 - T (1000 B / M + ...) is far below -1 for any EHA near Table 1.
    "unstable discretisation (a friction x1000 mode)": (_append("[modes.wear]\nB = 1000.0\n"), "modes.wear"),
    "not TOML": (lambda t: t + "\n[[[", "(file)"),
    "TOML syntax: a malformed number": (lambda t: _bad(t, "M", "7.3.76"), "parameters.M.value"),
    "TOML syntax: a key set twice": (_sub(r"^(factor\s*=.*)$", "\\1\nfactor = 1.0"), "bounds.factor"),
    "mode table name misspelt": (_mode_table_typo, "bounds.mode"),
    "bound mode misspelt": (lambda t: _bound_mode("friciton")(t), "bounds.mode"),
    "bound mode is the nominal one": (
        lambda t: _bound_mode(re.search(r"^\[modes\.(\w+)\]", t, flags=re.M).group(1))(t),
        "bounds.mode",
    ),
    "mode name not an identifier": (_append('[modes."wear out"]\nB = 2.0\n'), "modes.wear out"),
    "plausible misspelt": (_sub(r"^(M\s*=.*)plausible =", "\\1plausibel ="), "parameters.M.plausibel"),
    "range of one number": (_with_plausible("M", "[0.1]"), "parameters.M.plausible"),
    "range not an array": (_with_plausible("M", "1000.0"), "parameters.M.plausible"),
    "range reversed": (_with_plausible("M", "[1000.0, 0.1]"), "parameters.M.plausible"),
    "range empty": (_with_plausible("M", "[1.0, 1.0]"), "parameters.M.plausible"),
    "range not numbers": (_with_plausible("M", '["0.1", 1000.0]'), "parameters.M.plausible[0]"),
    "range below zero": (_with_plausible("B", "[-1.0, 1.0e7]"), "parameters.B.plausible[0]"),
    "range infinite": (_with_plausible("B", "[0.0, inf]"), "parameters.B.plausible[1]"),
    "operating point of 2 entries for 3 states": (
        _sub(r"^operating_point\s*=.*$", "operating_point = [0.0, 1.0e-3]"),
        "linearisation.operating_point",
    ),
    "sliding surface of 4 entries for 3 states": (
        _sub(r"^sliding_surface\s*=.*$", "sliding_surface = [2500.0, 100.0, 1.0, 1.0]"),
        "controller.sliding_surface",
    ),
    "mode value in the wrong unit": (
        _append('[modes.wear]\nB = { value = 1.0, unit = "kg" }\n'),
        "modes.wear.B.unit",
    ),
    "mode value negative": (
        _append('[modes.wear]\nB = { value = -1.0, unit = "N s/m" }\n'),
        "modes.wear.B.value",
    ),
    "mode value of a positive parameter zero": (
        _append('[modes.wear]\nM = { value = 0.0, unit = "kg" }\n'),
        "modes.wear.M.value",
    ),
    "mode value of an unknown parameter": (
        _append('[modes.wear]\nBx = { value = 1.0, unit = "N s/m" }\n'),
        "modes.wear.Bx",
    ),
    "mode value without a unit": (_append("[modes.wear]\nB = { value = 1.0 }\n"), "modes.wear.B.unit"),
    "mode multiplier a string": (_append('[modes.wear]\nB = "double"\n'), "modes.wear.B"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_one_line_error_exit_2_nothing_written(
    case, tmp_path, default_params_text, write_params, capsys
):
    mutate, key = BAD_INPUTS[case]
    mutated = mutate(default_params_text)
    assert mutated != default_params_text, case
    params = write_params(mutated)
    out = _copy_of_generated(tmp_path)
    before = _snapshot(out)
    assert main(["--params", str(params), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("codegen: error: "), err
    assert str(params) in err and f"key '{key}'" in err and "expected" in err, err
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gen", "params.toml"]


def test_a_mode_may_set_a_value_instead_of_a_multiplier(tmp_path, default_params_text, write_params):
    """``B = { value = 2 B, unit }`` in one mode and ``B = 2.0`` in another give the same F and G bit for
    bit, and the JSON records the value where it records the multipliers."""
    B = load_parameters().physical["B"]
    params = write_params(
        default_params_text
        + f'\n[modes.twice_B]\nB = 2.0\n\n[modes.B_set]\nB = {{ value = {2.0 * B!r}, unit = "N s/m" }}\n'
    )
    assert main(["--params", str(params), "--out", str(tmp_path / "gen"), "--quiet"]) == 0
    modes = {m["name"]: m for m in json.loads((tmp_path / "gen" / "eha_matrices.json").read_text())["modes"]}
    assert modes["twice_B"]["F"] == modes["B_set"]["F"] and modes["twice_B"]["G"] == modes["B_set"]["G"]
    assert modes["B_set"]["multipliers"] == {} and modes["B_set"]["values"] == {"B": 2.0 * B}
    assert "values" not in modes["twice_B"]


def test_equations_that_do_not_depend_on_the_input_are_refused(
    tmp_path, default_params_text, write_params, monkeypatch, capsys
):
    """G = df/du = 0 in a mode (as a plant whose input term vanishes at the operating point would give):
    one line naming the mode's key, exit 2, nothing written."""
    import codegen.design.linearise as lin

    real = lin.linearise_mode
    last = load_parameters().mode_names[-1]

    def no_input_in_last_mode(parameters, mode, factors=None):
        F, G = real(parameters, mode, factors)
        return F, (np.zeros_like(G) if mode == last else G)

    monkeypatch.setattr(lin, "linearise_mode", no_input_in_last_mode)
    params = write_params(default_params_text)
    assert main(["--params", str(params), "--out", str(tmp_path / "gen")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "depends on the input" in err and f"mode '{last}'" in err, err
    assert not (tmp_path / "gen").exists()


def test_a_failing_run_leaves_the_committed_generated_untouched(default_params_text, write_params, capsys):
    """With the default --out (the checkout's generated/): bad input is refused before anything there
    is written, moved or staged."""
    before = _snapshot(DEFAULT_OUT_DIR)

    def siblings():  # the tree, its staging directories and its backup
        return sorted(p.name for p in DEFAULT_OUT_DIR.parent.iterdir() if DEFAULT_OUT_DIR.name in p.name)

    names = siblings()
    for case in ("TOML syntax: a malformed number", "bound mode misspelt", "range reversed"):
        mutate, key = BAD_INPUTS[case]
        assert main(["--params", str(write_params(mutate(default_params_text)))]) == 2
        assert f"key '{key}'" in capsys.readouterr().err
    assert _snapshot(DEFAULT_OUT_DIR) == before
    assert siblings() == names


def test_missing_parameter_file_exit_2(tmp_path, capsys):
    assert main(["--params", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "gen")]) == 2
    assert "nope.toml" in capsys.readouterr().err
    assert not (tmp_path / "gen").exists()


def test_module_entry_point_help_documents_every_option():
    result = subprocess.run(
        [sys.executable, "-m", "codegen", "--help"],
        capture_output=True,
        text=True,
        cwd=REPOSITORY,
        check=True,
    )
    for option in ("--params", "--out", "--check", "--quiet"):
        assert option in result.stdout
    assert "--build" not in result.stdout  # compiling is the runtime's: `python -m smcimm build`


def test_run_killed_between_renames_is_recovered(tmp_path):
    """A crash after `DIR -> .DIR.previous` but before `staging -> DIR` leaves the old tree aside;
    --check still sees it and the next run restores and replaces it."""
    out = _copy_of_generated(tmp_path)
    before = _snapshot(out)
    out.rename(tmp_path / ".gen.previous")
    assert main(["--out", str(out), "--check"]) == 0
    assert main(["--out", str(out), "--quiet"]) == 0
    assert _snapshot(out) == before and not (tmp_path / ".gen.previous").exists()
    assert (out.stat().st_mode & 0o777) != 0o700


def test_templates_refuse_missing_and_unused_values_and_feed_the_source_hash():
    from codegen.emit.c_template import TemplateError, render, template_files
    from codegen.generate import input_files
    from smcimm.io.generated_manifest import load_manifest

    with pytest.raises(TemplateError, match="without a value"):
        render("example_main.c", steps=1)
    with pytest.raises(TemplateError, match="without a placeholder"):
        render("rollout_loop.c", surplus=1)
    hashed = {name for name, _ in input_files()}
    templates = {f"codegen/emit/templates/{p.name}" for p in template_files()}
    assert templates <= hashed
    assert templates <= set(load_manifest().document["inputs"]["files"])  # the runtime's staleness check


def _tree_bytes(directory) -> dict[str, bytes]:
    return {
        p.relative_to(directory).as_posix(): p.read_bytes()
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


@pytest.mark.slow  # a generation in a subprocess per case, about 4 s each
@pytest.mark.parametrize("debug", [False, True])
def test_a_broken_generator_exits_1_and_leaves_generated_untouched(tmp_path, debug):
    """A copy of the checkout (model/, codegen/, generated/) with an import that fails inside the graph
    module: the run reports the exception in one line (or its traceback with --debug), exits 1 and
    writes nothing, rather than emitting a tree without the controller files."""
    import shutil

    for name in ("model", "codegen", "generated"):
        shutil.copytree(REPOSITORY / name, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    broken = tmp_path / "codegen" / "design" / "imm_graph.py"
    text = broken.read_text().replace(
        "from __future__ import annotations\n",
        "from __future__ import annotations\nimport smcimm_no_such_module\n",
        1,
    )
    assert "smcimm_no_such_module" in text
    broken.write_text(text)
    before = _tree_bytes(tmp_path / "generated")
    result = subprocess.run(
        [sys.executable, "-m", "codegen", "--quiet", *(["--debug"] if debug else [])],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONPATH": str(tmp_path)},
    )
    assert result.returncode == 1, result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith(
        "codegen: error: the generator failed: ModuleNotFoundError: No module named 'smcimm_no_such_module'"
    )
    assert ("Traceback (most recent call last)" in result.stderr) == debug
    assert len(result.stderr.strip().splitlines()) == 1 or debug
    assert _tree_bytes(tmp_path / "generated") == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["codegen", "generated", "model"]


@pytest.mark.slow  # a subprocess per package, about 4 s
@pytest.mark.parametrize("package", ["casadi", "numpy"])
def test_a_python_without_the_generators_packages_is_told_how_to_install_them(tmp_path, package):
    """casadi (imported by the generator's run) or numpy (imported with the command line) missing: one
    line naming the package, the interpreter and the install command, exit 2, and no traceback."""
    (tmp_path / package).mkdir()
    (tmp_path / package / "__init__.py").write_text(
        f"raise ModuleNotFoundError(\"No module named '{package}'\", name='{package}')\n"
    )
    result = subprocess.run(
        [sys.executable, "-m", "codegen", "--check"],
        cwd=REPOSITORY,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(REPOSITORY)])},
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip() == (
        f"codegen: error: {package} is not installed in {sys.executable}; run the "
        "Python of the project's environment, or install the project there: "
        "pip install -e ."
    )


@pytest.mark.slow  # a generation in a subprocess, about 4.5 s
def test_a_closed_stdout_ends_the_command_with_status_1_and_the_tree_written(tmp_path):
    """``python -m codegen | head``: the reader closes the pipe before the matrices are printed; the tree
    is written before any output, and nothing is said about a failing generator."""
    out = tmp_path / "generated"
    process = subprocess.Popen(
        [sys.executable, "-m", "codegen", "--out", str(out)],
        cwd=REPOSITORY,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    process.stdout.close()
    stderr = process.stderr.read().decode()
    assert process.wait(timeout=300) == 1, stderr
    assert stderr == ""
    assert _snapshot(out) == _snapshot(DEFAULT_OUT_DIR)  # what the sources produce (tests above)
