"""A check of the checks: the suite serves a model that is not the paper's.

Each case copies the repository into a temporary directory, edits the copy's ``model/eha/eha.toml`` as a
user would, regenerates there (``python -m codegen``), and runs the consistency tests in a subprocess
on the copy: they must pass, and every paper-fidelity test (marker ``paper``) must be reported skipped
with its reason. Slow (a regeneration, a library build and a few hundred tests per case): run by
``.ci/run`` with ``pytest -m slow``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

from tests.conftest import REPOSITORY, set_parameter

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"),
]

#: The generated code against the numpy reference, the backends against each other, the scenario
#: format, the plant, simulation and IMM (the soak, the robustness section, the artifact and sweep
#: machinery run in the quick and slow runs of the main suite; they use the same fixtures).
CONSISTENCY_TESTS = (
    "codegen/test_codegen_cli.py",
    "codegen/design/test_linearise.py",
    "io/test_matrices.py",
    "sim/compiled/test_compiled_backend.py",
    "codegen/design/test_controller_graph.py",
    "codegen/emit/test_firmware_api.py",
    "sim/test_scenario.py",
    "sim/test_plant.py",
    "sim/test_simulate.py",
    "control/test_imm.py",
    "control/test_smc_imm.py",
    "control/test_imm_degenerate.py",
    # tests that once held the paper's sizes or values unmarked: the default tuning's one source, the
    # single-precision API's closed loop, the theorem's inequalities, the sliding audit, the readings
    # grid, the bound coverage
    "io/test_generated_manifest.py",
    "codegen/emit/test_firmware_api_f32.py",
    "control/test_stability_theorem.py",
    "study/test_sliding_audit.py",
    "report/test_report_readings.py",
    "codegen/design/test_certificate.py",
    # the plant file's designed surface and measurement, on the user's model
    "codegen/design/test_surface.py",
    "model/test_measurement.py",
)
IGNORED = shutil.ignore_patterns(
    ".git",
    "build",
    "results",
    "__pycache__",
    ".pytest_cache",
    ".hypothesis",
    "*.so",
    ".generated.*",
    ".venv",
    "*.egg-info",
    "reproduction",
)


def _heavier_mass(text: str) -> str:
    """M = 9.0 kg: the paper's modes, other matrices."""
    return set_parameter(text, "M", "9.0")


def _combined_fault(text: str) -> str:
    """A fourth mode with the friction and the leakage fault together: one table, no other edit (the
    scenario's IMM prior is sized from the modes)."""
    return re.sub(
        r"^(\[linearisation\])", "[modes.combined]\nB = 2.0\nL = 4.0\n\n\\1", text, count=1, flags=re.M
    )


def _one_mode(text: str) -> str:
    """Only the nominal mode; F_tilde_max by the rule that needs no second mode (then zero)."""
    first = re.search(r"^\[modes\.(\w+)\]", text, flags=re.M)
    text = re.sub(
        r"^\[modes\.(?!" + first.group(1) + r"\])\w+\]\n(?:[^\[\n][^\n]*\n)*\n?", "", text, flags=re.M
    )
    bounds = text.index("[bounds]")
    tail = re.sub(r"^mode\s*=.*\n", "", text[bounds:], flags=re.M)
    tail = re.sub(r"^rule\s*=.*$", 'rule = "max_deviation"', tail, count=1, flags=re.M)
    return text[:bounds] + tail


USER_MODELS = {
    "M9": (_heavier_mass, 3, "parameters differ from the paper's Table 1"),
    "combined_mode": (_combined_fault, 4, "modes differ from the paper's"),
    "one_mode": (_one_mode, 1, "modes differ from the paper's"),
}


def _run(args: list[str], cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(cwd / "src"), str(cwd)]))
    return subprocess.run(
        [sys.executable, *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


# One mode is within the paper's structure (an IMM of one filter, F_tilde_max = 0): the default
# transition is then [[1.0]] (codegen.design.tuning) and the compiled rollout's mu (N, 1).
@pytest.mark.parametrize("name", list(USER_MODELS))
def test_consistency_tests_pass_on_a_user_model_and_paper_tests_are_skipped(name, tmp_path):
    edit, n_modes, reason = USER_MODELS[name]
    copy = tmp_path / "repository"
    shutil.copytree(REPOSITORY, copy, ignore=IGNORED)
    parameter_file = copy / "model" / "eha" / "eha.toml"
    parameter_file.write_text(edit(parameter_file.read_text()))
    generated = _run(["-m", "codegen", "--quiet"], copy, 600)
    assert generated.returncode == 0, generated.stderr
    assert _run(["-m", "codegen", "--check"], copy, 600).returncode == 0
    document = json.loads((copy / "generated" / "eha_matrices.json").read_text())
    assert len(document["modes"]) == n_modes

    tests = [f"tests/{t}" for t in CONSISTENCY_TESTS]
    listed = _run(
        [
            "-m",
            "pytest",
            "-q",
            "--collect-only",
            "-p",
            "no:cacheprovider",
            "-m",
            "paper and not slow",
            *tests,
        ],
        copy,
        600,
    )
    paper_tests = {line.strip() for line in listed.stdout.splitlines() if "::" in line}
    assert len(paper_tests) >= 10, listed.stdout
    report = tmp_path / "report.xml"
    run = _run(
        ["-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs", f"--junitxml={report}", *tests], copy, 1800
    )
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
    skipped = {}
    for case in ElementTree.parse(report).getroot().iter("testcase"):
        reason_element = case.find("skipped")
        if reason_element is not None:
            path = case.get("classname").replace(".", "/") + ".py"
            skipped[f"{path}::{case.get('name')}"] = reason_element.get("message", "")
    for test in paper_tests:
        assert test in skipped and reason in skipped[test], (test, skipped.get(test))
    ran = re.search(r"(\d+) passed", run.stdout)
    # 376 on the paper's model: the quick tests of those files (the copy's pyproject has -m 'not slow')
    assert ran is not None and int(ran.group(1)) > 200, run.stdout[-500:]
