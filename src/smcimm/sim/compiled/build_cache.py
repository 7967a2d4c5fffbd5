"""Bound ``build/``: keep the controller libraries of the current hash and the most recently used
others; remove the rest atomically, never one that a process has loaded.

* A process that loads a library holds a shared ``flock`` on the library file for its lifetime
  (:func:`hold`; ``casadi.external`` keeps the library mapped until the process exits) and touches
  it: its modification time is its last use (no other file is written).
* After a build, :func:`prune` keeps every library of the new library's source hash (one per compiler
  flags and per set of baked-in constants, e.g. sweep variants with re-linearised controllers) and the
  :data:`KEEP_RECENT` most recently used of the other hashes. Any other library is removed only if
  its file can be locked exclusively (no process holds it) and it was last used more than
  :data:`GRACE_S` ago (a process that has just found it but not yet loaded it). Removal renames it to
  a hidden name first, so its path either names the complete library or nothing.
"""

from __future__ import annotations

import contextlib
import os
import re
import time
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover  (not POSIX: no locking, nothing is pruned)
    fcntl = None

__all__ = ["KEEP_RECENT", "GRACE_S", "hold", "prune"]

#: Libraries of other source hashes kept besides those of the current one.
KEEP_RECENT = 3
#: A library used (or built) less than this long ago is never removed [s].
GRACE_S = 60.0
_LIBRARY = re.compile(r"^libsmcimm_([0-9a-f]{16})_([0-9a-f]{16})\.so$")
_held: dict[str, object] = {}


def hold(library: str | Path) -> None:
    """Mark ``library`` as in use by this process until it exits (shared lock, last-use time now)."""
    library = Path(library)
    if fcntl is None or str(library) in _held:
        return
    try:
        handle = open(library, "rb")  # noqa: SIM115  (held for the process's lifetime)
        fcntl.flock(handle.fileno(), fcntl.LOCK_SH)
        with contextlib.suppress(OSError):  # a read-only build/: used, but its last use not recorded
            os.utime(library)
    except OSError:
        return
    _held[str(library)] = handle


def _remove_if_unused(library: Path, now: float) -> bool:
    """Remove ``library`` if no process holds its lock and it was not used recently."""
    if now - library.stat().st_mtime < GRACE_S:
        return False
    with open(library, "rb") as handle:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False  # loaded by a running process
        doomed = library.with_name(f".{library.name}.removing-{os.getpid()}")
        os.replace(library, doomed)  # the path now names nothing, never a partial library
        doomed.unlink()
    return True


def prune(current: str | Path, keep_recent: int = KEEP_RECENT) -> list[Path]:
    """Remove the libraries of ``current``'s directory beyond the bound (module docstring).

    Parameters
    ----------
    current : Path
        The library just built or loaded; every library of its source hash is kept.
    keep_recent : int
        Libraries of other source hashes kept, the most recently used first.

    Returns
    -------
    list of Path
        The libraries removed.
    """
    current = Path(current)
    match = _LIBRARY.match(current.name)
    if fcntl is None or match is None or not current.parent.is_dir():
        return []
    others = []
    for path in current.parent.iterdir():
        other = _LIBRARY.match(path.name)
        if other and other.group(1) != match.group(1):
            with contextlib.suppress(OSError):
                others.append((path.stat().st_mtime, path))
    others.sort(reverse=True)
    now, removed = time.time(), []
    for _, path in others[keep_recent:]:
        with contextlib.suppress(OSError):
            if _remove_if_unused(path, now):
                removed.append(path)
    return removed
