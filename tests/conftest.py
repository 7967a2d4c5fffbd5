"""Shared fixtures and the two kinds of test.

Tests marked ``paper`` compare with the paper's printed numbers (tests/paper_values.py); they are
skipped, with the reason, when ``model/eha/eha.toml`` or the generated matrices describe another model.
Every other test checks whatever model the parameter file describes (1 to 8 modes): scenarios come
from :func:`scenario_data`, which adapts ``model/eha/scenarios/paper.toml`` to the generated modes.

Hypothesis profiles: ``HYPOTHESIS_PROFILE=ci`` (what ``.ci/run`` uses) derandomises every property
test, so a CI failure replays exactly; the example counts are those written at each test.

Compiled libraries: the session builds into its own temporary directory (``$SMCIMM_BUILD_DIR``, set
here before any test and removed at the end; pytest-xdist workers share the controller's), never into
the checkout's ``build/``, so a test run neither evicts nor adds to the user's libraries.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
from pathlib import Path

import pytest
import tomllib
from hypothesis import HealthCheck, settings

from model.parameters import DEFAULT_PARAMETER_FILE, load_parameters
from smcimm.io.resources import BUILD_DIR_VARIABLE
from tests import paper_values

REPOSITORY = Path(__file__).resolve().parents[1]
#: The session's build directory and the value of ``$SMCIMM_BUILD_DIR`` it replaced (None: unset).
_SESSION_BUILD = pytest.StashKey[tuple[Path, str | None]]()

settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


def _differs(a: float, b: float) -> bool:
    return not math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)


def paper_model_difference() -> str | None:
    """None if the parameter file and the generated matrices are the paper's model, else the reason."""
    from smcimm.io.matrices import load_matrices

    parameters = load_parameters()
    if (
        set(parameters.physical) != set(paper_values.TABLE_1)
        or any(_differs(parameters.physical[k], v) for k, v in paper_values.TABLE_1.items())
        or _differs(parameters.sample_time, paper_values.SAMPLE_TIME)
    ):
        return "parameters differ from the paper's Table 1"
    modes = {name: dict(multipliers) for name, multipliers in parameters.modes}
    if (
        parameters.mode_values  # a mode setting a value (the paper's multiply)
        or list(modes) != list(paper_values.MODES)
        or load_matrices().mode_names != tuple(paper_values.MODES)
        or any(
            set(modes[n]) != set(m) or any(_differs(modes[n][k], v) for k, v in m.items())
            for n, m in paper_values.MODES.items()
        )
    ):
        return "modes differ from the paper's"
    if (
        parameters.sliding_surface != paper_values.SLIDING_SURFACE  # None when designed from poles
        or (parameters.bound_rule, parameters.bound_mode, parameters.bound_factor) != paper_values.BOUND_RULE
    ):
        return "sliding surface or F_tilde_max rule differ from the paper's (5.8)-(5.9)"
    return None


def paper_modes_difference() -> str | None:
    """None if the generated matrices have the paper's modes (names and order), else the reason."""
    return None if mode_names() == tuple(paper_values.MODES) else "modes differ from the paper's"


def pytest_configure(config):
    if not hasattr(config, "workerinput"):  # a pytest-xdist worker inherits its controller's directory
        directory = Path(tempfile.mkdtemp(prefix="smcimm-test-build-"))
        config.stash[_SESSION_BUILD] = (directory, os.environ.get(BUILD_DIR_VARIABLE))
        os.environ[BUILD_DIR_VARIABLE] = str(directory)
    config.addinivalue_line(
        "markers",
        "paper: compares with the paper's printed numbers; skipped when "
        "model/eha/eha.toml is not the paper's model",
    )
    config.addinivalue_line(
        "markers",
        "paper_modes: needs the paper's three modes (the 3-mode scenario "
        "file model/eha/scenarios/paper.toml); skipped otherwise",
    )


def pytest_unconfigure(config):
    if _SESSION_BUILD in config.stash:
        directory, previous = config.stash[_SESSION_BUILD]
        shutil.rmtree(directory, ignore_errors=True)
        if previous is None:
            os.environ.pop(BUILD_DIR_VARIABLE, None)
        else:
            os.environ[BUILD_DIR_VARIABLE] = previous


def pytest_collection_modifyitems(config, items):
    for marker, difference in (("paper", paper_model_difference), ("paper_modes", paper_modes_difference)):
        marked = [item for item in items if item.get_closest_marker(marker)]
        reason = difference() if marked else None
        for item in marked if reason else ():
            item.add_marker(pytest.mark.skip(reason=reason))


def mode_names() -> tuple[str, ...]:
    """The generated matrices' modes (index 0 nominal)."""
    from smcimm.io.matrices import load_matrices

    return load_matrices().mode_names


