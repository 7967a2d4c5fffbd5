"""Figures drawn by a second process arrive in the caller's directory, and its errors are raised there."""

from __future__ import annotations

import os

import pytest

from smcimm.figure_job import BackgroundFigures


def _write(directory):
    (directory / "a.png").write_bytes(str(os.getpid()).encode())


def test_background_figures_are_moved_into_the_directory(tmp_path):
    job = BackgroundFigures(_write)
    assert [p.name for p in job.collect(tmp_path)] == ["a.png"]
    assert (tmp_path / "a.png").exists()


def test_an_error_of_the_figure_process_is_raised_by_collect(tmp_path):
    def broken(directory):
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        BackgroundFigures(broken).collect(tmp_path)
    assert not list(tmp_path.iterdir())


def test_close_without_collect_leaves_no_directory():
    job = BackgroundFigures(_write)
    directory = job._directory
    job.close()
    assert not directory.exists()


def test_inline_figures_are_drawn_in_this_process(tmp_path, monkeypatch):
    from smcimm.figure_job import INLINE_VARIABLE

    monkeypatch.setenv(INLINE_VARIABLE, "1")
    BackgroundFigures(_write).collect(tmp_path)
    assert (tmp_path / "a.png").read_bytes() == str(os.getpid()).encode()
