"""One convention across ``python -m smcimm`` and ``python -m codegen``: error prefix, defaults in --help,
one default results directory."""

from __future__ import annotations

import argparse

import pytest

from codegen import cli as codegen_cli
from smcimm.cli import main as cli
from smcimm.io.output_paths import DEFAULT_RESULTS_DIR


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def _codegen_parser() -> argparse.ArgumentParser:
    captured = {}
    original = argparse.ArgumentParser.parse_args

    def capture(self, args=None, namespace=None):
        captured["parser"] = self
        return original(self, args, namespace)

    argparse.ArgumentParser.parse_args = capture
    try:
        codegen_cli.parse_args([])
    finally:
        argparse.ArgumentParser.parse_args = original
    return captured["parser"]


def _parsers():
    top = cli.build_parser()
    return {
        "smcimm": top,
        **{f"smcimm {k}": v for k, v in _subparsers(top).items()},
        "codegen": _codegen_parser(),
    }


@pytest.mark.parametrize("name", list(_parsers()))
def test_every_option_shows_its_default_in_help(name):
    parser = _parsers()[name]
    formatter = parser._get_formatter()
    for action in parser._actions:
        if (
            not action.option_strings
            or action.default is argparse.SUPPRESS
            or action.help == argparse.SUPPRESS
        ):
            continue
        if isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
            continue
        text = formatter._expand_help(action)
        assert "(default" in text, (name, action.option_strings, text)


@pytest.mark.parametrize(
    "argv,prefix",
    [
        (["reproduce", "--seeds", "x"], "smcimm reproduce: error: argument --seeds"),
        (["sweep", "--bogus"], "smcimm: error: unrecognized arguments: --bogus"),  # found by the top parser
        ([], "smcimm: error: the following arguments are required: COMMAND"),
    ],
)
def test_usage_errors_are_one_line_with_the_prefix(argv, prefix, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(prefix), err


def test_input_errors_use_the_same_prefix(tmp_path, capsys):
    (tmp_path / "F").write_text("")
    assert cli.main(["reproduce", "--out", str(tmp_path / "F")]) == 2
    assert capsys.readouterr().err.startswith("smcimm reproduce: error: --out ")
    assert codegen_cli.main(["--params", str(tmp_path / "missing.toml")]) == 2
    assert capsys.readouterr().err.startswith("codegen: error: ")
    with pytest.raises(SystemExit) as exit_info:
        codegen_cli.main(["--bogus"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("codegen: error: unrecognized arguments: --bogus")


def test_every_command_writes_to_the_one_results_directory():
    commands = _subparsers(cli.build_parser())
    defaults = {
        name: commands[name].get_default(option)
        for name, option in (
            ("reproduce", "out"),
            ("bench", "out"),
            ("sweep", "results"),
            ("report", "results"),
        )
    }
    assert defaults["reproduce"] == defaults["bench"] == DEFAULT_RESULTS_DIR
    assert defaults["sweep"].parent == defaults["report"].parent == DEFAULT_RESULTS_DIR
    assert DEFAULT_RESULTS_DIR.is_absolute()  # the checkout's results/, wherever the command runs