def fault_schedule(horizon: float, intervals: int = 5) -> list[dict]:
    """``intervals`` equal fault intervals over [0, horizon] s cycling through the generated modes,
    starting (and, for the paper's three, ending) in the nominal one: the paper's normal / friction /
    leakage / friction / normal pattern when r = 3."""
    names = mode_names()
    r = len(names)
    order = [0, 1, 2, 1, 0] if r == 3 and intervals == 5 else [i % r for i in range(intervals)]
    edges = [horizon * i / intervals for i in range(intervals + 1)]
    return [{"mode": names[m], "start": edges[i], "end": edges[i + 1]} for i, m in enumerate(order)]


def scenario_data(steps: int | None = None, intervals: int = 5) -> dict:
    """``model/eha/scenarios/paper.toml`` as a raw mapping, adapted to the generated matrices.

    With the paper's three modes it is the file as written (``steps`` given: the schedule compressed
    into ``steps`` steps, ``intervals`` intervals). With other modes the transition becomes
    ``{ stay = 0.999 }``, mu0 ``"first mode"`` and the schedule :func:`fault_schedule`. A trajectory
    outside another stroke is centred in it.
    """
    from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE

    data = tomllib.loads(DEFAULT_SCENARIO_FILE.read_text(encoding="utf-8"))
    paper_modes = mode_names() == tuple(paper_values.MODES)
    if steps is not None:
        data["time"]["steps"] = steps
    if not paper_modes:
        data["imm"]["transition"] = {"stay": 0.999}
        data["imm"]["mode_probabilities0"] = "first mode"
    stroke = load_parameters().physical["stroke"]
    trajectory = data["trajectory"]
    if (
        not 0.0
        <= trajectory["offset_m"] - trajectory["amplitude_m"]
        < trajectory["offset_m"] + trajectory["amplitude_m"]
        <= stroke
    ):
        trajectory.update(offset_m=stroke / 2, amplitude_m=0.35 * stroke)  # centred in another stroke
    if steps is not None or not paper_modes:
        data["faults"] = fault_schedule(data["time"]["steps"] * data["time"]["sample_time_s"], intervals)
    return data


def model_scenario(steps: int | None = None, intervals: int = 5):
    """:func:`scenario_data` validated into a :class:`smcimm.sim.scenario.Scenario`."""
    from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, parse_scenario

    return parse_scenario(scenario_data(steps, intervals), DEFAULT_SCENARIO_FILE)


#: Flags that make C arithmetic the IEEE operations as written, on any compiler: no fused multiply-add
#: (clang contracts a * b + c even under -std=c99; GCC does not in ISO mode).
NO_CONTRACTION = ("-ffp-contract=off",)


def compiler_contracts_by_default() -> bool:
    """True unless the C compiler is GCC, whose -std=c99 turns floating-point contraction off; then
    builds with and without FMA-capable -march flags give the same bits."""
    import subprocess

    from smcimm.sim.compiled.toolchain import CompilerNotFoundError, find_compiler

    try:
        version = subprocess.run(
            [find_compiler(), "--version"], capture_output=True, text=True, timeout=30, check=False
        ).stdout
    except (CompilerNotFoundError, OSError, subprocess.SubprocessError):
        return True
    return "Free Software Foundation" not in version or "clang" in version.lower()


def set_parameter(text: str, name: str, value: str) -> str:
    """Replace the ``value`` of parameter ``name`` in the text of ``model/eha/eha.toml``."""
    pattern = rf"^({re.escape(name)}\s*=\s*\{{\s*value\s*=\s*)[^,]+"
    new, count = re.subn(pattern, rf"\g<1>{value}", text, flags=re.M)
    assert count == 1, name
    return new


@pytest.fixture
def default_params_text() -> str:
    return DEFAULT_PARAMETER_FILE.read_text()


@pytest.fixture
def write_params(tmp_path):
    """Write a parameter file into the test's temporary directory and return its path."""

    def write(text: str, name: str = "params.toml") -> Path:
        path = tmp_path / name
        path.write_text(text)
        return path

    return write


@pytest.fixture
def without_figures(monkeypatch):
    """``reproduce`` without drawing its figures (the background figure process still starts and is
    collected): for tests of what else it writes and prints, where matplotlib's drawing (seconds per run)
    is not the claim. The figures themselves: tests/cli/test_cli_main.py::test_reproduce_writes_every_file,
    tests/study/test_sliding_audit.py and tests/figures/."""
    import smcimm.cli.main as cli_main

    monkeypatch.setattr(cli_main, "_prepare_figures", lambda: None)
    monkeypatch.setattr(cli_main, "_draw_figure_share", lambda directory, share, data: None)
