"""Data-file edges a new user hits: TOML syntax errors located (file, line and column, the key being read),
mode names checked where they are referenced, and the parameters' plausible ranges."""

from __future__ import annotations

import json
import re

import pytest

import model.errors
from codegen.cli import main
from model import load_parameters
from model.errors import ModelInputError, ParameterError, parse_toml
from model.parameters import PHYSICAL_SCHEMA
from smcimm.sim.scenario import ScenarioError, load_scenario, parse_scenario
from smcimm.sim.scenario import to_toml as scenario_to_toml
from tests import paper_values
from tests.conftest import mode_names, scenario_data, set_parameter

# --------------------------------------------------------------------------------------------------
# TOML syntax errors

#: text -> (line, column, key) of the error: tomllib's position, the key read there.
SYNTAX_ERRORS = {
    "M = 7.3.76\n": (1, 8, "M"),
    "[parameters]\nA = 1\nM = { value = 7.3.76, unit = 'kg' }\n": (3, 18, "parameters.M.value"),
    "a = { b = { c = 7.3.7 } }\n": (1, 20, "a.b.c"),
    '["time"]\n"steps" = 8.0.0\n': (2, 14, "time.steps"),
    "[t]\nx = [\n  [1, 2],\n  [3 4],\n]\n": (4, 6, "t.x"),
    "[t]\nx = [1, 2,\n": (2, 11, "t.x"),
    "[bounds]\nfactor = 0.8\nfactor = 0.9\n": (3, 13, "bounds.factor"),
    "[linearisation]\nfoo 3\n": (2, 5, "linearisation.foo"),
    'name = "abc\n': (1, 12, "name"),
    "a = 1\n[[[\n": (2, 3, "(file)"),  # a broken table header: no key to name
    "[t]\na = 1\n[t]\n": (3, 3, "t"),
}


@pytest.mark.parametrize("text", sorted(SYNTAX_ERRORS))
def test_syntax_error_names_line_column_key_and_plain_words(text):
    line, column, key = SYNTAX_ERRORS[text]
    with pytest.raises(ParameterError) as info:
        parse_toml("f.toml", text.encode(), ParameterError)
    error, message = info.value, str(info.value)
    assert (error.line, error.column, error.key) == (line, column, key), message
    assert message.startswith(f"f.toml, line {line}, column {column}: key '{key}': expected valid TOML: ")
    assert "\n" not in message and "(parser: " in message
    assert "(at line" not in message  # the position is in front, once, not in tomllib's words


