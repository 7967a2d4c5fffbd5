"""smcimm.io.resources: where compiled libraries go, and the test session's own build directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from smcimm.io import resources
from tests.conftest import REPOSITORY


def _tree(directory):
    """Every file under ``directory`` with its size and modification time (None: no directory)."""
    if not directory.is_dir():
        return None
    return {
        p.relative_to(directory).as_posix(): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(directory.rglob("*"))
    }


def test_build_dir_is_the_variable_else_the_checkouts_else_the_user_cache(tmp_path, monkeypatch):
    monkeypatch.setenv(resources.BUILD_DIR_VARIABLE, "~/libraries")
    assert resources.build_dir() == Path.home() / "libraries"
    monkeypatch.delenv(resources.BUILD_DIR_VARIABLE)
    assert resources.checkout() == REPOSITORY and resources.build_dir() == REPOSITORY / "build"
    monkeypatch.setattr(resources, "checkout", lambda: None)  # installed from a wheel
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert resources.build_dir() == tmp_path / "smcimm"


def test_the_session_builds_outside_the_checkout():
    """tests/conftest.py names a directory of the session's own: not build/ of the checkout."""
    session = resources.build_dir()
    assert os.environ[resources.BUILD_DIR_VARIABLE] == str(session)
    assert session.is_dir() and session.name.startswith("smcimm-test-build-")
    assert not session.resolve().is_relative_to(REPOSITORY.resolve())


@pytest.mark.slow
def test_a_test_run_leaves_the_users_build_directory_untouched(tmp_path):
    """A nested run of a test that compiles the library with the default directory, its environment
    without ``$SMCIMM_BUILD_DIR`` (as a user's): build/ of the checkout is as before (absent stays
    absent), and the session's directory is gone afterwards. Slow: the nested run compiles (~5 s)."""
    users = REPOSITORY / "build"
    before = _tree(users)
    environment = {k: v for k, v in os.environ.items() if k != resources.BUILD_DIR_VARIABLE}
    environment["TMPDIR"] = str(tmp_path)  # where tempfile (and so the session's directory) goes
    test = "tests/sim/compiled/test_build_cache.py::test_loading_the_real_library_holds_it"
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", test],
        cwd=REPOSITORY,
        env=environment,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert run.returncode == 0 and "1 passed" in run.stdout, run.stdout[-2000:] + run.stderr[-2000:]
    assert _tree(users) == before
    assert not list(tmp_path.glob("smcimm-test-build-*"))
