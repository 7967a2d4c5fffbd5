"""``python -m codegen --check`` says what changed: file, matrix entry, old and new value."""

from __future__ import annotations

import json
import re

import pytest

from codegen.cli import main
from codegen.emit.tree import describe_difference
from tests.conftest import set_parameter


@pytest.mark.slow  # two generations, about 5.5 s
def test_check_names_the_changed_matrix_entries_with_old_and_new_values(
    tmp_path, default_params_text, write_params, capsys
):
    out = tmp_path / "gen"
    assert main(["--out", str(out), "--quiet"]) == 0
    old = json.loads((out / "eha_matrices.json").read_text())
    mass = float(re.search(r"^M\s*=\s*\{\s*value\s*=\s*([^,]+)", default_params_text, re.M).group(1))
    heavier = write_params(set_parameter(default_params_text, "M", repr(1.2 * mass)))
    assert main(["--params", str(heavier), "--out", str(out), "--check"]) == 1
    err = capsys.readouterr().err
    assert f"out of date ({sum(p.is_file() for p in out.rglob('*'))} file(s))" in err
    assert "first difference at line" not in err
    line = next(x.strip() for x in err.splitlines() if re.match(r"\s*modes\[\w+\]\.F\[2\]\[1\]:", x))
    mode = line[len("modes[") : line.index("]")]
    old_f21 = next(m for m in old["modes"] if m["name"] == mode)["F"][2][1]
    before, after = line.split(": ", 1)[1].split(" -> ")
    assert float(before) == old_f21 and float(after) != old_f21
    assert "differs:    smcimm_step.c" in err and "banner hash: sha256:" in err


def test_json_difference_lists_entries_by_name_and_the_hash_last():
    old = {"_do_not_edit": "a", "modes": [{"name": "normal", "F": [[1.0, 2.0]]}], "source_hash": "h1"}
    new = {"_do_not_edit": "b", "modes": [{"name": "normal", "F": [[1.0, 2.5]]}], "source_hash": "h2"}
    lines = describe_difference("m.json", json.dumps(old).encode(), json.dumps(new).encode())
    assert lines == ["modes[normal].F[0][1]: 2.0 -> 2.5", "source_hash: 'h1' -> 'h2'"]


def test_text_difference_masks_the_banner_hash_and_quotes_old_and_new_lines():
    old = b"// Inputs sha256:" + b"a" * 64 + b"\nint x = 1;\nint y = 2;\n"
    new = b"// Inputs sha256:" + b"b" * 64 + b"\nint x = 1;\nint y = 3;\n"
    lines = describe_difference("f.c", old, new)
    assert lines == [
        f"banner hash: sha256:{'a' * 16} -> sha256:{'b' * 16}",
        "line 3: 'int y = 2;' -> 'int y = 3;'",
    ]


def test_long_differences_are_counted_not_listed():
    old = "".join(f"{i}\n" for i in range(100)).encode()
    new = "".join(f"{i}\n" if i % 2 else f"x{i}\n" for i in range(100)).encode()
    lines = describe_difference("f.c", old, new)
    assert len(lines) == 13 and lines[-1] == "... and 38 more"