def test_the_issue_example_in_the_parameter_file(default_params_text, write_params, tmp_path, capsys):
    """M's value typed 7.3.76: one line with the file, line and column, the key and plain words."""
    params = write_params(set_parameter(default_params_text, "M", "7.3.76"))
    line = next(i for i, t in enumerate(params.read_text().splitlines(), 1) if "7.3.76" in t)
    column = params.read_text().splitlines()[line - 1].index("7.3.76") + len("7.3") + 1
    assert main(["--params", str(params), "--out", str(tmp_path / "gen")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(
        f"codegen: error: {params}, line {line}, column {column}: key 'parameters.M.value': "
        "expected valid TOML: "
        "',' or '}' after each value of an inline table { ... } (parser: unclosed inline table), "
        "got 'M "
    )
    # the offending line, quoted (cut to 100 characters: the error is on one line of a terminal)
    assert "value = 7.3.76," in err and err.count("\n") == 1 and err.endswith("'\n")
    assert not (tmp_path / "gen").exists()


def test_position_from_the_exception_attributes_when_tomllib_has_them(monkeypatch):
    """Python 3.14's TOMLDecodeError carries msg, lineno and colno; they are used when present."""

    class Decode(model.errors.tomllib.TOMLDecodeError):
        msg, lineno, colno = "Invalid value", 2, 5

    def loads(text):
        raise Decode("a message without its position")

    monkeypatch.setattr(model.errors.tomllib, "loads", loads)
    with pytest.raises(ParameterError) as info:
        parse_toml("f.toml", b"[t]\nx = ?\n", ParameterError)
    assert (info.value.line, info.value.column, info.value.key) == (2, 5, "t.x")
    assert "(parser: invalid value)" in str(info.value)


def test_invalid_utf8_names_the_line_column_and_byte():
    with pytest.raises(ParameterError) as info:
        parse_toml("f.toml", b"a = 1\nb = '\xff'\n", ParameterError)
    assert str(info.value) == "f.toml, line 2, column 6: key '(file)': expected UTF-8 text, got 'byte 0xff'"


def test_scenario_and_grid_base_syntax_errors_are_located(tmp_path):
    """The scenario loader (and the sweep grid's base scenario) report syntax errors the same way."""
    from smcimm.sweep.grid import load_grid

    text = scenario_to_toml(scenario_data()).replace('"steps" = ', '"steps" = 8.0.0 #', 1)
    broken = tmp_path / "broken.toml"
    broken.write_text(text)
    line = next(i for i, t in enumerate(text.splitlines(), 1) if "8.0.0" in t)
    with pytest.raises(
        ScenarioError, match=rf"broken.toml, line {line}, column \d+: key 'time.steps': expected valid TOML"
    ):
        load_scenario(broken)
    grid = tmp_path / "grid.toml"
    grid.write_text('base = "broken.toml"\n[[variant]]\nname = "a"\nfactor = "f"\nset = {}\n')
    with pytest.raises(ScenarioError, match=rf"broken.toml, line {line}, column \d+: key 'time.steps'"):
        load_grid(grid)


def test_the_generators_tuning_file_is_bad_input_too(tmp_path, monkeypatch, capsys):
    """The scenario file codegen takes its default tuning from (paper.toml): a syntax error or a missing
    key is one line naming the file and key, exit 2, and the tree is not written (not exit 1, "the
    generator failed")."""
    from codegen.design import tuning

    text = tuning.DEFAULT_TUNING_FILE.read_text()
    broken = tmp_path / "paper.toml"
    broken.write_text(re.sub(r"^epsilon\s*=\s*", "epsilon = 1.2.3 #", text, count=1, flags=re.M))
    line = next(i for i, t in enumerate(broken.read_text().splitlines(), 1) if "1.2.3" in t)
    with pytest.raises(
        ModelInputError, match=rf"paper.toml, line {line}, column \d+: key 'controller.epsilon'"
    ):
        tuning.default_tuning(3, broken)
    missing = tmp_path / "missing.toml"
    missing.write_text(re.sub(r"^mu_floor\s*=.*\n", "", text, count=1, flags=re.M))
    with pytest.raises(ModelInputError, match=r"missing.toml: key 'imm.mu_floor': expected a value"):
        tuning.default_tuning(3, missing)
    monkeypatch.setattr(tuning.default_tuning, "__defaults__", (broken,))
    out = tmp_path / "gen"
    assert main(["--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"codegen: error: {broken}, line {line}") and err.count("\n") == 1
    assert not out.exists()


# --------------------------------------------------------------------------------------------------
# mode names, where they are referenced


def test_misspelt_mode_table_is_named_by_the_bound_that_references_it(
    default_params_text, write_params, capsys
):
    names = load_parameters().mode_names
    if len(names) < 2:
        pytest.skip("needs a non-nominal mode")
    target = names[-1]
    typo = target[0] + target[2] + target[1] + target[3:]
    text = re.sub(rf"^\[modes\.{target}\]", f"[modes.{typo}]", default_params_text, flags=re.M)
    head, bounds = text.split("[bounds]", 1)
    bounds = re.sub(r"^mode\s*=.*\n", "", bounds, flags=re.M)
    bounds = re.sub(r"^rule\s*=.*$", f'rule = "mode_deviation"\nmode = "{target}"', bounds, flags=re.M)
    params = write_params(head + "[bounds]" + bounds)
    assert main(["--params", str(params), "--quiet"]) == 2
    err = capsys.readouterr().err
    known = ", ".join([*names[1:-1], typo])
    assert err.startswith(f"codegen: error: {params}: key 'bounds.mode': expected ")
    assert f"[modes]: {known}; did you mean '{typo}'? (a typo here or in the table [modes.{typo}])" in err
    assert err.rstrip().endswith(f"got '{target}'") and err.count("\n") == 1


def test_bound_mode_naming_the_nominal_mode_says_so(default_params_text, write_params):
    nominal = load_parameters().mode_names[0]
    text = re.sub(r"^rule\s*=.*$", 'rule = "mode_deviation"', default_params_text, count=1, flags=re.M)
    text = re.sub(r"^mode\s*=.*$", f'mode = "{nominal}"', text, flags=re.M)
    if f'mode = "{nominal}"' not in text:
        text = text.replace('rule = "mode_deviation"', f'rule = "mode_deviation"\nmode = "{nominal}"')
    with pytest.raises(ParameterError, match=f"'{nominal}' is the nominal mode"):
        load_parameters(write_params(text))


def test_mode_names_must_be_identifiers(default_params_text, write_params):
    for name in ('"wear out"', '"2nd"', '"a*/b"'):
        with pytest.raises(ParameterError) as info:
            load_parameters(write_params(default_params_text + f"\n[modes.{name}]\nB = 2.0\n"))
        assert info.value.key == f"modes.{name.strip(chr(34))}"
    assert (
        "wear_out_2"
        in load_parameters(write_params(default_params_text + "\n[modes.wear_out_2]\nB = 2.0\n")).mode_names
    )


def test_misspelt_fault_mode_in_a_scenario_names_the_close_mode():
    names = mode_names()
    data = scenario_data()
    wanted = names[-1]
    typo = wanted[0] + wanted[2] + wanted[1] + wanted[3:]
    data["faults"][-1]["mode"] = typo
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "s.toml")
    message = str(info.value)
    assert info.value.key == f"faults[{len(data['faults']) - 1}].mode"
    assert f"a mode of the generated matrices ([modes] of the parameter file): {', '.join(names)}" in message
    assert f"; did you mean '{wanted}'?" in message and message.endswith(f"got '{typo}'")


def test_reproduce_with_a_misspelt_fault_mode_or_a_syntax_error_exits_2_and_keeps_the_results(
    tmp_path, capsys
):
    """Through the command line: one line naming the file and key, exit 2, the previous results kept."""
    from smcimm.cli.main import main as smcimm_main

    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("previous")
    data = scenario_data()
    wanted = data["faults"][-1]["mode"]
    data["faults"][-1]["mode"] = wanted + "x"
    typo = tmp_path / "typo.toml"
    typo.write_text(scenario_to_toml(data))
    syntax = tmp_path / "syntax.toml"
    syntax.write_text(scenario_to_toml(scenario_data()).replace('"steps" = ', '"steps" = 8.0.0 #', 1))
    for path, key, words in (
        (typo, f"faults[{len(data['faults']) - 1}].mode", f"did you mean '{wanted}'?"),
        (syntax, "time.steps", "expected valid TOML"),
    ):
        assert smcimm_main(["reproduce", "--scenario", str(path), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(path) in err and f"key '{key}'" in err and words in err, err
    assert [p.name for p in out.iterdir()] == ["metrics.json"]
    assert (out / "metrics.json").read_text() == "previous"


def test_other_misspelt_choices_of_a_scenario_name_the_nearest_option():
    data = scenario_data()
    data["controller"]["gain"] = "certifed"
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data, "s.toml")
    assert info.value.key == "controller.gain"
    assert str(info.value).endswith(
        "expected one of 'paper', 'certified'; did you mean 'certified'?, got 'certifed'"
    )


# --------------------------------------------------------------------------------------------------
# plausible ranges


def _set_plausible(text: str, name: str, value: str | None) -> str:
    """The parameter file with parameter ``name``'s ``plausible`` range set to the TOML ``value`` (or
    removed if None)."""

    def edit(match: re.Match) -> str:
        entry = re.sub(r",\s*plausible\s*=\s*\[[^\]]*\]", "", match.group(0))
        if value is None:
            return entry
        return re.sub(
            r'unit\s*=\s*"[^"]*"', lambda unit: f"{unit.group(0)}, plausible = {value}", entry, count=1
        )

    new, count = re.subn(rf"^{re.escape(name)}\s*=\s*\{{.*$", edit, text, flags=re.M)
    assert count == 1, name
    return new


def _without_ranges(text: str) -> str:
    for name in PHYSICAL_SCHEMA:
        text = _set_plausible(text, name, None)
    return text


def test_committed_file_declares_a_range_for_every_parameter_holding_its_value():
    parameters = load_parameters()
    assert set(parameters.ranges) == set(PHYSICAL_SCHEMA)
    assert parameters.out_of_range() == ()
    for low, high in parameters.ranges.values():
        assert 0.0 <= low < high


def test_the_papers_table_1_is_inside_the_committed_ranges():
    """Table 1 itself (not the file's values, which may be another model's): every value in its range."""
    ranges = load_parameters().ranges
    outside = {
        k: (v, ranges[k]) for k, v in paper_values.TABLE_1.items() if not ranges[k][0] <= v <= ranges[k][1]
    }
    assert outside == {}


def test_value_outside_its_range_warns_with_file_parameter_value_unit_and_range(
    default_params_text, write_params, tmp_path, capsys
):
    text = _set_plausible(_without_ranges(default_params_text), "M", "[0.1, 1000.0]")
    params = write_params(set_parameter(text, "M", "7376.0"))  # grams typed for kilograms
    out = tmp_path / "gen"
    assert main(["--params", str(params), "--out", str(out), "--quiet"]) == 0  # a warning, not an error
    assert capsys.readouterr().err == (
        f"codegen: warning: {params}: parameters.M = 7376 kg is outside its plausible range "
        "[0.1, 1000] kg (parameters.M.plausible); is the value in kg?\n"
    )
    assert json.loads((out / "eha_matrices.json").read_text())["modes"]  # the tree is written
    assert main(["--params", str(params), "--out", str(out), "--check"]) == 0
    assert "parameters.M = 7376 kg" in capsys.readouterr().err  # --check warns too
    # the bounds are inside the range: a value equal to one is plausible
    assert load_parameters(write_params(set_parameter(text, "M", "1000.0"))).out_of_range() == ()


def test_the_committed_ranges_flag_unit_slips(default_params_text, write_params):
    """The issue's case, M = 7376 (kg typed as g), and the other slips the ranges are meant to catch,
    against the ranges the committed file declares: mm for m, cm^3 for m^3, MPa for Pa."""
    physical = load_parameters().physical
    slips = {"M": 1000.0, "stroke": 1000.0, "V0": 1.0e6, "beta_e": 1.0e-6}
    for name, factor in slips.items():
        slipped = load_parameters(
            write_params(set_parameter(default_params_text, name, repr(physical[name] * factor)))
        )
        assert [r.name for r in slipped.out_of_range()] == [name], name


def test_missing_range_is_not_checked(default_params_text, write_params, tmp_path, capsys):
    text = set_parameter(default_params_text, "M", "7376.0")
    for variant in (_set_plausible(text, "M", None), _without_ranges(text)):
        params = write_params(variant)
        assert "M" not in load_parameters(params).ranges
        assert main(["--params", str(params), "--out", str(tmp_path / "gen"), "--quiet"]) == 0
        assert capsys.readouterr().err == ""


def test_range_errors_are_model_input_errors(default_params_text, write_params):
    params = write_params(_set_plausible(default_params_text, "L", "[5e-10, 0.0]"))
    with pytest.raises(ModelInputError) as info:
        load_parameters(params)
    assert info.value.key == "parameters.L.plausible" and "0 <= low < high" in str(info.value)
