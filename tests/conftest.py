"""Shared fixtures: the default parameter file and a way to write modified copies of it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from model.parameters import DEFAULT_PARAMETER_FILE

REPOSITORY = Path(__file__).resolve().parents[1]


def set_parameter(text: str, name: str, value: str) -> str:
    """Replace the ``value`` of parameter ``name`` in the text of ``model/eha.toml``."""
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
