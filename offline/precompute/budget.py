"""A CPU-time budget for one solve in a worker process.

:func:`cpu_budget` arms the process's profiling timer (``ITIMER_PROF``: CPU time of the
process, user plus system, all threads) for ``seconds``. When it runs out, the handler
raises :class:`BudgetSpent` in the solver's Python code, and CasADi's IPOPT interface,
which checks for Python signals at every iteration, stops the NLP it is solving; the
timer then repeats every :data:`REPEAT_S` CPU seconds, so a solver that catches the
exception or carries on after a stopped NLP is stopped again. ``spent`` on the returned
object says whether the budget ran out, whatever the solver then returned or raised.

CPU time rather than wall time, so that which points of a library run out does not
depend on how many other jobs share the machine. Signals reach only the main thread:
the local process pool runs tasks there; a Dask worker does not (see
:func:`offline.precompute.backends.make_backend`).
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

#: CPU seconds between repeated signals after the budget ran out.
REPEAT_S = 0.5


class BudgetSpent(BaseException):
    """Raised in the solver when its CPU budget ran out (a BaseException, so ``except
    Exception`` in solver code does not swallow it)."""


class _Budget:
    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.armed = False
        self.spent = False

    def _handler(self, signum, frame) -> None:
        if self.armed:
            self.spent = True
            raise BudgetSpent(f"CPU budget of {self.seconds:g} s spent")


@contextmanager
def cpu_budget(seconds: float | None):
    """Run the block with at most ``seconds`` of process CPU time (None: no budget).

    Yields an object whose ``spent`` is True once the budget ran out. :class:`BudgetSpent`
    raised by the timer propagates out of the block; the caller catches it.
    """
    budget = _Budget(float("inf") if seconds is None else float(seconds))
    if seconds is None:
        yield budget
        return
    if not seconds > 0:
        raise ValueError(f"seconds: must be > 0, got {seconds}")
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError("cpu_budget: signals reach only the main thread; run the solve there")
    previous = signal.signal(signal.SIGPROF, budget._handler)
    budget.armed = True
    signal.setitimer(signal.ITIMER_PROF, float(seconds), REPEAT_S)
    try:
        yield budget
    finally:
        while True:  # the handler may raise between these statements until armed is False
            try:
                budget.armed = False  # from here a signal already delivered returns without raising
                signal.setitimer(signal.ITIMER_PROF, 0.0, 0.0)
                signal.signal(signal.SIGPROF, previous)
                break
            except BudgetSpent:
                continue


__all__ = ["REPEAT_S", "BudgetSpent", "cpu_budget"]
