"""The compiled part of ``setreps.next_state_lp``: the dynamics rows of a controller LP of
eq. (15), the recall of the nearest stored basis, and one whole solve in one compiled call.

The arguments are grouped as tuples (one compiled signature for every caller):

- ``lp`` = (c, A, rl, ru, lb, ub): the controller LP as ``HighsModel.dense_lp`` gives it;
- ``rows`` = (M, y, center, scale): the next state x+ = y + M u and the target's
  coordinates x = center + diag(scale) z (``setreps.controller_rows.TargetFrame``);
- ``memory`` = (keys, statuses, inverses, ages, blocks, slack): the stored optimal bases
  (``NextStateLP``): per row i the scaled state ``keys[i]``, the basis ``statuses[i]``, its
  B^{-1} ``inverses[i]`` (``ages[i]`` product-form updates old; < 0: none) and the block
  A[:n, :m] (A[:n, :m+1] in perspective form) it belongs to ``blocks[i]``; ``slack`` is the
  slack basis (empty: none). The
  first ``count`` rows are in use, and ``slot`` is the row the next one goes to.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .lp.dense_simplex import BAD_BASIS, NO_START, NOT_DUAL_FEASIBLE, OPTIMAL, SINGULAR, dual_simplex_kernel


@njit(cache=True)
def nearest_row(keys: np.ndarray, count: int, key: np.ndarray) -> int:
    """The index of the row among the first ``count`` rows of ``keys`` nearest to ``key`` in
    the max norm (the recall of the stored bases: ``setreps.next_state_lp.BasisMemory``,
    ``solve_next_state``)."""
    best, best_dist = 0, np.inf
    for i in range(count):
        dist = 0.0
        for j in range(key.size):
            dist = max(dist, abs(keys[i, j] - key[j]))
        if dist < best_dist:
            best, best_dist = i, dist
    return best


@njit(cache=True)
def write_next_state(lp, rows, perspective=False) -> np.ndarray:
    """Write x+ = y + M u into the first n rows of the controller LP ``lp``, in the target's
    coordinates: A[:n, :m] = -diag(scale)^{-1} M, and return the scaled state
    key = diag(scale)^{-1} (y - center). Both row bounds are the key; in ``perspective`` form
    (the "interior" objective, ``setreps.tracking_lp``: variables v = sigma u and sigma = 1/s
    first) the key is the column A[:n, m] = -key instead and both row bounds are 0."""
    _, A, rl, ru, _, _ = lp
    M, y, center, scale = rows
    n, m = M.shape
    key = np.empty(n)
    for i in range(n):
        key[i] = (y[i] - center[i]) / scale[i]
        rl[i] = 0.0 if perspective else key[i]
        ru[i] = rl[i]
        for j in range(m):
            A[i, j] = -M[i, j] / scale[i]
        if perspective:
            A[i, m] = -key[i]
    return key


@njit(cache=True)
def solve_next_state(lp, volatile, rows, memory, count, slot, max_iter, tol, perspective=False):
    """(code, v, objective, start, key): one controller LP of eq. (15) in one compiled call
    (``setreps.next_state_lp``). The next state is written into the first n rows
    (``write_next_state``; a model in perspective form has a written block of one column more;
    either way the call gives the scaled state ``key``); the LP is
    solved by ``dual_simplex_kernel`` from the stored basis whose key is nearest (index
    ``start``; -1: the slack basis, when nothing is stored) with its stored inverse; an optimal
    basis is stored in row ``slot`` (key, status, B^{-1}, its age, and the block it belongs
    to). Of the ``volatile`` columns of the model, those of the block whose entries equal the
    stored block's are not replaced in the stored inverse (only this call writes them); the
    others are. A stored basis that is no start for this state (not dual feasible, singular)
    is replaced by the slack basis, and ``start`` is then -1. NO_START if nothing is stored
    and there is no slack basis."""
    keys, statuses, inverses, ages, blocks, slack = memory
    A = lp[1]
    n, width = rows[0].shape
    key = write_next_state(lp, rows, perspective)
    if perspective:
        width += 1
    nr = A.shape[0]
    changed = volatile
    if count > 0:
        start = nearest_row(keys, count, key)
        status = statuses[start]
        inverse = inverses[start] if ages[start] >= 0 else np.zeros((0, 0))
        age = max(ages[start], 0)
        changed = np.empty(volatile.size, np.int64)
        size = 0
        for j in volatile:
            same = j < width  # a column of the block: compare it with the stored one
            if same:
                for i in range(n):
                    if A[i, j] != blocks[start, i, j]:
                        same = False
                        break
            if not same:
                changed[size] = j
                size += 1
        changed = changed[:size].copy()  # a C-contiguous array, as ``volatile`` (one signature)
    elif slack.size > 0:
        start, status, inverse, age = -1, slack, -np.eye(nr), 0
    else:
        return NO_START, np.zeros(A.shape[1]), np.nan, -1, key
    code, v, st, _, _, Binv, age = dual_simplex_kernel(lp, (status, inverse, age, changed), max_iter, tol)
    if start >= 0 and slack.size > 0 and (code == NOT_DUAL_FEASIBLE or code == SINGULAR or code == BAD_BASIS):
        # the stored basis is no start for this state: the slack basis is (dual feasible by construction)
        start = -1
        code, v, st, _, _, Binv, age = dual_simplex_kernel(lp, (slack, -np.eye(nr), 0, volatile), max_iter, tol)
    if code != OPTIMAL:
        return code, v, np.nan, start, key
    keys[slot] = key
    statuses[slot] = st
    inverses[slot] = Binv
    ages[slot] = age
    blocks[slot] = A[:n, :width]
    return code, v, lp[0] @ v, start, key


@njit(cache=True)
def solve_next_states(lp, volatile, batch, frame, memory, count, slot, max_iter, tol, out, perspective=False):
    """(done, count, slot): ``solve_next_state`` for the states of one step in turn, in one
    compiled call (the rollouts in lockstep, ``TrackingController.solve_batch``). ``batch`` =
    (Ms, ys): state i's next state ys[i] + Ms[i] u; ``frame`` = (center, scale); ``out`` =
    (V, objectives) receives each optimal point and objective. It stops at the first state
    whose LP the compiled path does not answer (``done`` is its index; nothing of it is
    stored), so that the caller can hand that one state to HiGHS and go on from the next: the
    stored bases, and so every answer, are those of solving the states one at a time.
    ``count`` and ``slot`` are the memory's after the ``done`` states; ``perspective`` as in
    ``solve_next_state``."""
    Ms, ys = batch
    center, scale = frame
    V, objectives = out
    capacity = memory[3].size
    for i in range(Ms.shape[0]):
        code, v, objective, _, _ = solve_next_state(lp, volatile, (Ms[i], ys[i], center, scale), memory,
                                                    count, slot, max_iter, tol, perspective)
        if code != OPTIMAL:
            return i, count, slot
        V[i] = v
        objectives[i] = objective
        count = min(count + 1, capacity)
        slot = (slot + 1) % capacity
    return Ms.shape[0], count, slot
