"""The time limit of the backward recursion (``[backward] time_limit``).

A single step of a costly backend (a capped H-polytope in 6 or more dimensions) can run for
many minutes, so checking the clock between steps is not enough: in the main thread of a Unix
process, ``Deadline`` arms SIGALRM, whose handler raises ``TimeLimitError`` wherever the step
is (only inside a step: ``guarded``). A broad ``except`` around a C library call may swallow
that raise, so the alarm rings again every RETRY seconds or so until the error gets through.
Elsewhere (another thread, no SIGALRM) the limit is checked between steps only. A single call
into C cannot be interrupted at all: such calls that can run for minutes go to a child process
(``setreps.interruptible.in_child``), whose parent waits in short polls the alarm gets through.
"""

from __future__ import annotations

import random
import signal
import threading
import time
from contextlib import contextmanager
from types import FrameType, TracebackType
from typing import Iterator

from .errors import TimeLimitError

#: Mean seconds between two raises once the limit has passed (each gap drawn in [0.5, 1.5] RETRY).
RETRY = 0.5
_GAPS = random.Random(0)  # its own stream: the global one is left alone


class Deadline:
    """``with Deadline(limit):`` around the recursion, ``with deadline.guarded():`` around each
    step: a ``TimeLimitError`` (step unset) is raised inside a guarded step once ``limit``
    seconds have passed, or at the start of the next one if the alarm rang outside a step (or
    there is no alarm); ``limit`` None: never."""

    def __init__(self, limit: float | None) -> None:
        self.limit = limit
        self.start = time.perf_counter()
        self._previous: object = None
        self._armed = self._guarded = self._rang = False

    def _expired(self) -> TimeLimitError:
        return TimeLimitError(f"the time limit of {self.limit:g} s passed during this step "
                              f"({time.perf_counter() - self.start:.1f} s)", step=None)

    def _ring(self, signum: int, frame: FrameType | None) -> None:
        self._rang = True
        # again after a random fraction of RETRY: a fixed period could stay in phase with a loop
        # that swallows every raise
        signal.setitimer(signal.ITIMER_REAL, RETRY * (0.5 + _GAPS.random()))
        if self._guarded:
            raise self._expired()

    def __enter__(self) -> "Deadline":
        self.start = time.perf_counter()
        if (self.limit is not None and hasattr(signal, "setitimer")
                and threading.current_thread() is threading.main_thread()):
            self._previous = signal.signal(signal.SIGALRM, self._ring)
            self._armed = True
            signal.setitimer(signal.ITIMER_REAL, max(self.limit, 1e-6))
        return self

    def check(self) -> None:
        """Raise ``TimeLimitError`` if the limit has passed."""
        if self.limit is not None and (self._rang or time.perf_counter() - self.start > self.limit):
            raise self._expired()

    @contextmanager
    def guarded(self) -> Iterator[None]:
        """One step: checked at its start, interrupted by the alarm inside."""
        self.check()
        self._guarded = True
        try:
            yield
        finally:
            self._guarded = False

    def cancel(self) -> None:
        """Disarm the alarm (before an error is reported, so that nothing interrupts the report)."""
        self._guarded = False
        if self._armed:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, self._previous)  # type: ignore[arg-type]
            self._armed = False

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.cancel()
