"""The firmware's MISRA C:2012 check: cppcheck's MISRA addon over the two firmware files, each finding
against the deviation record ``docs/misra_deviations.toml`` (the reasons are in ``docs/misra.md``).

Run as ``python -m tests.codegen.emit.misra_check`` from the repository (``.ci/run`` does). The two
``.c`` files are analysed by two cppcheck processes at once (the addon takes about two minutes per file);
their headers are analysed through the ``.c`` files that include them. The check fails, exit 1, with one
line per difference, when a finding is not in the record, when a function has more findings of a rule
than recorded, and when it has fewer (a stale record hides the next finding of that rule there): the
record is exact. A missing cppcheck, or a cppcheck run that fails, is exit 2.

Findings are keyed by file, enclosing function and rule, not by line, so that regenerating the firmware
with other numbers does not churn the record while a new construct in a function still shows.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import tomllib

REPOSITORY = next(p for p in Path(__file__).resolve().parents if (p / "pyproject.toml").is_file())
RECORD = REPOSITORY / "docs" / "misra_deviations.toml"
FIRMWARE = ("smcimm_embedded.c", "smcimm_embedded_f32.c")

#: One finding per line; ``{id}`` is ``misra-c2012-<rule>`` for the addon's findings, cppcheck's own
#: check name otherwise (those are findings too: none is recorded, so any fails the check).
TEMPLATE = "{file}\t{line}\t{severity}\t{id}\t{message}"
#: Generous: about two minutes per file measured on 2 cores with both files at once; .ci/run's budget
#: is the whole job's, so a hung addon must not take all of it.
TIMEOUT_S = 900.0

#: A function definition as the generator writes it: at column 0, a return type, the name, ``(``.
_DEFINITION = re.compile(r"^(?:static\s+)?(?:inline\s+)?[A-Za-z_][\w\s\*]*?\b([A-Za-z_]\w*)\s*\(")

FILE_SCOPE = "<file scope>"


@dataclass(frozen=True)
class Finding:
    """One cppcheck report: ``file`` is the basename (a header's findings name the header), ``function``
    the enclosing function definition or ``FILE_SCOPE``, ``rule`` the MISRA rule (``"12.3"``) or, for
    cppcheck's own checks, the check's name."""

    file: str
    line: int
    function: str
    rule: str
    message: str


def functions_by_line(source: str) -> list[str]:
    """The enclosing function of each line of C ``source`` (index 0 is line 1): the lines of a function
    definition, from its name to its closing brace; ``FILE_SCOPE`` elsewhere.

    Braces are counted outside comments, string and character literals; a definition is the last line at
    brace depth 0 matching ``_DEFINITION`` before a ``{`` opens depth 1 and not ended by ``;`` (a
    prototype). Braces of a typedef, struct or initialiser at file scope are ``FILE_SCOPE``."""
    names: list[str] = []
    depth = 0
    candidate = current = FILE_SCOPE
    start = 0
    in_comment = False
    for line in source.splitlines():
        if depth == 0:
            match = _DEFINITION.match(line)
            if match and not line.lstrip().startswith(("#", "typedef", "struct", "union", "enum")):
                candidate, start = match.group(1), len(names)
        names.append(current if depth > 0 else FILE_SCOPE)
        i = 0
        while i < len(line):
            if in_comment:
                end = line.find("*/", i)
                if end < 0:
                    break
                in_comment, i = False, end + 2
                continue
            c = line[i]
            if line.startswith("/*", i):
                in_comment, i = True, i + 2
                continue
            if line.startswith("//", i):
                break
            if c in "\"'":
                end = i + 1
                while end < len(line) and line[end] != c:
                    end += 2 if line[end] == "\\" else 1
                i = end + 1
                continue
            if c == "{":
                if depth == 0:
                    current = candidate
                    if candidate != FILE_SCOPE:  # the definition's lines up to its body too
                        names[start:] = [candidate] * (len(names) - start)
                depth += 1
            elif c == "}":
                depth -= 1
                if depth == 0:
                    names[-1] = current
                    current = candidate = FILE_SCOPE
            i += 1
        if depth == 0 and line.rstrip().endswith(";"):
            candidate = FILE_SCOPE  # a prototype or a declaration: no body follows
    return names


def parse(output: str, sources: dict[str, str]) -> list[Finding]:
    """The findings in cppcheck's ``output`` (lines in ``TEMPLATE``); ``sources`` maps a basename to its
    text, for the enclosing functions. Lines not in the template (progress, blank) are ignored; a
    finding in a file not in ``sources`` gets ``FILE_SCOPE``."""
    lines_of = {name: functions_by_line(text) for name, text in sources.items()}
    findings = []
    for line in output.splitlines():
        fields = line.split("\t", 4)
        if len(fields) != 5 or not fields[1].isdigit():
            continue
        path, number, _, check, message = fields
        name = Path(path).name
        table = lines_of.get(name, [])
        lineno = int(number)
        function = table[lineno - 1] if 0 < lineno <= len(table) else FILE_SCOPE
        rule = check.removeprefix("misra-c2012-")
        findings.append(Finding(name, lineno, function, rule, message))
    return findings


def load_record(path: Path = RECORD) -> dict[tuple[str, str, str], int]:
    """The recorded deviations: ``(file, function, rule) -> count``. The TOML holds one table per file,
    one key per function, whose value maps rule to count."""
    try:
        data = tomllib.loads(path.read_text("utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise SystemExit(f"{path}: cannot read the deviation record: {error}") from None
    record = {}
    for file, functions in data.get("files", {}).items():
        for function, rules in functions.items():
            for rule, count in rules.items():
                if not isinstance(count, int) or count < 1:
                    raise SystemExit(
                        f"{path}: files.{file}.{function}.{rule}: expected a count >= 1, got {count!r}"
                    )
                record[(file, function, rule)] = count
    return record


def compare(findings: list[Finding], record: dict[tuple[str, str, str], int]) -> list[str]:
    """One line per difference between ``findings`` and ``record``; empty when they agree exactly."""
    found = Counter((f.file, f.function, f.rule) for f in findings)
    first = {}
    for f in findings:
        first.setdefault((f.file, f.function, f.rule), f)
    problems = []
    for key in sorted(found.keys() | record.keys()):
        file, function, rule = key
        n, allowed = found.get(key, 0), record.get(key, 0)
        where = f"{file}:{function}: rule {rule}"
        if allowed == 0:
            f = first[key]
            problems.append(f"{file}:{f.line}: {function}: rule {rule} not in the record ({n}x): {f.message}")
        elif n > allowed:
            problems.append(f"{where}: {n} findings, {allowed} recorded (a new one: fix it or record it)")
        elif n == 0:
            problems.append(f"{where}: recorded ({allowed}) but no longer found (stale: drop it)")
        elif n < allowed:
            problems.append(f"{where}: {n} findings, {allowed} recorded (lower the record)")
    return problems


def record_toml(findings: list[Finding]) -> str:
    """``findings`` as the ``[files]`` tables of the record, for a reviewer to compare with the record
    (``--counts``): the record is written by hand, each rule with its reason in docs/misra.md."""
    found = Counter((f.file, f.function, f.rule) for f in findings)
    lines = []
    for file, function in sorted({(file, function) for file, function, _ in found}):
        rules = sorted((rule for f, g, rule in found if (f, g) == (file, function)), key=_rule_order)
        counts = ", ".join(f'"{rule}" = {found[(file, function, rule)]}' for rule in rules)
        lines.append(f'files."{file}"."{function}" = {{ {counts} }}')
    return "\n".join(lines)


def _rule_order(rule: str) -> tuple[int, ...]:
    return tuple(int(part) if part.isdigit() else 0 for part in rule.split("."))


def run_cppcheck(directory: Path, files: tuple[str, ...] = FIRMWARE) -> tuple[str, float]:
    """cppcheck with the MISRA addon over ``files`` in ``directory``, one process per file, all at once.
    Returns the reports in ``TEMPLATE`` and the wall time [s]; a failing or hung process is exit 2."""
    cppcheck = shutil.which("cppcheck")
    if cppcheck is None:
        raise SystemExit("cppcheck not found: install Debian's cppcheck package (it brings the MISRA addon)")
    command = [cppcheck, "--addon=misra", "--std=c99", "--quiet", f"--template={TEMPLATE}"]
    start = time.monotonic()
    processes = [
        subprocess.Popen(
            [*command, name], cwd=directory, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for name in files
    ]
    outputs = []
    for name, process in zip(files, processes, strict=True):
        try:
            stdout, stderr = process.communicate(timeout=max(1.0, TIMEOUT_S - (time.monotonic() - start)))
        except subprocess.TimeoutExpired:
            for p in processes:
                p.kill()
            raise SystemExit(f"{name}: cppcheck took more than {TIMEOUT_S:.0f} s") from None
        if process.returncode != 0:
            raise SystemExit(f"{name}: cppcheck exited {process.returncode}: {stderr.strip()[-500:]}")
        outputs.append(stdout + stderr)
    return "\n".join(outputs), time.monotonic() - start


def findings_of(directory: Path = REPOSITORY / "generated") -> tuple[list[Finding], float]:
    """cppcheck's findings over the firmware in ``directory`` and the wall time [s] of the runs."""

    def read() -> dict[str, str]:
        return {p.name: p.read_text("utf-8") for p in directory.glob("smcimm_embedded*.[ch]")}

    sources = read()
    # cppcheck analyses a copy taken in one read: its addon writes .dump and .ctu-info files beside the
    # sources, which would leave generated/ with files the generator did not write (codegen --check
    # fails), and a regeneration during the run cannot mix two versions of a file.
    with tempfile.TemporaryDirectory() as tmp:
        for name, text in sources.items():
            (Path(tmp) / name).write_text(text, "utf-8")
        output, seconds = run_cppcheck(Path(tmp))
    return parse(output, sources), seconds


def check(
    directory: Path = REPOSITORY / "generated", record_path: Path = RECORD
) -> tuple[list[str], int, float]:
    """The differences against the record (empty: the check holds), the number of findings and the
    wall time [s] of the cppcheck runs."""
    record = load_record(record_path)
    findings, seconds = findings_of(directory)
    return compare(findings, record), len(findings), seconds


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv == ["--counts"]:
        print(record_toml(findings_of()[0]))
        return 0
    if argv:
        print(
            f"usage: python -m tests.codegen.emit.misra_check [--counts]; got {' '.join(argv)}",
            file=sys.stderr,
        )
        return 2
    problems, n, seconds = check()
    for line in problems:
        print(line)
    verdict = "differs from" if problems else "matches"
    print(
        f"MISRA C:2012 (cppcheck addon): {n} findings in {', '.join(FIRMWARE)}, {verdict} "
        f"{RECORD.relative_to(REPOSITORY)} ({seconds:.0f} s)"
    )
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
