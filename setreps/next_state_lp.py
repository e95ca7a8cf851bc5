"""The dynamics rows of the controller LPs of eq. (15), and their warm start from the nearest state.

Both controller LPs (``setreps.tracking_lp`` for a polyhedral target, ``CZStepSolver`` of
``setreps_backends.constrained_zonotope`` for a CZ) put the next state x+ = y + M u (y = f0(x),
M = f1(x) in the affine-in-control relaxation; y = A_k x + c_k, M = B_k in eq. (15) itself) into
their first n rows, in the target's coordinates x+ = c + diag(d) (...)
(``setreps.controller_rows.TargetFrame``):

    (target rows) - diag(d)^{-1} M u = diag(d)^{-1} (y - c),      u the first m columns.

From one state to the next only these n*m coefficients and n right-hand sides change.
``NextStateLP`` writes them and solves the LP from the optimal basis of the nearest state
solved before (max norm on the scaled state): rollouts in lockstep bring step k's LP many
states in turn, and the nearest one's basis is often optimal or a few pivots away. For a model
of the compiled path (``HighsModel.dense``) write, recall, dual simplex (with the stored
B^{-1}) and store are one compiled call (``next_state_kernels.solve_next_state``), and the
stored bases live in arrays; where it does not answer, and for larger models, HiGHS solves
from the recalled basis (``HighsModel.solve_warm``, with the retries of
``setreps.lp.highs.RETRIES``). Any basis is a valid start: only the speed depends on it.
"""

from __future__ import annotations

import numpy as np

from .controller_rows import TargetFrame
from .lp.dense_simplex import CODES, OPTIMAL
from .lp.highs import LPResult
from .lp.model import DENSE_MAX_ITER, MODEL_TOL, HighsModel
from .next_state_kernels import nearest_row, solve_next_state, solve_next_states, write_next_state

#: Optimal bases kept per LP (the most recent ones) ...
BASIS_MEMORY = 256
#: ... and at most this many bytes of them (with their inverses, on the compiled path).
MEMORY_BYTES = 4 << 20


def _plain(a: np.ndarray) -> np.ndarray:
    """``a`` as a writable C-contiguous float array (one compiled signature for every caller)."""
    a = np.asarray(a, float)
    flags = a.flags
    return a if flags.writeable and flags.c_contiguous else a.copy()


class BasisMemory:
    """HiGHS's optimal bases (``LPResult.basis``) of a model too large for the compiled path,
    keyed by the scaled state: ``recall`` gives the basis of the nearest key (max norm)."""

    def __init__(self, capacity: int = BASIS_MEMORY) -> None:
        self.capacity = int(capacity)
        self._keys: np.ndarray | None = None
        self._bases: list = []
        self._next = 0

    def recall(self, key: np.ndarray):
        """The stored basis whose key is nearest to ``key`` (None if none is stored)."""
        if not self._bases:
            return None
        assert self._keys is not None  # allocated by the first store
        return self._bases[nearest_row(self._keys, len(self._bases), key)]

    def store(self, key: np.ndarray, basis) -> None:
        """Keep ``basis`` under ``key``, replacing the oldest when full."""
        if self._keys is None:
            self._keys = np.empty((self.capacity, key.size))
        if len(self._bases) < self.capacity:
            i = len(self._bases)
            self._bases.append(basis)
        else:
            i, self._next = self._next, (self._next + 1) % self.capacity
            self._bases[i] = basis
        self._keys[i] = key


