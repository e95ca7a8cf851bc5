"""C library calls that can run for many minutes, in a child process a time limit can stop.

``setreps.deadline`` raises ``TimeLimitError`` from a SIGALRM handler, and Python runs signal
handlers only between bytecodes of the main thread: a single call into C cannot be
interrupted (qhull's convex hull of the thousands of points of a capped 12-state H-polytope
runs for more than 20 minutes). ``in_child(fn, *args)`` runs such a call in a
forked child and waits for its answer in short polls, so that the alarm's ``TimeLimitError``
(or any other exception) reaches the parent, which then kills the child. The child runs the
same function on the same input, so the answer is the one a direct call gives.

Where a child cannot be forked (no ``os.fork``, or a daemonic multiprocessing worker, which may
not have children) the call is made directly.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from multiprocessing.connection import Connection
from typing import Any, Callable, TypeVar

from .errors import ComputationError

T = TypeVar("T")

#: Seconds between two checks of the child (each wait returns to Python: an alarm gets through).
POLL = 0.1


def _serve(conn: Connection, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    """The child: send (True, fn(*args)), or (False, the exception's type name and message)."""
    try:
        out: tuple[bool, Any] = (True, fn(*args))
    except Exception as exc:  # noqa: BLE001 (every failure goes back to the parent, as text)
        out = (False, f"{type(exc).__name__}: {exc}")
    conn.send(out)
    conn.close()


def can_fork() -> bool:
    """Whether ``in_child`` runs its call in a child (else directly)."""
    return hasattr(os, "fork") and not mp.current_process().daemon


def in_child(fn: Callable[..., T], *args: Any, error: type[ComputationError] = ComputationError) -> T:
    """``fn(*args)`` computed in a forked child (see the module docstring); the answer must
    pickle. An exception in the child comes back as ``error`` (a ``ComputationError`` class)
    naming it; a child that dies without an answer (e.g. killed for memory) raises ``error``
    too. What the parent raises while it waits (the alarm's ``TimeLimitError``) passes as it is."""
    if not can_fork():
        return fn(*args)
    ctx = mp.get_context("fork")
    receive, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_serve, args=(send, fn, args))
    child.start()
    send.close()
    try:
        while not receive.poll(POLL):
            if not child.is_alive() and not receive.poll(0):
                raise error(f"{fn.__name__} in a child process: it ended with code "
                            f"{child.exitcode} and no answer")
        ok, value = receive.recv()
    finally:
        if child.is_alive():
            child.kill()
        child.join()
        receive.close()
    if not ok:
        raise error(f"{fn.__name__} in a child process: {value}")
    return value
