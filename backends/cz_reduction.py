"""Complexity reduction of constrained zonotopes: exact redundancy removal and INNER reductions.

No maintained library ships an inner CZ reduction (CORA's lifted-zonotope reduction and Scott
et al.'s constraint elimination are outer and would void Theorem 8). All inner methods here rest
on one rule (docs/operators.md#cz-reduction): if xi = T xi' + s maps B_{p'} into B_p, i.e.
every row of |[T, s]| sums to at most 1, then

    <c + G s, G T, A T, b - A s>  is a subset of  <c, G, A, b>.

- ``merge_generators``: an inner zonotope reduction of ``setreps_backends.zonotope.REDUCTIONS`` applied to
  the columns of the lifted matrix [G; A] jointly (T has one +-1 per row, s = 0). Removes
  generators, keeps the constraints.
- ``eliminate_private`` (the one the recursion uses): rows with a private slack factor (every
  box face added by the intersection has one) are dropped least active first; exactly when the
  slack's bound is implied (certified by LP duality), else after shrinking the other factors'
  bounds just enough, keeping a certified inscribed box.
- ``eliminate_constraints`` (any CZ): solve a set of rows A_R xi = b_R for pivot factors P,
  xi_P = p_P - K xi_F (K = A_RP^{-1} A_RF), and keep the eliminated factors' bounds by shrinking
  the free ones, xi_F = diag(delta) z with |p_P| + |K| delta <= 1 (an LP maximizing a weighted
  sum of delta). Removes |R| constraints and |R| generators. Scott et al.'s elimination (2016,
  §4.2) is the same substitution without the shrink, which drops |xi_P| <= 1 and is outer.

``remove_redundancy`` is exact: zero columns, zero and duplicated rows, dependent rows, and
factors whose bound is implied by one constraint row (then that row eliminates the factor
exactly, Scott et al. 2016, eqs. (27)-(29)).

One module, one job: ``reduce_cz`` (the CZ backend's ``reduce``) and the reductions it chains,
which all act on the lifted rows [G; A] and are interleaved by its budget logic (an elimination
method makes room for the generator budget, "eliminate" finishes what "eliminate_private"
skipped); the method names and their parser are options of the backend
(``setreps_backends.constrained_zonotope.options``).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.linalg
from numba import njit

from setreps.errors import SolverError
from setreps.lp import solve_lp
from setreps.tolerances import DEAD_GENERATOR, RANK_TOL

from .constrained_zonotope.models import new_model, solve_model
from .constrained_zonotope.value import ConstrainedZonotope
from .zonotope import REDUCTIONS

#: Two rows of [A, b] are duplicates when, normalised, they agree to this many ulps.
DUPLICATE_ULPS = 8.0
#: A factor's bound is treated as implied by a row when the implied bound is at most 1 - this
#: (a margin of a few ulps against the rounding of the test itself).
IMPLIED_MARGIN = 64 * np.finfo(float).eps
#: A row is linearly dependent on the others when the residual of its least-squares fit, and
#: the mismatch of its right-hand side, are below this (relative): dropping it changes the set
#: by no more than the rounding of the representation itself.
DEPENDENT_TOL = 64 * np.finfo(float).eps
#: ``eliminate_constraints`` keeps every factor at least this fraction of the largest uniform
#: shrink (the role of alpha_min in eq. (12)).
ELIMINATION_FLOOR = 0.5
#: ``eliminate_private`` frees a slack only if its certificate shows max |slack| <= u (1 - this),
#: u the slack's current bound.
ELIMINATION_MARGIN = 1e-9
#: ``eliminate_private`` keeps a certified inscribed box of this fraction of the radius it
#: started from (per call).
KEEP_RADIUS = 0.995


# ---------------------------------------------------------------------------------------------
# Exact redundancy removal
# ---------------------------------------------------------------------------------------------


def _make(c, G, A, b) -> ConstrainedZonotope:
    return ConstrainedZonotope._trusted(np.asarray(c, float), np.asarray(G, float), np.asarray(A, float),
                                        np.asarray(b, float))


def eliminate_exact(s: ConstrainedZonotope, row: int, col: int) -> ConstrainedZonotope:
    """Solve row ``row`` for factor ``col`` and substitute (Scott et al. 2016, eqs. (27)-(29)):

        c += g_j b_i / a_ij,  G -= g_j a_i^T / a_ij,  A -= A_:j a_i^T / a_ij,  b -= A_:j b_i / a_ij,

    then delete column j and row i. This drops the bound |xi_j| <= 1: the result equals s only
    when that bound is implied by the rest (the caller's responsibility), else it is a superset."""
    a = s.A[row]
    piv = a[col]
    gj, Aj = s.G[:, col], s.A[:, col]
    c = s.c + gj * (s.b[row] / piv)
    G = s.G - np.outer(gj, a / piv)
    A = s.A - np.outer(Aj, a / piv)
    b = s.b - Aj * (s.b[row] / piv)
    keep_c = np.arange(s.num_generators) != col
    keep_r = np.arange(s.num_constraints) != row
    return _make(c, G[:, keep_c], A[np.ix_(keep_r, keep_c)], b[keep_r])


def _drop_zero(s: ConstrainedZonotope) -> ConstrainedZonotope | None:
    """Zero columns of [G; A] (factors that do nothing) and zero rows of A (0 = b_i: void, or
    the set is empty -> None)."""
    cols = s.G.any(axis=0) | s.A.any(axis=0)
    rows = s.A[:, cols].any(axis=1)
    if s.b[~rows].any():
        return None
    if cols.all() and rows.all():
        return s
    return _make(s.c, s.G[:, cols], s.A[np.ix_(rows, cols)], s.b[rows])


def _drop_duplicates(s: ConstrainedZonotope) -> ConstrainedZonotope | None:
    """Rows of [A, b] that are the same up to a non-zero factor (the later copies go); None if
    two rows have the same A part and contradicting right-hand sides."""
    nc = s.num_constraints
    if nc < 2:
        return s
    lead = np.argmax(np.abs(s.A), axis=1)
    scale = s.A[np.arange(nc), lead]
    N = np.hstack([s.A, s.b[:, None]]) / scale[:, None]
    tol = DUPLICATE_ULPS * np.finfo(float).eps
    if _rows_apart(N[:, :-1], tol):
        return s
    order = np.lexsort(N[:, ::-1].T)
    S = N[order]
    close = np.abs(S[1:] - S[:-1]) <= tol * (1.0 + np.abs(S[1:]))
    same_a = close[:, :-1].all(axis=1)
    if not same_a.any():
        return s
    if (same_a & ~close[:, -1]).any():
        return None
    keep = np.ones(nc, bool)
    i, j = order[:-1][same_a], order[1:][same_a]
    keep[np.maximum(i, j)] = False
    return _make(s.c, s.G, s.A[keep], s.b[keep])


@njit(cache=True)
def _rows_apart(N: np.ndarray, tol: float) -> bool:
    """True only if no two rows u, v of N agree entrywise to tol (|u_j - v_j| <= tol (1 + |u_j|)
    for every j), which ``_drop_duplicates`` would need to find a duplicate: by the projections
    N w (weights w_j in [1, 2)), which such rows would put within
    B = tol sum_j w_j (1 + max_i |N_ij|), plus the rounding of the projections, of each
    other; so if the sorted projections are all further apart than that, no two rows agree."""
    rows, p = N.shape
    w = np.empty(p)
    for j in range(p):
        t = j * 0.6180339887498949
        w[j] = 1.0 + (t - np.floor(t))
    proj = np.zeros(rows)
    big = 0.0
    for j in range(p):
        col_max = 0.0
        for i in range(rows):
            proj[i] += N[i, j] * w[j]
            col_max = max(col_max, abs(N[i, j]))
        big += col_max * w[j]
    proj = np.sort(proj)
    eps = np.finfo(np.float64).eps
    margin = 2.0 * (tol * (w.sum() + big) + 2.0 * (p + 2) * eps * big)
    for i in range(rows - 1):
        if proj[i + 1] - proj[i] <= margin:
            return False
    return True


@njit(cache=True)
def _nothing_to_remove(G: np.ndarray, A: np.ndarray, b: np.ndarray, tol: float, margin: float) -> bool:
    """True only if ``_drop_zero``, ``_drop_duplicates`` (duplicates to ``tol``) and
    ``_implied_bound_row`` (with IMPLIED_MARGIN ``margin``) all leave <c, G, A, b> as it is: no
    zero column of [G; A], no zero row of A, rows of [A, b] apart (``_rows_apart``) and every
    row's implied-bound slack below the margin by more than the rounding of its sums. A
    False answer decides nothing (the exact tests run)."""
    nc, p = A.shape
    for j in range(p):
        used = False
        for i in range(G.shape[0]):
            used |= G[i, j] != 0.0
        for i in range(nc):
            used |= A[i, j] != 0.0
        if not used:
            return False
    if nc == 0:
        return True
    N = np.empty((nc, p + 1))
    eps = np.finfo(np.float64).eps
    for i in range(nc):
        lead = 0
        total = 0.0
        for j in range(p):
            total += abs(A[i, j])
            if abs(A[i, j]) > abs(A[i, lead]):
                lead = j
        amax = abs(A[i, lead])
        if amax == 0.0:
            return False
        slack = amax - (total - amax + abs(b[i]))
        if slack >= margin * amax * p - 4.0 * (p + 3) * eps * (total + abs(b[i])):
            return False
        for j in range(p):
            N[i, j] = A[i, j] / A[i, lead]
        N[i, p] = b[i] / A[i, lead]
    return nc < 2 or _rows_apart(N[:, :p], tol)


def spanning_columns(M: np.ndarray) -> np.ndarray:
    """Indices (sorted) of columns of M that span its range: the pivots of a column-pivoted QR
    up to its numerical rank (|R_ii| > RANK_TOL |R_00|)."""
    _, R, piv = scipy.linalg.qr(M, mode="economic", pivoting=True, check_finite=False)
    diag = np.abs(np.diag(R))
    rank = int(np.count_nonzero(diag > RANK_TOL * diag[0])) if diag.size and diag[0] > 0 else 0
    return np.sort(piv[:rank])


def _drop_dependent(s: ConstrainedZonotope) -> ConstrainedZonotope | None:
    """Rows of [A, b] that are linear combinations of the others (to DEPENDENT_TOL); None if A
    has a dependent row whose right-hand side contradicts (the set is empty)."""
    nc = s.num_constraints
    if nc < 2:
        return s
    keep = spanning_columns(s.A.T)
    if keep.size == nc:
        return s
    A_keep, b_keep = s.A[keep], s.b[keep]
    drop = []
    for i in np.setdiff1d(np.arange(nc), keep):
        y, *_ = np.linalg.lstsq(A_keep.T, s.A[i], rcond=None)
        scale = 1.0 + np.abs(s.A[i]).sum()
        resid = np.abs(A_keep.T @ y - s.A[i]).sum()
        mismatch = abs(float(y @ b_keep - s.b[i]))
        if resid <= DEPENDENT_TOL * scale:
            if mismatch > DEPENDENT_TOL * (1.0 + abs(s.b[i]) + np.abs(y) @ np.abs(b_keep)):
                return None
            drop.append(i)
    if not drop:
        return s
    rows = np.setdiff1d(np.arange(nc), drop)
    return _make(s.c, s.G, s.A[rows], s.b[rows])


def _implied_bound_row(s: ConstrainedZonotope) -> tuple[int, int] | None:
    """A (row, factor) such that the row and the other factors' bounds imply |xi_j| <= 1:
    (|b_i| + sum_{k != j} |a_ik|) / |a_ij| <= 1 with j = argmax_k |a_ik| (the best pivot)."""
    if s.num_constraints == 0:
        return None
    absA = np.abs(s.A)
    amax = absA.max(axis=1)
    lead = np.argmax(absA, axis=1)
    slack = amax - (absA.sum(axis=1) - amax + np.abs(s.b))
    ok = slack >= IMPLIED_MARGIN * amax * s.num_generators
    ok &= amax > 0
    if not ok.any():
        return None
    i = int(np.argmax(np.where(ok, slack / np.maximum(amax, 1e-300), -np.inf)))
    return i, int(lead[i])


def remove_redundancy(s: ConstrainedZonotope) -> ConstrainedZonotope | None:
    """The same set with fewer generators/constraints (exact); None if it is found empty. The
    exact tests run unless ``_nothing_to_remove`` shows at once that they would change nothing."""
    out = s
    tol = DUPLICATE_ULPS * np.finfo(float).eps
    while not _nothing_to_remove(out.G, out.A, out.b, tol, IMPLIED_MARGIN):
        before = (out.num_generators, out.num_constraints)
        for step in (_drop_zero, _drop_duplicates):
            stepped = step(out)
            if stepped is None:
                return None
            out = stepped
        pick = _implied_bound_row(out)
        while pick is not None:
            out = eliminate_exact(out, *pick)
            pick = _implied_bound_row(out)
        if (out.num_generators, out.num_constraints) == before:
            break
    if out.num_constraints and out.lifted_pinv_rows() is None:
        return _drop_dependent(out)
    return out


# ---------------------------------------------------------------------------------------------
# Inner reductions
# ---------------------------------------------------------------------------------------------


def private_slacks(s: ConstrainedZonotope) -> np.ndarray:
    """For each constraint row, its private slack factor (a zero column of G that appears in
    that row only), or -1. Every row added by ``intersect_coordinates`` has one, and the
    recursion's operators keep it private (column scalings, maps of G, appended columns)."""
    out = np.full(s.num_constraints, -1)
    if s.num_constraints == 0:
        return out
    nz = s.A != 0
    cand = np.flatnonzero(~s.G.any(axis=0) & (nz.sum(axis=0) == 1))
    rows = np.argmax(nz[:, cand], axis=0)
    out[rows] = cand  # if a row had two, either serves
    return out


def merge_generators(s: ConstrainedZonotope, limit: int, method: str, *, spanning: bool = False) -> ConstrainedZonotope:
    """At most ``limit`` generators by the inner zonotope reduction ``method`` applied to the
    columns of [G; A] (merging [g_j; a_j] and [g_k; a_k] into their signed sum ties
    xi_j = +-xi_k: T with one +-1 per row). b is unchanged, so xi' = 0 stays feasible when
    b = 0. Private slack factors are not merged (they keep ``eliminate_private`` applicable).
    ``spanning``: the columns that a pivoted QR of the mergeable part of [G; A] picks as a basis
    of its range are kept whatever their length (``spanning_columns``), so the result's [G; A]
    has the row rank of the original's (the longest columns alone may not span it)."""
    n, p = s.dim, s.num_generators
    if p <= limit:
        return s
    slack = np.zeros(p, bool)
    slack[private_slacks(s)[private_slacks(s) >= 0]] = True
    others = np.flatnonzero(~slack)
    keep = int(limit) - int(slack.sum())
    if keep < 1 or others.size <= keep:
        return s
    lifted = np.vstack([s.G[:, others], s.A[:, others]])
    fixed = 0
    if spanning:
        basis = spanning_columns(lifted)
        if basis.size >= keep:
            return s
        rest = np.setdiff1d(np.arange(lifted.shape[1]), basis)
        lifted, fixed = lifted[:, np.concatenate([basis, rest])], basis.size
    merged = REDUCTIONS[method](lifted, keep, fixed)
    G = np.hstack([merged[:n], s.G[:, slack]])
    A = np.hstack([merged[n:], s.A[:, slack]])
    return _make(s.c, G, A, s.b)


class _FactorBounds:
    """The persistent LP of ``eliminate_private``: {A xi = 0, |xi| <= u}, rows removed by
    freeing their private slack (then the row constrains nothing else)."""

    def __init__(self, s: ConstrainedZonotope) -> None:

        self.A = s.A
        self.u = np.ones(s.num_generators)
        self.model = new_model(np.zeros(s.num_generators), s.A, np.zeros(s.num_constraints),
                               np.zeros(s.num_constraints), -self.u, self.u,
                               where="CZ constraint elimination LP")
        self.removed = np.zeros(s.num_constraints, bool)

    def activity(self, row: int, slack: int) -> tuple[float, np.ndarray | None]:
        """Certified max |xi_slack| over the set with that slack's bound dropped, and the
        coefficients c >= 0 of the certificate (inf and None where the LP is unbounded):
        max |xi_slack| <= sum_j c_j u_j for every
        bound vector u (LP duality: multipliers y of the kept rows, y_row chosen so that the
        free slack's reduced cost is exactly 0; the rows already removed get y = 0)."""
        self.free(slack)
        cost = np.zeros(self.u.size)
        cost[slack] = -1.0
        self.model.set_cost(cost)
        res = solve_model(self.model)
        if res.status == "unbounded":
            # the slack is free in the LP as HiGHS holds it (a coefficient A[row, slack] too small
            # for it to keep): no certificate, so the row stays (``eliminate_private`` skips it)
            return np.inf, None
        if not res.optimal:
            raise SolverError(f"CZ constraint elimination LP: {res.status}", status=res.status)
        y = -np.asarray(self.model.h.getSolution().row_dual, float)
        y[self.removed] = 0.0
        y[row] = 1.0 / self.A[row, slack]
        z = -(self.A.T @ y)
        z[slack] += 1.0
        z[slack] = 0.0  # exactly zero by the choice of y_row (up to one rounding)
        coef = np.abs(z)
        return float(coef @ self.u), coef

    def free(self, slack: int) -> None:
        """Drop the slack's bound (its row then constrains nothing else)."""
        self.model.set_col_bounds(np.array([slack]), np.array([-np.inf]), np.array([np.inf]))

    def restore(self, slack: int) -> None:
        self.model.set_col_bounds(np.array([slack]), np.array([-self.u[slack]]), np.array([self.u[slack]]))

    def shrink(self, cols: np.ndarray, u_new: np.ndarray) -> None:
        self.u[cols] = u_new
        self.model.set_col_bounds(cols, -u_new, u_new)


def _still_implied(coef: np.ndarray | None, freed: np.ndarray, u: np.ndarray, cap: float) -> bool:
    """A certificate of ``_FactorBounds.activity`` computed before some rows were removed still
    shows the slack's bound implied: max |xi_slack| <= coef^T u <= cap holds for the current
    bounds u whenever coef vanishes on the slacks freed since (``freed``), since the
    certificate then uses neither their rows nor their bounds."""
    return coef is not None and not coef[freed].any() and float(coef @ u) <= cap


def eliminate_private(s: ConstrainedZonotope, count: int, keep_radius: float = KEEP_RADIUS) -> ConstrainedZonotope:
    """Remove up to ``count`` constraint rows that have a private slack (b = 0 sets), least
    active first, each by a certified inner step on one persistent LP {A xi = 0, |xi| <= u}:

    - activity m_i = max |slack_i| with the slack's own bound u_s dropped (LP, certified by
      duality: m_i <= sum_j c_j u_j). If m_i <= u_s the bound is implied and the row goes exactly
      (u_s is 1 unless an earlier step of this call shrank it). The certificates of the ranking
      pass decide this without a new LP where they still apply (``_still_implied``).
    - else the other factors' bounds shrink, u'_j <= u_j with sum_j c_j u'_j <= u_s, so the
      bound holds again for the smaller set (a subset: only bounds decrease). The u' are
      chosen by an LP that keeps u'_j >= t ||row_j(Gamma0)||_1 with t = keep_radius * rho, where
      Gamma0 = [G; A]^+ [I; 0] and rho = 1/||Gamma0||_inf is the certified inscribed-box radius:
      Gamma0 still satisfies G Gamma0 = I and (A without the removed rows) Gamma0 = 0, so the
      result keeps a certified inscribed box of radius t. Rows that cannot be removed so are
      skipped.

    Every step replaces the set by a subset of the previous one, so the result is inner."""
    slacks = private_slacks(s)
    cand = np.flatnonzero(slacks >= 0)
    count = min(int(count), cand.size)
    if count <= 0 or not s.is_centered:
        return s
    gamma0 = s.lifted_pinv_rows()
    if gamma0 is None:
        return s
    gnorm = np.abs(gamma0).sum(axis=1)
    t = keep_radius / gnorm.max()
    lp = _FactorBounds(s)
    act, certificates = [], {}
    for i in cand:
        m, certificates[int(i)] = lp.activity(int(i), int(slacks[i]))
        act.append(m)
        lp.restore(int(slacks[i]))
    removed = 0
    for i in cand[np.argsort(act, kind="stable")]:
        if removed == count:
            break
        j = int(slacks[i])
        # the slack's bound now (an earlier step of this call may have shrunk it): freeing it
        # is exact only if the rest already keeps |xi_j| within it
        cap = lp.u[j] * (1.0 - ELIMINATION_MARGIN)
        if _still_implied(certificates[int(i)], slacks[lp.removed], lp.u, cap):
            lp.free(j)
            lp.removed[i] = True
            removed += 1
            continue
        m, coef = lp.activity(int(i), j)
        if coef is None:  # no certified activity: the row stays
            lp.restore(j)
            continue
        if m <= cap:
            lp.removed[i] = True
            removed += 1
            continue
        cols = np.flatnonzero(coef > 0)
        low = np.minimum(t * gnorm[cols], lp.u[cols])
        fixed = float(np.delete(coef, cols) @ np.delete(lp.u, cols))  # 0: coef vanishes there
        res = solve_lp(-1.0 / lp.u[cols], coef[cols][None, :], np.array([cap - fixed]),
                       lb=low, ub=lp.u[cols], where="CZ constraint elimination bounds LP")
        if res.status == "infeasible":
            lp.restore(j)
            continue
        if not res.optimal:
            raise SolverError(f"CZ constraint elimination bounds LP: {res.status}", status=res.status)
        assert res.x is not None  # an optimal LP has a solution
        u_new = np.clip(res.x, 0.0, lp.u[cols])
        total = float(coef[cols] @ u_new) + fixed
        if total > cap:  # rounding of the LP: shrink a hair more, below the lower bounds if need be
            u_new = u_new * (cap / total) * (1.0 - ELIMINATION_MARGIN)
        lp.shrink(cols, u_new)
        lp.removed[i] = True
        removed += 1
    rows = ~lp.removed
    keep = np.ones(s.num_generators, bool)
    keep[slacks[lp.removed]] = False
    keep &= lp.u > DEAD_GENERATOR
    u = lp.u[keep]
    return _make(s.c, s.G[:, keep] * u, s.A[np.ix_(rows, keep)] * u, s.b[rows])


def _choose_rows(s: ConstrainedZonotope, count: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` rows to eliminate and their pivot factors.

    Rows are taken in order of the bound they imply on their best pivot,
    rho_i = (|b_i| + ||a_i||_1 - max_j |a_ij|) / max_j |a_ij| (rho_i <= 1: the row is redundant
    with that pivot; small rho: eliminating it costs little); pivots by Gaussian elimination with
    partial pivoting over the chosen rows, restricted to fresh factors."""
    absA = np.abs(s.A)
    amax = absA.max(axis=1)
    rho = (np.abs(s.b) + absA.sum(axis=1) - amax) / np.maximum(amax, 1e-300)
    order = np.argsort(rho, kind="stable")
    W = s.A[order].copy()
    rows: list[int] = []
    pivots: list[int] = []
    used = np.zeros(s.num_generators, bool)
    for k, i in enumerate(order):
        if len(rows) == count:
            break
        w = W[k]
        cand = np.where(used, 0.0, np.abs(w))
        j = int(np.argmax(cand))
        if cand[j] <= RANK_TOL * max(1.0, np.abs(w).max()):
            continue  # dependent on the rows already chosen
        rows.append(int(i))
        pivots.append(j)
        used[j] = True
        W[k + 1:] -= np.outer(W[k + 1:, j] / w[j], w)
    return np.array(rows, int), np.array(pivots, int)


def interior_factors(s: ConstrainedZonotope) -> np.ndarray:
    """A point xi0 of {A xi = b, |xi| <= 1} as deep inside the box as possible (max t with
    |xi| <= 1 - t, an LP); xi0 = 0 when b = 0."""
    p = s.num_generators
    if s.is_centered:
        return np.zeros(p)
    # variables (xi, t): A xi = b, xi_j + t <= 1, -xi_j + t <= 1
    eye = np.eye(p)
    A_ub = np.vstack([np.hstack([eye, np.ones((p, 1))]), np.hstack([-eye, np.ones((p, 1))])])
    res = solve_lp(np.r_[np.zeros(p), -1.0], A_ub, np.ones(2 * p), np.hstack([s.A, np.zeros((s.num_constraints, 1))]),
                   s.b, lb=np.r_[np.full(p, -1.0), 0.0], ub=np.r_[np.ones(p), 1.0],
                   where="CZ interior point LP")
    if not res.optimal:
        raise SolverError(f"CZ interior point LP: {res.status} (is the set empty?)", status=res.status)
    assert res.x is not None  # an optimal LP has a solution
    return np.clip(res.x[:p], -1.0, 1.0)


def eliminate_constraints(s: ConstrainedZonotope, count: int) -> ConstrainedZonotope:
    """Remove ``count`` constraints (and as many generators) by inner constraint elimination.

    With rows R, pivots P (``_choose_rows``), F the other factors and a point xi0 of the factor
    polytope (``interior_factors``): A_R xi = b_R iff xi_P - xi0_P = -K (xi_F - xi0_F) with
    K = A_RP^{-1} A_RF. Put xi_F = xi0_F + diag(delta) z, z in B: the row sums of |[T, s]| are
    |xi0_f| + delta_f <= 1 (free rows) and |xi0_P| + |K| delta <= 1 (pivot rows), so by the rule
    of the module docstring

        <c + G xi0, (G_F - G_P K) diag(delta), (A_R'F - A_R'P K) diag(delta), b_R' - A_R' xi0>

    is a subset of s (R' = the other rows). delta maximises sum_f ||(G_F - G_P K) e_f||_2 delta_f
    by one LP, with every delta_f at least ELIMINATION_FLOOR times the largest uniform delta
    (as alpha_min in eq. (12): no generator is zeroed, the set stays full-dimensional)."""
    count = min(int(count), s.num_constraints)
    if count <= 0:
        return s
    rows, piv = _choose_rows(s, count)
    if rows.size == 0:
        return s
    p = s.num_generators
    free = np.setdiff1d(np.arange(p), piv)
    other = np.setdiff1d(np.arange(s.num_constraints), rows)
    A_RP = s.A[np.ix_(rows, piv)]
    K = np.linalg.solve(A_RP, s.A[np.ix_(rows, free)])
    xi0 = interior_factors(s)
    room_p = 1.0 - np.abs(xi0[piv])
    room_f = 1.0 - np.abs(xi0[free])
    absK = np.abs(K)
    with np.errstate(divide="ignore", invalid="ignore"):
        uniform = min(float(np.min(room_f, initial=1.0)),
                      float(np.min(np.where(absK.sum(axis=1) > 0, room_p / absK.sum(axis=1), np.inf), initial=1.0)))
    if uniform <= 0:
        return s  # no room around xi0: nothing inner of this shape to fit
    G_new = s.G[:, free] - s.G[:, piv] @ K
    A_new = s.A[np.ix_(other, free)] - s.A[np.ix_(other, piv)] @ K
    weights = np.linalg.norm(G_new, axis=0)
    if not weights.any():
        weights = np.ones(free.size)
    res = solve_lp(-weights, absK, room_p, lb=ELIMINATION_FLOOR * uniform, ub=room_f,
                   where="CZ inner constraint elimination LP")
    if not res.optimal:
        raise SolverError(f"CZ inner constraint elimination LP: {res.status} (the uniform delta is feasible)",
                          status=res.status)
    assert res.x is not None  # an optimal LP has a solution
    delta = np.clip(res.x, 0.0, room_f)
    # exact feasibility of the row-sum rule, whatever the solver's tolerance
    lhs = absK @ delta
    theta = min(1.0, float(np.min(room_p / np.maximum(lhs, 1e-300), initial=1.0)))
    delta = delta * theta
    alive = delta > DEAD_GENERATOR
    c = s.c + s.G @ xi0
    b = s.b[other] - s.A[other] @ xi0
    return _make(c, G_new[:, alive] * delta[alive], A_new[:, alive] * delta[alive], b)


def reduce_cz(s: ConstrainedZonotope, methods: Sequence[str], max_generators: int | None,
              max_constraints: int | None, *, remove_redundant: bool = True,
              headroom: float = 0.0) -> ConstrainedZonotope:
    """OrderReduction of Theorem 8 for CZs: exact redundancy removal, then the inner methods in
    order until the budgets hold (None = no budget).

    The generator budget is raised to n + (number of constraints) if needed: below that
    [G; A] cannot have full row rank, which the next difference needs; with an elimination
    method enabled the constraints are first cut to make room instead. When the constraints
    exceed their budget they are cut to (1 - headroom) times it, so that the LPs of an
    elimination are paid once every few steps rather than at every step; what
    "eliminate_private" cannot remove (rows without a private slack, or rows it had to skip) is
    removed by "eliminate", so the budgets always hold."""
    out = s
    if remove_redundant:
        cleaned = remove_redundancy(s)
        out = s if cleaned is None else cleaned
    n = out.dim
    eliminating = "eliminate" in methods or "eliminate_private" in methods
    limit_c = max_constraints
    if max_generators is not None and eliminating:
        room = max(0, max_generators - n)
        limit_c = room if limit_c is None else min(limit_c, room)
    target_c = None if limit_c is None else int(np.floor(limit_c * (1.0 - headroom)))
    for method in methods:
        if method in ("eliminate", "eliminate_private"):
            if limit_c is not None and out.num_constraints > limit_c:
                assert target_c is not None  # set whenever limit_c is
                if method == "eliminate_private":
                    out = eliminate_private(out, out.num_constraints - target_c)
                # rows without a private slack, or that eliminate_private had to skip
                if out.num_constraints > limit_c:
                    out = eliminate_constraints(out, out.num_constraints - target_c)
        elif max_generators is not None and out.num_generators > max_generators:
            limit = max(int(max_generators), n + out.num_constraints)
            merged = merge_generators(out, limit, method)
            if merged.lifted_pinv_rows() is None:
                # the longest columns did not span: keep a basis of [G; A]'s range among them
                merged = merge_generators(out, limit, method, spanning=True)
            # keep the merge only if the next difference can use it ([G; A] of full row rank)
            out = merged if merged.lifted_pinv_rows() is not None else out
    return out
