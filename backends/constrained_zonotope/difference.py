"""The per-step machinery of Algorithm 1 (what depends only on Lambda_{k+1} is built once):
the Vinod difference ``VinodDifference`` of eq. (13) (docs/operators.md#cz-difference), the
step's context ``_StepContext`` and the hull LPs ``_HullModels`` of the candidate sets, which
the fused ``candidate`` shares between the candidates of a step."""

from __future__ import annotations

from typing import Callable

import numpy as np

from setreps.backend import StepDifference
from setreps.lp.dense_simplex import STATUS_BASIC, STATUS_LOWER
from setreps.lp.model import DENSE_MAX_ROWS
from setreps.tolerances import DEAD_GENERATOR

from .hull_lp import ACTIVE_TOL, KIND_NONE, NEED_HIGHS, HullLP, certificate, hull_arrays, solve_objectives
from .models import HIGHS_SMALL
from .value import ConstrainedZonotope

#: The cache entry of a candidate set that holds ``_HullModels.factor_basis`` (the start of the
#: next step's first hull LP).
FACTOR_BASIS = "factor_basis"
#: Margin of the a-priori bounds of the hull LPs' values (``_HullModels.radii``): above the
#: feasibility tolerances of the compiled path (1e-9) and of HiGHS (FEASIBILITY_TOL, 1e-7), in
#: the rows |C y| <= r and in the bounds |y| <= ub.
SKIP_TOL = 1e-6


class _StepContext:
    """Everything ``difference(Lambda_{k+1})`` computes once: Gamma0, and (lazily) the hull LPs
    of the candidate sets, which differ between candidates only in bounds (held by the step's
    ``VinodDifference`` and used by the fused ``ConstrainedZonotopeBackend.candidate``).

    A candidate of eq. (13) is pre = c' + [M G D, G_u] [xi; v] with A D xi = b, then intersected
    with c' + [[-r, r]]. With xi' = D xi it is {c' + M G xi' + G_u v : A xi' = b, |xi'| <= d,
    |v| <= 1}: the constraint matrix is the same for every candidate, and only the column bounds
    d, the scale of the input generators and the box radii r change. One LP per hull coordinate
    (objective o of ``hull_lp.HullLP``) sees nothing but bound changes from one candidate to the next, so
    the compiled dual simplex re-solves from the previous optimal basis (and its B^{-1}) in a
    few pivots.
    """

    def __init__(self, base: ConstrainedZonotope, gamma0: np.ndarray) -> None:
        self.base = base
        self.abs_gamma0 = np.abs(gamma0)
        #: the largest size (``ConstrainedZonotopeBackend.size``) of a candidate set of this
        #: step so far: Algorithm 1's running maximum m when its candidates come in its order
        self.best_size = -np.inf
        self._hull: _HullModels | None = None
        self._key: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def hull_models(self, M: np.ndarray, Gz: np.ndarray) -> "tuple[_HullModels, np.ndarray] | None":
        """(the hull models, s_u) for pre-sets mapped by M with input generators
        Gz = G_u0 diag(s_u), where M and G_u0 are those of the first call (which builds the
        models); None if M differs or Gz is not such a scaling."""
        if self._key is None:
            self._key = (np.array(M), np.array(Gz), np.einsum("ij,ij->j", Gz, Gz))
            base = self.base
            self._hull = _HullModels(np.hstack([M @ base.G, Gz]), base.A, base.b, symmetric=base.is_centered)
            self._hull.seed(base._cache.get(FACTOR_BASIS))
            # Gz = Gz0: s = 1 (what ``_parallel_scale`` gives for equal arrays)
            return (self._hull, np.ones(Gz.shape[1])) if self._key[2].all() else None
        M0, Gz0, norms0 = self._key
        if not (M0.shape == M.shape and np.array_equal(M0, M) and Gz0.shape == Gz.shape):
            return None
        scale = _parallel_scale(Gz, Gz0, norms0)
        return None if scale is None or self._hull is None else (self._hull, scale)


