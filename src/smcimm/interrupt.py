"""Ctrl-C: one line on stderr, exit status 130, no traceback, nothing half-written.

* :func:`deferred_interrupts` holds SIGINT off (blocked, delivered at the end) around the short steps
  that must not be cut in half: moving finished files into place, appending a row to a results table.
* The sweep's dask workers ignore SIGINT (``smcimm.sweep.cluster.start_forkserver``): a terminal's Ctrl-C
  goes to the whole process group, and only the command acts on it (it closes the cluster, which
  stops the workers).
* :func:`exit_on_interrupt` turns a KeyboardInterrupt of a command into its one line and 130. A
  Ctrl-C that lands while a finaliser runs (``__del__``, e.g. of a dask future: Python reports an
  exception there as "ignored" and goes on) is delivered again after it
  (:func:`interrupts_outside_finalisers`), so it is neither lost nor printed.
"""

from __future__ import annotations

import _thread
import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator

__all__ = [
    "EXIT_INTERRUPTED",
    "Interrupted",
    "deferred_interrupts",
    "interrupts_outside_finalisers",
    "exit_on_interrupt",
]

#: Exit status after SIGINT (128 + 2, the shell's convention).
EXIT_INTERRUPTED = 130
#: Delay [s] before an interrupt dropped in a finaliser is raised again.
_REDELIVERY_DELAY_S = 0.01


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
def interrupts_outside_finalisers() -> Iterator[None]:
    """While active, a KeyboardInterrupt raised inside a finaliser (which Python passes to
    ``sys.unraisablehook`` and then drops) is raised again in the main thread shortly after the
    finaliser and the hook have returned (from a timer thread: raised in the hook it would be dropped
    again); other unraisable exceptions go to the previous hook."""
    previous, timers = sys.unraisablehook, []

    def hook(unraisable) -> None:
        if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
            timer = threading.Timer(_REDELIVERY_DELAY_S, _thread.interrupt_main)
            timer.daemon = True
            timers.append(timer)
            timer.start()
        else:
            previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = previous
        for timer in timers:  # not delivered once the caller has left: nothing would catch it
            timer.cancel()


def exit_on_interrupt(run: Callable[[], int], prog: str) -> int:
    """``run()``, or, on Ctrl-C, ``"<prog>: interrupted[; what was kept]"`` on stderr and 130.

    SIGINT is ignored from then on, so a second Ctrl-C during the interpreter's shutdown prints no
    traceback either.
    """
    try:
        with interrupts_outside_finalisers():
            return run()
    except KeyboardInterrupt as exc:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        detail = str(exc) if isinstance(exc, Interrupted) and str(exc) else ""
        print(f"{prog}: interrupted{'; ' + detail if detail else ''}", file=sys.stderr, flush=True)
        return EXIT_INTERRUPTED
