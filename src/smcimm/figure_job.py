"""Figures drawn in a forked process while the main process goes on (the other seeds, the summary).

Drawing the figures of seed 0 is Python-bound matplotlib work of about as long as the other seeds'
simulations; a second process draws them on the second core meanwhile. The child writes into a
private temporary directory; :meth:`BackgroundFigures.collect` waits for it and moves its files into
the caller's (staging) directory, so the atomic writing of :func:`smcimm.outputs.write_outputs` is
unchanged. Where ``fork`` is unavailable, or with the environment variable :data:`INLINE_VARIABLE`
set (the benchmark's run that times the simulation alone), the figures are drawn in
:meth:`~BackgroundFigures.collect`.
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable

__all__ = ["INLINE_VARIABLE", "FigureJobError", "BackgroundFigures"]

INLINE_VARIABLE = "SMCIMM_FIGURES_INLINE"


class FigureJobError(RuntimeError):
    """The figure process failed (its traceback is on stderr)."""


def _child(write: Callable[[Path], object], directory: Path, errors) -> None:
    """Write the figures; an exception goes back to the parent through ``errors`` (re-raised there)."""
    try:
        write(directory)
    except Exception as exc:  # noqa: BLE001 - re-raised by the parent, as if drawn there
        try:
            errors.send(exc)
        except Exception:  # noqa: BLE001 - not picklable: its message
            errors.send(FigureJobError(f"figure process: {type(exc).__name__}: {exc}"))
        raise SystemExit(1)


class BackgroundFigures:
    """Run ``write(directory)`` in a forked child now; :meth:`collect` its files later.

    Parameters
    ----------
    write : callable(Path)
        Writes the figure files into the given existing directory.
    """

    def __init__(self, write: Callable[[Path], object]):
        self._write = write
        self._directory = Path(tempfile.mkdtemp(prefix="smcimm-figures-"))
        self._process = None
        if "fork" in multiprocessing.get_all_start_methods() and not os.environ.get(INLINE_VARIABLE):
            context = multiprocessing.get_context("fork")
            self._errors, child_errors = context.Pipe(duplex=False)
            self._process = context.Process(target=_child, args=(write, self._directory, child_errors), daemon=True)
            self._process.start()
            child_errors.close()

    def collect(self, into: Path) -> list[Path]:
        """Wait for the figures and move them into ``into``; the moved paths.

        Raises
        ------
        Exception
            What ``write`` raised in the child; :class:`FigureJobError` if the child died otherwise.
        """
        try:
            if self._process is None:
                self._write(self._directory)
            else:
                try:
                    error = self._errors.recv()      # an exception, or EOF when the child exits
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
        """Stop the child if it still runs and remove its directory."""
        if self._process is not None and self._process.is_alive():
            self._process.terminate()
            self._process.join()
        shutil.rmtree(self._directory, ignore_errors=True)
