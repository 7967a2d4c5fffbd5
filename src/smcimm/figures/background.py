"""Figures drawn by forked processes while the main process goes on (the other seeds, the summary).

Drawing the figures of seed 0 is Python-bound matplotlib work of a few times the other seeds'
simulations, with one-time costs in each process that draws (importing matplotlib, the first text
and mathtext). :class:`BackgroundFigures` forks one figure process at once, before seed 0 is
simulated: it pays those costs (``prepare``) on the second core while the main process sets up and
runs seed 0, then waits for the data. :meth:`~BackgroundFigures.start` hands it the data (sent by a
thread, so the caller does not wait for the transfer); the figure process then forks one process per
further share of the figures, which inherits the preparation, and draws the first share itself.
Every drawing process writes into one private temporary directory; :meth:`~BackgroundFigures.collect`
waits for them and moves the files into the caller's (staging) directory, so the atomic writing of
:func:`smcimm.io.output_paths.write_outputs` is unchanged.

The figure processes ignore SIGINT (a terminal sends it to the whole process group; the command acts
on it and then closes the job). Where ``fork`` is unavailable, or with the environment variable
:data:`INLINE_VARIABLE` set (the benchmark's run that times the simulation alone), ``prepare`` and
every share run in :meth:`~BackgroundFigures.collect`.
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["INLINE_VARIABLE", "FigureJobError", "BackgroundFigures"]

INLINE_VARIABLE = "SMCIMM_FIGURES_INLINE"

#: draw(directory, share, data): writes share ``share`` of the figures of ``data`` into ``directory``.
Draw = Callable[[Path, int, Any], object]


class FigureJobError(RuntimeError):
    """A figure process failed (its traceback is on stderr)."""


def _send_error(errors, exc: BaseException) -> None:
    """Send ``exc`` to the parent (re-raised there), or its message if it cannot be pickled."""
    try:
        errors.send(exc)
    except Exception:  # noqa: BLE001 - not picklable: its message
        errors.send(FigureJobError(f"figure process: {type(exc).__name__}: {exc}"))


def _fork_share(draw: Draw, directory: Path, share: int, data, errors, children: list[int]) -> None:
    """Fork a process drawing ``share``; its pid joins ``children`` (SIGTERM held off meanwhile, so
    that the figure process's handler never misses it)."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
    pid = os.fork()
    if pid == 0:
        status = 1
        try:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)
            draw(directory, share, data)
            status = 0
        except BaseException as exc:  # noqa: BLE001 - re-raised by the parent
            _send_error(errors, exc)
        finally:
            os._exit(status)
    children.append(pid)
    signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _figure_process(draw: Draw, shares: int, prepare, directory: Path, data_pipe, parent_end, errors) -> None:
    """Prepare, wait for the data, fork the shares after the first, draw the first; exit status 1 if
    any share failed (its exception sent through ``errors``). ``parent_end``: the parent's end of the
    data pipe, inherited, closed here (else the pipe would never report its end)."""
    parent_end.close()
    children: list[int] = []

    def stop(signum, frame):  # terminated by the parent: the shares' processes with it
        for pid in children:
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        os._exit(1)

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, stop)
    try:
        if prepare is not None:
            prepare()
        try:
            data = data_pipe.recv()
        except EOFError:  # closed without start: nothing to draw
            return
        for share in range(1, shares):
            _fork_share(draw, directory, share, data, errors, children)
        draw(directory, 0, data)
    except BaseException as exc:  # noqa: BLE001 - re-raised by the parent, as if drawn there
        _send_error(errors, exc)
        stop(None, None)
    if any(os.waitpid(pid, 0)[1] != 0 for pid in children):
        raise SystemExit(1)


class BackgroundFigures:
    """A figure process forked now; it draws ``shares`` shares once :meth:`start` hands it the data.

    Parameters
    ----------
    draw : callable(directory, share, data)
        Writes share ``share`` (0 .. shares - 1) of the figures of ``data`` into the existing
        ``directory``; each share in its own process.
    shares : int
        Number of shares (drawing processes).
    prepare : callable(), optional
        One-time work of the figure process before the data arrives (imports, warm-up), inherited by
        the processes of the other shares.
    """

    def __init__(self, draw: Draw, shares: int = 1, prepare: Callable[[], object] | None = None):
        self._draw, self._shares, self._prepare = draw, shares, prepare
        self._directory = Path(tempfile.mkdtemp(prefix="smcimm-figures-"))
        self._process = self._sender = None
        self._data, self._started = None, False
        if "fork" in multiprocessing.get_all_start_methods() and not os.environ.get(INLINE_VARIABLE):
            context = multiprocessing.get_context("fork")
            self._errors, child_errors = context.Pipe(duplex=False)
            child_data, self._data_pipe = context.Pipe(duplex=False)
            self._process = context.Process(
                target=_figure_process,
                daemon=True,
                args=(draw, shares, prepare, self._directory, child_data, self._data_pipe, child_errors),
            )
            self._process.start()
            child_errors.close()
            child_data.close()

    def start(self, data) -> None:
        """Hand ``data`` (picklable) to the figure process, which starts drawing; returns at once."""
        self._started = True
        if self._process is None:
            self._data = data
            return

        def send():
            try:
                self._data_pipe.send(data)
            except OSError:  # the figure process died: collect reports its exit status
                pass
            finally:
                self._data_pipe.close()

        self._sender = threading.Thread(target=send, name="figure-data", daemon=True)
        self._sender.start()

    def collect(self, into: Path) -> list[Path]:
        """Wait for the figures and move them into ``into``; the moved paths.

        Raises
        ------
        Exception
            What ``draw`` (or ``prepare``) raised in a figure process; :class:`FigureJobError` if one
            died otherwise.
        """
        try:
            if not self._started:
                raise FigureJobError("figure job collected before start")
            if self._process is None:
                if self._prepare is not None:
                    self._prepare()
                for share in range(self._shares):
                    self._draw(self._directory, share, self._data)
            else:
                self._sender.join()
                try:
                    error = self._errors.recv()  # an exception, or EOF when every process exits
                except EOFError:
                    error = None
                self._process.join()
                if error is not None:
                    raise error
                if self._process.exitcode != 0:
                    raise FigureJobError(f"figure process: exit status {self._process.exitcode}")
            moved = []
            for path in sorted(self._directory.iterdir()):
                moved.append(Path(shutil.move(str(path), str(Path(into) / path.name))))
            return moved
        finally:
            self.close()

    def close(self) -> None:
        """Stop the figure processes if they still run and remove their directory."""
        if self._process is not None:
            if self._process.is_alive():
                self._process.terminate()
            self._process.join()
            if self._sender is not None:
                self._sender.join()  # ends at the latest when the process is gone
            self._data_pipe.close()
            self._errors.close()
        shutil.rmtree(self._directory, ignore_errors=True)