class NextStateLP:
    """The controller LP ``model`` (see module docstring) with n dynamics rows, m input
    columns, written in the target's coordinates ``frame``, and the optimal bases of the
    states solved so far (at most BASIS_MEMORY, and MEMORY_BYTES of inverses; the oldest is
    replaced). With ``perspective`` the model is in perspective form (``setreps.tracking_lp``:
    the rows z' - M v - key sigma = 0, the m+1 columns (v, sigma) first) and is solved on the
    compiled path only (``solve_compiled``, ``solve_run``)."""

    def __init__(self, model: HighsModel, n: int, m: int, frame: TargetFrame, perspective: bool = False) -> None:
        self.model, self.n, self.m = model, int(n), int(m)
        self.frame = frame
        self.perspective = bool(perspective)
        self.width = self.m + self.perspective  # the columns the dynamics rows write
        #: whether HiGHS has solved the model since the last ``forget`` (here or, through the
        #: same model, the caller: ``LinearStepSolver``'s gauge queries)
        self.highs_used = False
        rows, total = model.A.shape[0], model.ncols + model.A.shape[0]
        if model.dense:
            capacity = max(1, min(BASIS_MEMORY, MEMORY_BYTES // (8 * rows * rows + total)))
            self._keys = np.empty((capacity, self.n))  # untouched pages cost no memory
            self._status = np.empty((capacity, total), np.int8)
            self._inverse = np.empty((capacity, rows, rows))
            self._age = np.empty(capacity, np.int64)  # -1: a status from HiGHS, no inverse
            self._block = np.empty((capacity, self.n, self.width))  # A[:n, :width] of each stored basis
            slack = model.slack_basis()
            self._slack = np.zeros(0, np.int8) if slack is None else slack.status
            self._count = self._slot = 0
            # the ``memory`` of the compiled kernel (``setreps.next_state_kernels``)
            self._memory = (self._keys, self._status, self._inverse, self._age, self._block, self._slack)
        else:
            self._bases = BasisMemory()

    @property
    def capacity(self) -> int:
        return self._age.size if self.model.dense else self._bases.capacity

    def _rows(self, y: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, ...]:
        """The ``rows`` argument of the compiled kernels (``setreps.next_state_kernels``)."""
        return _plain(M), _plain(y), self.frame.c, self.frame.d

    def load(self, y: np.ndarray, M: np.ndarray) -> np.ndarray:
        """Write the dynamics rows for (y, M) (HiGHS gets them at its next use); the scaled state."""
        key = write_next_state(self.model.dense_lp(), self._rows(y, M), self.perspective)
        self.model.written(self.n, self.width, None)
        return key

    def _highs(self, start: object) -> LPResult:
        """The model by HiGHS from the basis ``start`` (the compiled path did not answer)."""
        self.highs_used = True
        return self.model.solve_warm(start, want_basis=True, compiled=False)

    def solve(self, y: np.ndarray, M: np.ndarray) -> LPResult:
        """The LP for next state y + M u, from the basis of the nearest state solved before;
        its optimal basis is kept. Compiled answers are certified on the model's rows and
        bounds (``LPResult.certified``); HiGHS's are not. A model in perspective form is not
        handed to HiGHS: if the compiled path does not answer, the status is "not solved"."""
        model = self.model
        if not model.dense:
            rhs = self.load(y, M)
            res = self._highs(self._bases.recall(rhs))
            if res.optimal:
                self._bases.store(rhs, res.basis)
            return res
        lp = model.dense_lp()
        code, v, objective, start, key = solve_next_state(lp, model.volatile, self._rows(y, M), self._memory,
                                                          self._count, self._slot, DENSE_MAX_ITER, MODEL_TOL,
                                                          self.perspective)
        model.dense_counts[CODES[code]] += 1
        if code == OPTIMAL:
            model.written(self.n, self.width, self._status[self._slot])
            self._advance()
            return LPResult("optimal", v, objective, certified=True)
        model.written(self.n, self.width, None)
        if self.perspective:  # the compiled path only: the caller solves the LP's other form
            return LPResult("not solved")
        if start >= 0:
            first = self._status[start]
        else:  # the slack basis, or none (then HiGHS starts cold)
            first = self._slack if self._slack.size else None
            if first is None:
                model.h.clearSolver()
        res = self._highs(first)
        if res.optimal:
            self._keys[self._slot], self._status[self._slot], self._age[self._slot] = key, res.basis, -1
            self._block[self._slot] = lp[1][:self.n, :self.width]
            self._advance()
        return res

    def solve_run(self, ys: np.ndarray, Ms: np.ndarray, V: np.ndarray, objectives: np.ndarray) -> int:
        """The LPs of the states with next states ys[i] + Ms[i] u, in turn, as ``solve`` would
        solve them, in one compiled call (``next_state_kernels.solve_next_states``): V[i] and
        objectives[i] receive each certified optimal point and its objective. Returns how many
        were answered before the first the compiled path does not answer (that one is for
        ``solve``, which hands it to HiGHS); 0 for a model off the compiled path."""
        model = self.model
        if not model.dense or not len(ys):
            return 0
        model.written(self.n, self.width, None)  # the block's columns are volatile from the first state on
        done, self._count, slot = solve_next_states(
            model.dense_lp(), model.volatile, (_plain(Ms), _plain(ys)), (self.frame.c, self.frame.d),
            self._memory, self._count, self._slot, DENSE_MAX_ITER, MODEL_TOL, (V, objectives), self.perspective)
        if done:
            model.dense_counts[CODES[OPTIMAL]] += done
            model.written(self.n, self.width, self._status[(slot - 1) % self._age.size])
        self._slot = slot
        return done

    def forget(self) -> None:
        """Drop every stored basis (and, off the compiled path, HiGHS's own, which starts the
        first solve when none is stored): a group of states solved after ``forget`` gets the
        answers it would get on its own, whatever was solved before. (On the compiled path
        HiGHS always starts from a given basis: a stored one or the slack basis.)"""
        if self.model.dense:
            self._count = self._slot = 0
        else:
            self._bases = BasisMemory(self._bases.capacity)
            if self.highs_used:
                self.model.h.clearSolver()
        self.highs_used = False

    def _advance(self) -> None:
        self._count = min(self._count + 1, self._age.size)
        self._slot = (self._slot + 1) % self._age.size
