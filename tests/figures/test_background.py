"""Figures drawn by forked processes arrive in the caller's directory, and their errors are raised there."""

from __future__ import annotations

import os
import time

import pytest

from smcimm.figures.background import INLINE_VARIABLE, BackgroundFigures, FigureJobError


def _write(directory, share, data):
    """One file per share: the drawing process's pid, the parent's pid (os.getppid) and the data."""
    (directory / f"{share}.txt").write_text(f"{os.getpid()} {os.getppid()} {data}")


def _read(path):
    pid, parent, data = path.read_text().split()
    return int(pid), int(parent), data


def test_every_share_is_drawn_and_moved_into_the_directory(tmp_path):
    job = BackgroundFigures(_write, shares=3)
    job.start("seed0")
    assert [p.name for p in job.collect(tmp_path)] == ["0.txt", "1.txt", "2.txt"]
    first, *others = (_read(tmp_path / f"{share}.txt") for share in range(3))
    assert first[0] != os.getpid() and first[2] == "seed0"
    # the other shares are forked by the first share's process (which prepared), each its own process
    assert all(parent == first[0] and data == "seed0" for _, parent, data in others)
    assert len({first[0], *(pid for pid, _, _ in others)}) == 3


def test_prepare_runs_once_before_the_data_and_the_shares_inherit_it(tmp_path):
    prepared = []

    def draw(directory, share, data):
        (directory / f"{share}.txt").write_text(f"{len(prepared)} {data}")

    job = BackgroundFigures(draw, shares=2, prepare=lambda: prepared.append(os.getpid()))
    job.start("x")
    job.collect(tmp_path)
    assert [(tmp_path / f"{s}.txt").read_text() for s in range(2)] == ["1 x", "1 x"]
    assert prepared == []  # not in this process


def test_start_returns_while_the_figure_process_still_prepares(tmp_path):
    """The data (larger than a pipe's buffer) is handed over without waiting for ``prepare``, which
    here waits for the caller to have returned from ``start``."""
    started = tmp_path / "started"

    def prepare():
        deadline = time.monotonic() + 30.0
        while not started.exists():
            if time.monotonic() > deadline:
                raise TimeoutError("start waited for the figure process to prepare")
            time.sleep(0.005)

    def draw(directory, share, data):
        (directory / f"{share}.txt").write_text(str(len(data)))

    job = BackgroundFigures(draw, shares=2, prepare=prepare)
    job.start("x" * 1_000_000)
    started.touch()
    out = tmp_path / "out"
    out.mkdir()
    assert [p.read_text() for p in job.collect(out)] == ["1000000", "1000000"]


@pytest.mark.parametrize("failing", [0, 1])
def test_an_error_of_a_figure_process_is_raised_by_collect(tmp_path, failing):
    def broken(directory, share, data):
        if share == failing:
            raise OSError("disk full")
        _write(directory, share, data)

    job = BackgroundFigures(broken, shares=2)
    job.start(None)
    with pytest.raises(OSError, match="disk full"):
        job.collect(tmp_path)
    assert not list(tmp_path.iterdir())


def test_an_error_of_prepare_is_raised_by_collect(tmp_path):
    def prepare():
        raise ImportError("no matplotlib")

    job = BackgroundFigures(_write, shares=2, prepare=prepare)
    job.start(None)
    with pytest.raises(ImportError, match="no matplotlib"):
        job.collect(tmp_path)


def test_close_without_start_stops_the_process_and_leaves_no_directory():
    job = BackgroundFigures(_write, shares=2, prepare=lambda: __import__("time").sleep(30))
    directory = job._directory
    job.close()
    assert not directory.exists() and not job._process.is_alive()
    assert job._process.exitcode != 0  # terminated, not left preparing


def test_collect_before_start_is_an_error(tmp_path):
    with pytest.raises(FigureJobError, match="before start"):
        BackgroundFigures(_write).collect(tmp_path)


def test_inline_figures_are_drawn_in_this_process(tmp_path, monkeypatch):
    monkeypatch.setenv(INLINE_VARIABLE, "1")
    prepared = []
    job = BackgroundFigures(_write, shares=2, prepare=lambda: prepared.append(1))
    job.start("d")
    job.collect(tmp_path)
    assert prepared == [1]
    assert [_read(tmp_path / f"{s}.txt")[0] for s in range(2)] == [os.getpid()] * 2
