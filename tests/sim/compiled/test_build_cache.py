"""build/ stays bounded: current hash and KEEP_RECENT others kept; a library in use is never removed."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from smcimm.sim.compiled import build_cache
from smcimm.sim.compiled.build_cache import GRACE_S, KEEP_RECENT, hold, prune

pytestmark = pytest.mark.skipif(build_cache.fcntl is None, reason="POSIX flock")


def _library(directory, source: str, digest: str, age_s: float):
    path = directory / f"libsmcimm_{source * 16}_{digest * 16}.so"
    path.write_bytes(b"\x7fELF library")
    stamp = time.time() - age_s
    os.utime(path, (stamp, stamp))
    return path


def test_keeps_the_current_hash_and_the_most_recent_others(tmp_path):
    current = _library(tmp_path, "a", "1", 0)
    sibling = _library(tmp_path, "a", "2", 10 * GRACE_S)  # same hash, other flags or constants
    others = [_library(tmp_path, hex(i + 1)[2], "3", (i + 2) * GRACE_S) for i in range(KEEP_RECENT + 3)]
    removed = prune(current)
    assert sorted(removed) == sorted(others[KEEP_RECENT:])  # the oldest beyond KEEP_RECENT
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        p.name for p in [current, sibling, *others[:KEEP_RECENT]]
    )


def test_a_library_held_by_another_process_is_not_removed(tmp_path):
    current = _library(tmp_path, "a", "1", 0)
    old = [_library(tmp_path, c, "3", 100 * GRACE_S) for c in "bcdef"]
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\nfrom smcimm.sim.compiled.build_cache import hold\n"
            "hold(sys.argv[1]); print('held', flush=True); time.sleep(60)",
            str(old[-1]),
        ],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        os.utime(old[-1], (0, 0))  # not recent: only the lock protects it
        removed = prune(current, keep_recent=0)
        assert old[-1] not in removed and old[-1].exists()
        assert sorted(removed) == sorted(old[:-1])
    finally:
        holder.kill()
        holder.wait()
    assert prune(current, keep_recent=0) == [old[-1]]  # released when its process ended
    assert sorted(p.name for p in tmp_path.iterdir()) == [current.name]  # no temp file left


def test_a_recently_used_library_is_not_removed(tmp_path):
    current = _library(tmp_path, "a", "1", 0)
    recent = _library(tmp_path, "b", "1", GRACE_S / 2)
    assert prune(current, keep_recent=0) == [] and recent.exists()


def test_hold_marks_use_in_this_process(tmp_path):
    current = _library(tmp_path, "a", "1", 0)
    used = _library(tmp_path, "b", "1", 100 * GRACE_S)
    hold(used)
    assert prune(current, keep_recent=0) == [] and used.exists()  # flock is per open file: own lock held


def test_loading_the_real_library_holds_it():
    from smcimm.sim.compiled import library

    path = library.build_library()
    library.load_function(str(path), "smc_step")
    assert str(path) in build_cache._held