class _HullModels:
    """max/min e_i^T (C y) s.t. A_eq y = b, -r <= C y <= r, -ub <= y <= ub (A_eq given by its
    first columns, the others zero): the n objectives
    when symmetric, else 2n, of one ``hull_lp.HullLP``, whose bounds the callers change (only
    ``ub`` and ``r``)."""

    def __init__(self, C: np.ndarray, A_eq: np.ndarray, b: np.ndarray, symmetric: bool) -> None:
        n, q = C.shape
        self.C, self.b = np.ascontiguousarray(C, dtype=float), np.ascontiguousarray(b, dtype=float)
        self.n, self.q, self.nc, self.p = n, q, A_eq.shape[0], A_eq.shape[1]
        self.nsign = 1 if symmetric else 2
        # objectives scaled to unit max-norm (HiGHS's tolerances are absolute; thin sets)
        self.rows_t, self.cost_scale, arrays = hull_arrays(
            self.C, np.ascontiguousarray(A_eq, dtype=float), self.b, self.nsign, HIGHS_SMALL)
        # more rows than the compiled path takes by default (DENSE_MAX_ROWS): HiGHS solves each
        # objective's first LP, the compiled path its warm re-solves (a few dense pivots from the
        # last basis, against a HiGHS setup of several milliseconds per solve)
        self.big = self.nc + n > DENSE_MAX_ROWS
        self.lp = HullLP(arrays, slice(self.nc, self.nc + n), big=self.big, where="constrained zonotope hull LP")
        self.symmetric = symmetric

    def seed(self, basis: "tuple[np.ndarray, np.ndarray] | None") -> None:
        """Start HiGHS's first LP (a ``big`` model's, which HiGHS solves cold otherwise) from
        ``basis`` = (statuses of the set's factors, of its constraint rows), what
        ``factor_basis`` made from the optimal basis that built the set: its factors and rows
        as there, the input columns at the bounds their costs prefer, the box rows basic. Not
        used unless it has one basic variable per row."""
        if basis is None or not self.lp.big:
            return
        cols, rows = basis
        if cols.size != self.p or rows.size != self.nc:
            return
        status = np.concatenate([cols, self.lp.slack[0, self.p:self.q], rows, np.full(self.n, STATUS_BASIC, np.int8)])
        if np.count_nonzero(status == STATUS_BASIC) == self.nc + self.n:
            self.lp.seed = status

    def factor_basis(self, alive: np.ndarray, active: np.ndarray) -> "tuple[np.ndarray, np.ndarray] | None":
        """The statuses, in objective 0's last optimal basis, of the variables that become the
        factors and constraint rows of the candidate set built from it (``intersect_coordinates``
        on the ``active`` coordinates of <c, [M G_alive, Gz], A_alive, b>): its ``alive``
        factors, the input columns, and for each active coordinate its box row's status (the new
        factor sigma = (C y)_i / r_i sits at the bound the row does); then the rows of A and the
        new equality rows (nonbasic). None before objective 0 has a basis."""
        lp = self.lp
        if not lp.dense or lp.kinds[0] == KIND_NONE:
            return None
        st = lp.statuses[0]
        p = alive.size
        q, nc = self.q, self.nc
        cols = np.concatenate([st[:p][alive], st[p:q], st[q + nc + active]])
        rows = np.concatenate([st[q:q + nc], np.full(active.size, STATUS_LOWER, np.int8)])
        return cols, rows

    def radii(self, ub: np.ndarray, r: np.ndarray, need_hull: bool = True,
              skip: tuple[np.ndarray, float] | None = None):
        """For S = {C y : A_eq y = b, |C y| <= r, |y| <= ub}: (lo, hi, reach), where lo, hi are
        the LP values of min/max of each coordinate (the hull, for ``size``) and reach_i is a
        certified upper bound of max |x_i| over S (LP duality with the exact arrays), computed
        only where the LP value stays below r_i (elsewhere reach_i = r_i). None if S is empty.

        Without ``need_hull``, a coordinate whose outer bound (|C| ub)_i (the constraints
        ignored) is at most r_i gets reach_i = that bound and no LP (lo_i = hi_i = nan).

        ``skip`` = (offsets, best) (with ``need_hull``): before each coordinate's LPs, the
        "hull_product" size prod(widths + offsets) of upper bounds of the widths hi - lo that
        the LPs would give (the widths found so far, and 2 min(r_i, (|C| ub)_i) plus SKIP_TOL
        for the others: an LP's value exceeds neither by more than its feasibility tolerance,
        which SKIP_TOL exceeds) is compared with ``best``; if below, the remaining LPs are
        skipped: their coordinates get lo_i = -hi_i = minus half that bound and reach_i = r_i
        (the face is kept: exact).

        The LPs run in one compiled call (``hull_lp.solve_objectives``), which returns to ask
        HiGHS for the LPs it does not answer (``HullLP.solve_by_highs``), then goes on."""
        n, lp = self.n, self.lp
        lo, hi, reach = np.full(n, np.nan), np.full(n, np.nan), r.astype(float).copy()
        lp.lb[:], lp.ub[:] = -ub, ub
        lp.rl[self.nc:], lp.ru[self.nc:] = -r, r
        cheap = np.abs(self.C) @ ub if not need_hull else reach
        offsets, best = (np.zeros(n), -np.inf) if skip is None else skip
        bound = widths = reach
        if skip is not None and need_hull:
            bound = np.minimum(r, np.abs(self.C) @ (ub + SKIP_TOL)) + SKIP_TOL
            widths = 2.0 * bound
        nobj = n * self.nsign
        vals, bnds, done = np.zeros(nobj), np.zeros(nobj), np.zeros(nobj, np.bool_)
        o, first = 0, -1
        while True:
            code, o, first = solve_objectives(
                lp.K, lp.rl, lp.ru, lp.lb, lp.ub, lp.costs, lp.kinds, lp.statuses, lp.inverses, lp.ages, lp.slack,
                lp.slack_inverse, lp.big, lp.dense, self.rows_t, self.b, self.C, self.cost_scale, self.nsign,
                r, need_hull, cheap, skip is not None, bound, offsets, best, vals, bnds, done, lo, hi, reach,
                widths, o, first)
            if code != NEED_HIGHS:
                return lo, hi, reach
            solved = lp.solve_by_highs(o, lp.start(o, first))
            if solved is None:
                return None
            i, sign = divmod(o, self.nsign)
            vals[o] = -solved[0] * self.cost_scale[i]
            bnds[o] = np.inf
            if vals[o] < r[i] * (1.0 - ACTIVE_TOL):
                g = self.C[i] if sign == 0 else -self.C[i]
                bnds[o] = certificate(self.rows_t, self.b, g, solved[1], self.cost_scale[i], ub, r)
            done[o] = True


