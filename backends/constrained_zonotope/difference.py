"""The per-step machinery of Algorithm 1 (what depends only on Lambda_{k+1} is built once):
the Vinod difference ``VinodDifference`` of eq. (13) (docs/operators.md#cz-difference), the
step's context ``_StepContext`` and the hull LPs ``_HullModels`` of the candidate sets, which
the fused ``candidate`` shares between the candidates of a step."""

from __future__ import annotations

from typing import Callable

import numpy as np

from setreps.backend import StepDifference
from setreps.errors import SolverError
from setreps.lp.highs import LPResult
from setreps.lp.model import DENSE_MAX_ROWS, HighsModel
from setreps.tolerances import DEAD_GENERATOR

from .models import HULL_SLACK, new_model, solve_model
from .value import ConstrainedZonotope

#: A box face counts as reached (and is intersected with) when the hull radius of the
#: intersected set is within this relative distance of it. A face that the set stays away from
#: by more is redundant (the centre lies in the set, so by convexity the set would reach the
#: face if it crossed it), and dropping it is exact.
ACTIVE_TOL = 1e-7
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
    d, the scale of the input generators and the box radii r change. One persistent HiGHS model
    per hull coordinate sees nothing but bound changes from one candidate to the next, so the
    dual simplex re-solves from the previous optimal basis in a few iterations.
    """

    def __init__(self, base: ConstrainedZonotope, gamma0: np.ndarray) -> None:
        self.base = base
        self.abs_gamma0 = np.abs(gamma0)
        #: the largest size (``ConstrainedZonotopeBackend.size``) of a candidate set of this
        #: step so far: Algorithm 1's running maximum m when its candidates come in its order
        self.best_size = -np.inf
        self._hull: _HullModels | None = None
        self._key: tuple[np.ndarray, np.ndarray] | None = None

    def hull_models(self, M: np.ndarray, Gz: np.ndarray) -> "tuple[_HullModels, np.ndarray] | None":
        """(the hull models, s_u) for pre-sets mapped by M with input generators
        Gz = G_u0 diag(s_u), where M and G_u0 are those of the first call (which builds the
        models); None if M differs or Gz is not such a scaling."""
        if self._key is None:
            self._key = (np.array(M), np.array(Gz))
            base = self.base
            coeffs = np.hstack([M @ base.G, Gz])
            A_eq = np.hstack([base.A, np.zeros((base.num_constraints, Gz.shape[1]))])
            self._hull = _HullModels(coeffs, A_eq, base.b, symmetric=base.is_centered)
        M0, Gz0 = self._key
        if not (M0.shape == M.shape and np.array_equal(M0, M) and Gz0.shape == Gz.shape):
            return None
        scale = _parallel_scale(Gz, Gz0)
        return None if scale is None or self._hull is None else (self._hull, scale)


class _HullModels:
    """max/min e_i^T (C y) s.t. A_eq y = b, -r <= C y <= r, -ub <= y <= ub, one HiGHS model per
    objective (n when symmetric, else 2n); the callers change only ``ub`` and ``r``."""

    def __init__(self, C: np.ndarray, A_eq: np.ndarray, b: np.ndarray, symmetric: bool) -> None:
        n, q = C.shape
        self.C, self.A_eq, self.b = C, A_eq, b
        self.n, self.q, self.nc = n, q, A_eq.shape[0]
        self.rows_exact = np.vstack([A_eq, C])
        rl = np.r_[b, np.full(n, -np.inf)]
        ru = np.r_[b, np.full(n, np.inf)]
        self.signs = (1.0,) if symmetric else (1.0, -1.0)
        # objectives scaled to unit max-norm (HiGHS's tolerances are absolute; thin sets)
        norms = np.abs(C).max(axis=1) if q else np.zeros(n)
        self.cost_scale = np.where(norms > 0, norms, 1.0)
        costs = [[-s * C[i] / self.cost_scale[i] for s in self.signs] for i in range(n)]
        self.models: list[list[HighsModel]] = []
        if n:
            first = new_model(costs[0][0], self.rows_exact, rl, ru, -np.ones(q), np.ones(q),
                              where="constrained zonotope hull LP")
            self.models = [[first if (i, j) == (0, 0) else first.with_cost(cost) for j, cost in enumerate(row)]
                           for i, row in enumerate(costs)]
        # more rows than the compiled path takes by default (DENSE_MAX_ROWS): HiGHS solves each
        # model's first LP, the compiled path its warm re-solves (a few dense pivots from the
        # last basis, against a HiGHS setup of several milliseconds per solve)
        self.big = self.nc + n > DENSE_MAX_ROWS
        if self.big:
            for row in self.models:
                for model in row:
                    model.compile_warm_starts()
        self.symmetric = symmetric
        self._rows = self.nc + np.arange(n)
        self._cols = np.arange(q)
        self._starts: dict[HighsModel, object] = {}  # each model's last optimal basis

    def radii(self, ub: np.ndarray, r: np.ndarray, need_hull: bool = True,
              hopeless: Callable[[np.ndarray], bool] | None = None):
        """For S = {C y : A_eq y = b, |C y| <= r, |y| <= ub}: (lo, hi, reach), where lo, hi are
        the LP values of min/max of each coordinate (the hull, for ``size``) and reach_i is a
        certified upper bound of max |x_i| over S (LP duality with the exact arrays), computed
        only where the LP value stays below r_i (elsewhere reach_i = r_i). None if S is empty.

        Without ``need_hull``, a coordinate whose outer bound (|C| ub)_i (the constraints
        ignored) is at most r_i gets reach_i = that bound and no LP (lo_i = hi_i = nan).

        ``hopeless(widths)`` (with ``need_hull``) is asked before each coordinate's LPs with
        upper bounds of the widths hi - lo that the LPs would give: the widths found so far,
        and 2 min(r_i, (|C| ub)_i) plus SKIP_TOL for the others (an LP's value exceeds neither
        by more than its feasibility tolerance, which SKIP_TOL exceeds). If it returns True the
        remaining LPs are skipped: their coordinates get lo_i = -hi_i = minus half that bound
        and reach_i = r_i (the face is kept: exact)."""
        lo, hi, reach = np.full(self.n, np.nan), np.full(self.n, np.nan), r.astype(float).copy()
        cheap = np.abs(self.C) @ ub
        if hopeless is not None and need_hull:
            bound = np.minimum(r, np.abs(self.C) @ (ub + SKIP_TOL)) + SKIP_TOL
            widths = 2.0 * bound
        first: HighsModel | None = None
        for i, models in enumerate(self.models):
            if hopeless is not None and need_hull and hopeless(widths):
                hi[i:], lo[i:] = bound[i:], -bound[i:]
                return lo, hi, reach
            if not need_hull and cheap[i] <= r[i]:
                reach[i] = cheap[i]
                continue
            vals, bounds = [], []
            for sign, model in zip(self.signs, models):
                model.set_col_bounds(self._cols, -ub, ub)
                model.set_row_bounds(self._rows, -r, r)
                # from the model's own last basis (only bounds changed: still dual feasible);
                # on its first solve, from its dual feasible slack basis (the compiled path)
                # unless the model is big (the cold solve takes more pivots than the compiled
                # path allows), else from the first model's of this call (same rows and bounds,
                # another objective: primal feasible, for HiGHS) instead of a cold start
                start = self._starts.get(model)
                compiled = start is not None or not self.big
                if start is None and not self.big:
                    start = model.slack_basis()
                if start is None and first is not None:
                    start = self._starts[first]
                res = solve_model(model, start, want_basis=True, compiled=compiled)
                if res.status == "infeasible":
                    return None
                if not res.optimal:
                    raise SolverError(f"constrained zonotope hull LP: {res.status}", status=res.status)
                self._starts[model] = res.basis
                first = model if first is None else first
                assert res.objective is not None  # an optimal LP has an objective value
                val = -res.objective * self.cost_scale[i]
                vals.append(val)
                if val < r[i] * (1.0 - ACTIVE_TOL):
                    bounds.append(self._certificate(model, res, sign * self.C[i], ub, r, self.cost_scale[i]))
                else:
                    bounds.append(np.inf)
            hi[i] = vals[0]
            lo[i] = -vals[0] if self.symmetric else -vals[1]
            reach[i] = min(r[i], max(bounds))
            if hopeless is not None and need_hull:
                widths[i] = max(hi[i], 0.0) - min(lo[i], 0.0)
        return lo, hi, reach

    def _certificate(self, model: HighsModel, res: LPResult, g: np.ndarray, ub: np.ndarray,
                     r: np.ndarray, scale: float) -> float:
        """max g^T y over S <= sum_j ub_j |g_j - (R^T y)_j| + y_eq^T b + sum_i |y_box,i| r_i for
        any multipliers y of the rows R = [A_eq; C] (the solver's row duals, sign-flipped and
        scaled back by the objective's scale)."""
        y = -model.row_dual(res) * scale
        z = g - self.rows_exact.T @ y
        bound = float(ub @ np.abs(z) + y[:self.nc] @ self.b + np.abs(y[self.nc:]) @ r)
        return bound + HULL_SLACK * (abs(bound) + float(np.abs(g) @ ub))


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


def _parallel_scale(Gz: np.ndarray, Gz0: np.ndarray) -> np.ndarray | None:
    """s with Gz = Gz0 diag(s) exactly up to rounding (the input generators A^{-1} B diag(r_u)
    of two candidates differ only in r_u), else None."""
    if Gz.shape != Gz0.shape:
        return None
    norms = np.einsum("ij,ij->j", Gz0, Gz0)
    if np.any(norms == 0):
        return None
    s = np.einsum("ij,ij->j", Gz, Gz0) / norms
    P = Gz0 * s
    if np.any(s < 0) or not bool((np.abs(Gz - P) <= 1e-13 * np.abs(P)).all()):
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
