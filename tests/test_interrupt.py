"""Ctrl-C: a real SIGINT to the command's whole process group (as a terminal sends it).

One line on stderr, exit 130, no traceback from any process, no process of the group left, no
temporary file or half-written output.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import tomllib

from smcimm.sim.scenario import DEFAULT_SCENARIO_FILE, to_toml
from tests.conftest import REPOSITORY

pytestmark = pytest.mark.skipif(not hasattr(os, "killpg"), reason="POSIX process groups")


def _short_scenario(path: Path, steps: int = 2000) -> Path:
    data = tomllib.loads(DEFAULT_SCENARIO_FILE.read_text(encoding="utf-8"))
    data["time"]["steps"] = steps
    data["faults"] = [
        {"mode": "normal", "start": 0.0, "end": 0.1},
        {"mode": "friction", "start": 0.1, "end": steps * 1e-4},
    ]
    path.write_text(to_toml(data), encoding="utf-8")
    return path


def _start(args: list[str], cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPOSITORY / "src"), str(REPOSITORY)])}
    return subprocess.Popen(
        [sys.executable, *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _interrupt(process: subprocess.Popen, ready, timeout: float = 120.0) -> tuple[int, str]:
    """Wait until ``ready()`` (or the process ends), SIGINT the group, return (status, stderr)."""
    deadline = time.monotonic() + timeout
    while not ready() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGINT)
    try:
        _, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    for _ in range(100):  # workers must be gone too, not only the parent
        if not _group_alive(process.pid):
            break
        time.sleep(0.1)
    else:
        os.killpg(process.pid, signal.SIGKILL)
        pytest.fail("processes of the interrupted command were left running")
    return process.returncode, err


def _last_line(err: str) -> str:
    """The stderr line of the interrupt (progress bars' carriage-return frames stripped)."""
    lines = [line.split("\r")[-1] for line in err.splitlines() if line.split("\r")[-1].strip()]
    return lines[-1] if lines else ""


def _assert_clean(err: str) -> None:
    assert "Traceback" not in err and "KeyboardInterrupt" not in err and "Error" not in err, err


@pytest.mark.slow  # a sweep in a subprocess, interrupted after its first rows
def test_sweep_interrupted_keeps_whole_rows_and_says_how_many(tmp_path):
    _short_scenario(tmp_path / "short.toml")
    (tmp_path / "grid.toml").write_text(
        'name = "t"\nbase = "short.toml"\nseeds = 400\n[[variant]]\nname = "paper-default"\nset = {}\n'
    )
    results = tmp_path / "sweep.csv"
    process = _start(
        [
            "-m",
            "smcimm",
            "sweep",
            "--grid",
            "grid.toml",
            "--results",
            "sweep.csv",
            "--workers",
            "1",
            "--chunk",
            "2",
        ],
        tmp_path,
    )

    def some_rows() -> bool:
        return results.exists() and len(results.read_text().splitlines()) >= 3

    status, err = _interrupt(process, some_rows)
    assert status == 130, err
    _assert_clean(err)
    line = _last_line(err)
    assert line.startswith("smcimm: interrupted; ")
    assert line.endswith(" of 400 cells kept in sweep.csv, rerun to resume")
    kept = int(line.split("; ")[1].split()[0])
    rows = results.read_text().splitlines()
    assert kept >= 2 and len([r for r in rows if not r.startswith("#")]) == kept + 1  # header + whole rows
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grid.toml", "short.toml", "sweep.csv"]


@pytest.mark.slow  # reproduce in a subprocess, interrupted mid-run (bench's interrupt stays in the quick run)
def test_reproduce_interrupted_writes_nothing(tmp_path):
    _short_scenario(tmp_path / "short.toml")
    process = _start(
        [
            "-m",
            "smcimm",
            "reproduce",
            "--scenario",
            "short.toml",
            "--seeds",
            "5000",
            "--out",
            "out",
            "--backend",
            "reference",
        ],
        tmp_path,
    )
    status, err = _interrupt(process, lambda: False, timeout=4.0)
    assert status == 130, err
    _assert_clean(err)
    assert _last_line(err) == "smcimm: interrupted"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["short.toml"]  # no out/, no staging


def test_codegen_interrupted_leaves_no_tree_and_no_staging(tmp_path):
    process = _start(["-m", "codegen", "--out", "gen", "--quiet"], tmp_path)
    status, err = _interrupt(process, lambda: False, timeout=0.5)
    if status == 0:
        pytest.skip("codegen finished before the signal")
    assert status == 130, err
    _assert_clean(err)
    assert _last_line(err) == "codegen: interrupted"
    assert sorted(p.name for p in tmp_path.iterdir()) in ([], ["gen"])


def test_bench_interrupted_leaves_no_bench_json(tmp_path):
    process = _start(
        ["-m", "smcimm", "bench", "--steps", "20000", "--reference-steps", "20000", "--out", "out"], tmp_path
    )
    status, err = _interrupt(process, lambda: False, timeout=3.0)
    assert status == 130, err
    _assert_clean(err)
    assert _last_line(err) == "smcimm: interrupted"
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_an_interrupt_inside_a_finaliser_is_raised_again_after_it():
    """Python drops an exception raised in ``__del__`` (it only reports it); a Ctrl-C that lands there
    is raised again once the finaliser has returned, and is not reported."""
    from smcimm.interrupt import interrupts_outside_finalisers

    class InterruptedWhileFinalised:
        def __del__(self):
            raise KeyboardInterrupt

    reported = []
    previous, sys.unraisablehook = sys.unraisablehook, reported.append
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupts_outside_finalisers():
                InterruptedWhileFinalised()  # finalised at once
                for _ in range(1000):  # the interrupt arrives between bytecodes
                    time.sleep(0.001)
        assert reported == []
        InterruptedWhileFinalised()  # outside: reported and dropped, as Python does
        assert len(reported) == 1 and reported[0].exc_type is KeyboardInterrupt
    finally:
        sys.unraisablehook = previous