class VinodDifference(StepDifference[ConstrainedZonotope]):
    """w_bar -> S minus [[-w_bar, w_bar]] (Yang et al. 2022 / Vinod et al.;
    docs/operators.md#cz-difference).

    With Gamma0 = [G; A]^+ [I_n; 0], Gamma = Gamma0 diag(w_bar) satisfies G Gamma = diag(w_bar) and
    A Gamma = 0, so <c, G D, A D, b> with D = diag(1 - |Gamma0| w_bar) is inside the exact
    difference: z + w = c + G (D xi + Gamma eta), and every entry of D xi + Gamma eta is at most
    d_i + (|Gamma0| w_bar)_i = 1 in modulus. Same generators and constraints as S (factors with
    d_i <= DEAD_GENERATOR are fixed at 0). Gamma0 is computed once per step; a candidate costs a
    column scaling. The result is None when some d_i <= 0, or if [G; A] is rank deficient
    (``gamma0`` None). ``empty`` is the batched test Algorithm 1 uses to skip candidates; ``ctx``
    (None if rank deficient) holds the step's shared LP models (``_StepContext``)."""

    def __init__(self, minuend: ConstrainedZonotope, gamma0: np.ndarray | None) -> None:
        self.minuend = minuend
        self.ctx = None if gamma0 is None else _StepContext(minuend, gamma0)

    def empty(self, w_bars: np.ndarray) -> np.ndarray:
        """(K, n) -> (K,): True where ``self(w_bar)`` is None."""
        w_bars = np.atleast_2d(np.asarray(w_bars, float))
        if self.ctx is None:
            return np.ones(len(w_bars), bool)
        return (1.0 - w_bars @ self.ctx.abs_gamma0.T).min(axis=1) <= 0.0

    def scaled(self, w_bar: np.ndarray) -> tuple[ConstrainedZonotope, np.ndarray] | None:
        """(the difference, D): the set <c, G D, A D, b> (dead factors dropped) and the column
        scaling d of all of S's factors, 0 where dropped; None where the call returns None."""
        if self.ctx is None:
            return None
        s = self.minuend
        d = 1.0 - self.ctx.abs_gamma0 @ np.asarray(w_bar, float)
        if d.min() <= 0.0:
            return None
        alive = d > DEAD_GENERATOR
        if alive.all():
            return ConstrainedZonotope._trusted(s.c, s.G * d, s.A * d, s.b), d
        out = _drop_zero_rows(ConstrainedZonotope._trusted(s.c, s.G[:, alive] * d[alive],
                                                           s.A[:, alive] * d[alive], s.b))
        return None if out is None else (out, np.where(alive, d, 0.0))

    def __call__(self, w_bar: np.ndarray, *, final: bool = False) -> ConstrainedZonotope | None:
        scaled = self.scaled(w_bar)
        return None if scaled is None else scaled[0]


def _own_hull(s: ConstrainedZonotope) -> Callable[[np.ndarray, bool], tuple | None]:
    """``_intersect``'s hull function by a model built for s alone (``_HullModels.radii`` with
    s's factors in the unit box)."""
    def hull(r: np.ndarray, need_hull: bool) -> tuple | None:
        models = _HullModels(s.G, s.A, s.b, symmetric=s.is_centered)
        return models.radii(np.ones(s.num_generators), r, need_hull)

    return hull


def _parallel_scale(Gz: np.ndarray, Gz0: np.ndarray, norms: np.ndarray) -> np.ndarray | None:
    """s with Gz = Gz0 diag(s) exactly up to rounding (the input generators A^{-1} B diag(r_u)
    of two candidates differ only in r_u), else None; ``norms`` are Gz0's squared column
    norms."""
    if Gz.shape != Gz0.shape or not norms.all():
        return None
    s = np.einsum("ij,ij->j", Gz, Gz0) / norms
    P = Gz0 * s
    if (s < 0).any() or not (np.abs(Gz - P) <= 1e-13 * np.abs(P)).all():
        return None
    return s


def _drop_zero_rows(s: ConstrainedZonotope) -> ConstrainedZonotope | None:
    """Remove the constraint rows that became all zero; None if such a row has b_i != 0."""
    zero = ~s.A.any(axis=1)
    if not zero.any():
        return s
    if s.b[zero].any():
        return None
    keep = ~zero
    return ConstrainedZonotope._trusted(s.c, s.G, s.A[keep], s.b[keep])
