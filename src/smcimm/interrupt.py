"""Ctrl-C: one line on stderr, exit status 130, no traceback, nothing half-written.

* :func:`deferred_interrupts` holds SIGINT off (blocked, delivered at the end) around the short steps
  that must not be cut in half: moving finished files into place, appending a row to a results table.
* :func:`children_ignore_interrupts` makes processes started inside it (the dask nannies' workers)
  ignore SIGINT: a terminal's Ctrl-C goes to the whole process group, and only the parent should act
  on it (it then closes the cluster, which stops the workers).
* :func:`exit_on_interrupt` turns a KeyboardInterrupt of a command into its one line and 130.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from typing import Callable, Iterator

__all__ = ["EXIT_INTERRUPTED", "Interrupted", "deferred_interrupts", "children_ignore_interrupts",
           "exit_on_interrupt"]

#: Exit status after SIGINT (128 + 2, the shell's convention).
EXIT_INTERRUPTED = 130


class Interrupted(KeyboardInterrupt):
    """A command stopped by Ctrl-C after cleaning up; ``str()`` is the line to print (what was kept)."""


@contextlib.contextmanager
def deferred_interrupts() -> Iterator[None]:
    """Block SIGINT in this thread for the duration (a pending one is delivered on exit)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


@contextlib.contextmanager
def children_ignore_interrupts() -> Iterator[None]:
    """Processes started inside inherit SIGINT ignored (and Python installs no KeyboardInterrupt
    handler in a process started so); this process keeps a Ctrl-C that arrives meanwhile.

    SIGINT is blocked and ignored inside, then its handler restored before it is unblocked. Linux
    queues a blocked signal even while it is ignored, so a Ctrl-C during the block is delivered at
    the end (elsewhere it may be lost; a second Ctrl-C then works).
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def exit_on_interrupt(run: Callable[[], int], prog: str) -> int:
    """``run()``, or, on Ctrl-C, ``"<prog>: interrupted[; what was kept]"`` on stderr and 130.

    SIGINT is ignored from then on, so a second Ctrl-C during the interpreter's shutdown prints no
    traceback either.
    """
    try:
        return run()
    except KeyboardInterrupt as exc:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        detail = str(exc) if isinstance(exc, Interrupted) and str(exc) else ""
        print(f"{prog}: interrupted{'; ' + detail if detail else ''}", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
