"""Output paths of the commands: checked before any work, written through a staging directory.

Every command checks its output path first (:func:`check_output_dir`, :func:`check_output_file`), so a
simulation never runs only to fail when it writes. Results are written into a hidden staging
directory beside the target (same file system) and moved into place with ``os.replace`` once all are
complete, with SIGINT held off during the moves (:func:`smcimm.interrupt.deferred_interrupts`): an
error, a crash or Ctrl-C while writing leaves the previous results as they were, never a mix of
half-written files. ``metrics.json`` (or the file given as ``last``) is moved last, so its provenance
names the run whose files are present.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from smcimm.interrupt import deferred_interrupts
from smcimm.io import resources

__all__ = [
    "CommandLineError",
    "OutputPathError",
    "DEFAULT_RESULTS_DIR",
    "check_output_dir",
    "check_output_file",
    "write_outputs",
    "write_file_atomically",
]

#: The one default results directory of ``reproduce``, ``bench``, ``sweep`` and ``target``: the checkout's
#: ``results/`` wherever the command is run from (git-ignored), or ``./results`` outside a checkout.
DEFAULT_RESULTS_DIR = resources.output_dir() / "results"
_STALE_STAGING_S = 3600.0  # staging directories older than this are leftovers of a killed run [s]


class CommandLineError(ValueError):
    """A command-line value is unusable; the message is one line naming the option and the expectation."""


class OutputPathError(CommandLineError):
    """An output path given on the command line cannot be written (one line: option, path, expectation)."""

    def __init__(self, option: str, path: str | Path, expected: str, got: str):
        super().__init__(f"{option} {path}: expected {expected}, got {got}")


def _first_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _check_creatable(path: Path, option: str, expected: str) -> None:
    """``path`` does not exist: its nearest existing ancestor must be a writable directory."""
    ancestor = _first_existing(path.parent)
    if not ancestor.is_dir():
        raise OutputPathError(option, path, expected, f"{ancestor} is a file, not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputPathError(option, path, expected, f"{ancestor} is not writable")


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """Check that ``path`` is a writable directory or can be created as one (nothing is created).

    Raises
    ------
    OutputPathError
        ``path`` is an existing file, not writable, or below a file or an unwritable directory.
    """
    path = Path(path)
    expected = "a writable directory"
    if path.exists():
        if not path.is_dir():
            raise OutputPathError(option, path, expected, "an existing file")
        if not os.access(path, os.W_OK | os.X_OK):
            raise OutputPathError(option, path, expected, "a directory that is not writable")
        if not os.access(path.resolve().parent, os.W_OK | os.X_OK):
            raise OutputPathError(
                option, path, expected, f"{path.resolve().parent} (its staging place) not writable"
            )
    else:
        _check_creatable(path, option, expected)
    return path


def check_output_file(path: str | Path, option: str) -> Path:
    """Check that ``path`` is a writable file or can be created (in a writable directory).

    Raises
    ------
    OutputPathError
    """
    path = Path(path)
    expected = "a writable file in a writable directory"
    if path.is_dir():
        raise OutputPathError(option, path, expected, "a directory")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputPathError(option, path, expected, "a file that is not writable")
    if path.parent.exists() and not path.parent.is_dir():
        raise OutputPathError(option, path, expected, f"{path.parent} is a file, not a directory")
    _check_creatable(path, option, expected)
    return path


def _remove_stale_staging(out_dir: Path) -> None:
    for leftover in out_dir.parent.glob(f".{out_dir.name}.staging-*"):
        try:
            if leftover.is_dir() and time.time() - leftover.stat().st_mtime > _STALE_STAGING_S:
                shutil.rmtree(leftover, ignore_errors=True)
        except OSError:
            pass


def write_outputs(
    out_dir: str | Path, writers: Mapping[str, Callable[[Path], Any]], last: str = "metrics.json"
) -> list[Path]:
    """Write files atomically: each writer fills a staging directory next to ``out_dir``, then every
    file is moved into ``out_dir`` with ``os.replace`` (SIGINT deferred meanwhile). If any writer
    fails or is interrupted, nothing is moved and the staging directory is removed.

    Parameters
    ----------
    out_dir : Path
        Destination (created if missing; other files in it are kept).
    writers : mapping of file name -> callable(staging_dir)
        Each callable writes its file(s) into the staging directory (figure writers may write several).
    last : str
        File moved last (the run's provenance; default ``metrics.json``).

    Returns
    -------
    list of Path
        The files now in ``out_dir``.
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_staging(out_dir)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.staging-", dir=out_dir.parent))
    try:
        for writer in writers.values():
            writer(staging)
        with deferred_interrupts():
            out_dir.mkdir(exist_ok=True)
            written = []
            for path in sorted(staging.iterdir(), key=lambda p: (p.name == last, p.name)):
                os.replace(path, out_dir / path.name)
                written.append(out_dir / path.name)
        return written
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def write_file_atomically(path: str | Path, content: bytes | str) -> Path:
    """Write ``content`` to a temporary file beside ``path``, then ``os.replace`` it into place."""
    path = Path(path)
    data = content.encode() if isinstance(content, str) else content
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
        os.chmod(temporary, 0o666 & ~_umask())
        with deferred_interrupts():
            os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
