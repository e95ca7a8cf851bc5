"""Returning freed heap memory to the operating system between the phases of a run, and
keeping Python's cyclic garbage collector off the objects that outlive a recursion.

The backward recursion (Theorem 8) builds and drops thousands of short-lived arrays and HiGHS
models; glibc's allocator keeps the freed pages mapped, fragmented among the live sets, so the
resident size stays at the recursion's high-water mark and the rollouts' step solvers are
then allocated on top of it. ``release_free_memory`` asks the allocator to give the free pages
back (``malloc_trim``), so that a later phase starts from what is actually live. It changes
no value, only the process's resident memory; where the C library has no ``malloc_trim``
(not glibc) it does nothing.

A full collection of the cyclic garbage collector traverses every tracked object, and before
a recursion starts there are some 190 000 of them (the study's sympy expressions, the compiled
kernels' dispatchers, the modules): one such collection took 0.19 s of a 2 s Dubins CZ run.
``long_lived_frozen`` moves them to the collector's permanent generation for the recursion
(``gc.freeze``), so that its collections traverse only what the recursion allocates.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import gc
from collections.abc import Iterator


@functools.cache
def _malloc_trim():
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):
        return None


def release_free_memory() -> bool:
    """Give the allocator's free heap pages back to the OS; True if it could be asked."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


@contextlib.contextmanager
def long_lived_frozen() -> Iterator[None]:
    """Within the block, the objects tracked before it are not traversed by the cyclic garbage
    collector (``gc.freeze``; ``gc.unfreeze`` after): it changes no value, only when the
    collector's time is spent (cyclic garbage among them waits until the block ends)."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
