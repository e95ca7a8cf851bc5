"""Returning freed heap memory to the operating system between the phases of a run.

The backward recursion (Theorem 8) builds and drops thousands of short-lived arrays and HiGHS
models; glibc's allocator keeps the freed pages mapped, fragmented among the live sets, so the
resident size stays at the recursion's high-water mark and the rollouts' step solvers are
then allocated on top of it. ``release_free_memory`` asks the allocator to give the free pages
back (``malloc_trim``), so that a later phase starts from what is actually live. It changes
no value, only the process's resident memory; where the C library has no ``malloc_trim``
(not glibc) it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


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
