"""The MISRA C:2012 check of the firmware (``tests/codegen/emit/misra_check.py``): its parsing and its
comparison with the deviation record on made-up reports (fast), the record against docs/misra.md, and the
real check, cppcheck over both firmware files (slow: about two minutes on 2 cores; skipped without
cppcheck, except in CI, where it fails)."""

from __future__ import annotations

import os
import re
import shutil
import textwrap

import pytest

from tests.codegen.emit import misra_check
from tests.codegen.emit.misra_check import FILE_SCOPE, Finding, compare, functions_by_line, load_record, parse

SOURCE = textwrap.dedent(
    """\
    /* a comment with { a brace */
    typedef union { double value; unsigned long bits; } word;
    static double f(double x);
    static const double table[2] = {
        1.0, 2.0
    };
    static double f(double x) {
        const char *s = "}";
        if (x > 0.0) { return x; }
        return -x;
    }
    int g(int a,
          int b)
    {
        return a, b;
    }
    """
)


def test_functions_by_line_names_bodies_and_leaves_file_scope_alone():
    names = functions_by_line(SOURCE)
    assert names == [FILE_SCOPE] * 6 + ["f"] * 5 + ["g"] * 5


def test_parse_reads_the_template_and_keys_by_function():
    output = "\n".join(
        [
            "Checking x.c ...",  # not a report: ignored
            "gen/x.c\t9\tstyle\tmisra-c2012-15.5\tmisra violation (use --rule-texts=<file> to get proper)",
            "x.c\t15\tstyle\tmisra-c2012-12.3\tmisra violation",
            "x.h\t3\tstyle\tmisra-c2012-5.5\tmisra violation",
            "x.c\t2\terror\tsyntaxError\tsyntax error",
        ]
    )
    findings = parse(output, {"x.c": SOURCE})
    assert [(f.file, f.line, f.function, f.rule) for f in findings] == [
        ("x.c", 9, "f", "15.5"),
        ("x.c", 15, "g", "12.3"),
        ("x.h", 3, FILE_SCOPE, "5.5"),
        ("x.c", 2, FILE_SCOPE, "syntaxError"),
    ]


def _findings(*keys):
    return [
        Finding(file, 10 + i, function, rule, "misra violation")
        for i, (file, function, rule) in enumerate(keys)
    ]


def test_compare_accepts_exactly_the_record():
    record = {("x.c", "f", "15.5"): 2, ("x.c", "g", "12.3"): 1}
    assert compare(_findings(("x.c", "f", "15.5"), ("x.c", "f", "15.5"), ("x.c", "g", "12.3")), record) == []


def test_compare_reports_each_difference_on_its_own_line():
    record = {("x.c", "f", "15.5"): 1, ("x.c", "g", "12.3"): 1, ("x.c", "h", "10.3"): 3}
    findings = _findings(
        ("x.c", "f", "15.5"),
        ("x.c", "f", "15.5"),  # grew
        ("x.c", "f", "13.4"),  # new rule in a recorded function
        ("x.c", "h", "10.3"),  # shrank
    )  # g's 12.3 gone: stale
    problems = compare(findings, record)
    assert len(problems) == 4
    assert any("f: rule 15.5: 2 findings, 1 recorded" in p for p in problems)
    assert any(p.startswith("x.c:12: f: rule 13.4 not in the record") for p in problems)
    assert any("g: rule 12.3: recorded (1) but no longer found" in p for p in problems)
    assert any("h: rule 10.3: 1 findings, 3 recorded" in p for p in problems)


def test_a_finding_in_a_function_not_recorded_fails():
    assert len(compare(_findings(("x.c", "new_function", "15.5")), {("x.c", "f", "15.5"): 1})) == 2


def test_load_record_rejects_a_bad_count(tmp_path):
    path = tmp_path / "record.toml"
    path.write_text('[files."x.c".f]\n"15.5" = 0\n', "utf-8")
    with pytest.raises(SystemExit, match=r"files\.x\.c\.f\.15\.5: expected a count >= 1"):
        load_record(path)


def test_every_recorded_rule_has_a_row_in_the_deviation_record_and_no_row_is_unused():
    """docs/misra.md holds the reasons: one table row per rule, each rule of the TOML among them."""
    recorded = {rule for _, _, rule in load_record()}
    page = (misra_check.REPOSITORY / "docs" / "misra.md").read_text("utf-8").partition("\n## Deviations\n")[2]
    rows = set(re.findall(r"^\| *(\d+\.\d+) *\|", page, re.M))
    assert recorded, "the record is empty: the check would pass on any finding-free run only"
    assert recorded == rows


def test_the_record_covers_both_firmware_files():
    files = {file for file, _, _ in load_record()}
    assert set(misra_check.FIRMWARE) <= files


@pytest.mark.slow
def test_cppcheck_misra_findings_match_the_deviation_record():
    if shutil.which("cppcheck") is None:
        if os.environ.get("CI"):
            pytest.fail("CI without cppcheck: the firmware's MISRA deviations are checked there")
        pytest.skip("cppcheck not installed")
    problems, count, _ = misra_check.check()
    assert count > 0
    assert problems == []
