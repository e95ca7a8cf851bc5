"""Complexity reduction of constrained zonotopes: exact redundancy removal and INNER reductions.

No maintained library ships an inner CZ reduction (CORA's lifted-zonotope reduction and Scott
et al.'s constraint elimination are outer and would void Theorem 8; notes §2.3, peers §4). All
inner methods here rest on one rule (notes §2.3): if xi = T xi' + s maps B_{p'} into B_p, i.e.
every row of |[T, s]| sums to at most 1, then

    <c + G s, G T, A T, b - A s>  is a subset of  <c, G, A, b>.

- ``merge_generators``: an inner zonotope reduction of ``backends.zonotope.REDUCTIONS`` applied to
  the columns of the lifted matrix [G; A] jointly (T has one +-1 per row, s = 0). Removes
  generators, keeps the constraints.
- ``eliminate_constraints``: solve a set of rows A_R xi = b_R for pivot factors P,
  xi_P = p_P - K xi_F (K = A_RP^{-1} A_RF), and keep the eliminated factors' bounds by shrinking
  the free ones, xi_F = diag(delta) z with |p_P| + |K| delta <= 1 (an LP maximizing a weighted
  sum of delta). Removes |R| constraints and |R| generators. Scott et al.'s elimination (2016,
  §4.2) is the same substitution without the shrink, which drops |xi_P| <= 1 and is outer.

``remove_redundancy`` is exact: zero columns, zero and duplicated rows, dependent rows, and
factors whose bound is implied by one constraint row (then that row eliminates the factor
exactly, Scott et al. 2016 eqs. 27-29).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.linalg

from setreps.errors import SolverError, StudyFileError
from setreps.lp import solve_lp

from .constrained_zonotope import ConstrainedZonotope
from .zonotope import REDUCTIONS

#: Inner methods: constraint elimination, and the zonotope reductions used on [G; A].
METHODS = ("eliminate", *REDUCTIONS)
#: Two rows of [A, b] are duplicates when, normalised, they agree to this many ulps.
DUPLICATE_ULPS = 8.0
#: A factor's bound is treated as implied by a row when the implied bound is at most 1 - this
#: (a margin of a few ulps against the rounding of the test itself).
IMPLIED_MARGIN = 64 * np.finfo(float).eps
#: A row is linearly dependent on the others when the residual of its least-squares fit, and
#: the mismatch of its right-hand side, are below this (relative): dropping it changes the set
#: by no more than the rounding of the representation itself.
DEPENDENT_TOL = 64 * np.finfo(float).eps
#: |R_ii| of the pivoted QR of A^T below this (relative) flags a row as possibly dependent.
RANK_TOL = 1e-10
#: Shrink factors delta below this are treated as 0 (the factor is fixed at 0: a subset).
DEAD_FACTOR = 1e-12


def parse_methods(spec: str | Sequence[str]) -> tuple[str, ...]:
    """"eliminate+merge" or ["eliminate", "merge"] -> ("eliminate", "merge")."""
    items = spec.split("+") if isinstance(spec, str) else list(spec)
    items = [str(m).strip() for m in items if str(m).strip()]
    bad = [m for m in items if m not in METHODS]
    if bad or not items:
        raise StudyFileError(f"constrained_zonotope reduction {spec!r}: expected methods from {METHODS} "
                             "joined by '+'")
    if sum(m in REDUCTIONS for m in items) > 1:
        raise StudyFileError(f"constrained_zonotope reduction {spec!r}: at most one generator merging method")
    return tuple(items)


# ---------------------------------------------------------------------------------------------
# Exact redundancy removal
# ---------------------------------------------------------------------------------------------


def _make(c, G, A, b) -> ConstrainedZonotope:
    return ConstrainedZonotope._trusted(np.asarray(c, float), np.asarray(G, float), np.asarray(A, float),
                                        np.asarray(b, float))


def eliminate_exact(s: ConstrainedZonotope, row: int, col: int) -> ConstrainedZonotope:
    """Solve row ``row`` for factor ``col`` and substitute (Scott et al. 2016, eqs. 27-29):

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
    order = np.lexsort(N[:, ::-1].T)
    S = N[order]
    tol = DUPLICATE_ULPS * np.finfo(float).eps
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


def _drop_dependent(s: ConstrainedZonotope) -> ConstrainedZonotope | None:
    """Rows of [A, b] that are linear combinations of the others (to DEPENDENT_TOL); None if A
    has a dependent row whose right-hand side contradicts (the set is empty)."""
    nc = s.num_constraints
    if nc < 2:
        return s
    Q, R, perm = scipy.linalg.qr(s.A.T, mode="economic", pivoting=True, check_finite=False)
    diag = np.abs(np.diag(R))
    rank = int(np.sum(diag > RANK_TOL * diag[0])) if diag.size and diag[0] > 0 else 0
    if rank == nc:
        return s
    keep = np.sort(perm[:rank])
    A_keep, b_keep = s.A[keep], s.b[keep]
    drop = []
    for i in np.sort(perm[rank:]):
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
    """The same set with fewer generators/constraints (exact); None if it is found empty."""
    out: ConstrainedZonotope | None = s
    while True:
        before = (out.num_generators, out.num_constraints)
        for step in (_drop_zero, _drop_duplicates):
            out = step(out)
            if out is None:
                return None
        pick = _implied_bound_row(out)
        while pick is not None:
            out = eliminate_exact(out, *pick)
            pick = _implied_bound_row(out)
        if (out.num_generators, out.num_constraints) == before:
            break
    if out.num_constraints and out.lifted_pinv_rows() is None:
        out = _drop_dependent(out)
    return out


# ---------------------------------------------------------------------------------------------
# Inner reductions
# ---------------------------------------------------------------------------------------------


def merge_generators(s: ConstrainedZonotope, limit: int, method: str) -> ConstrainedZonotope:
    """At most ``limit`` generators by the inner zonotope reduction ``method`` applied to the
    columns of [G; A] (merging [g_j; a_j] and [g_k; a_k] into their signed sum ties
    xi_j = +-xi_k: T with one +-1 per row). b is unchanged, so xi' = 0 stays feasible when b = 0."""
    n, p = s.dim, s.num_generators
    if p <= limit:
        return s
    lifted = np.vstack([s.G, s.A])
    merged = REDUCTIONS[method](lifted, int(limit))
    return _make(s.c, merged[:n], merged[n:], s.b)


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
    rows, pivots = [], []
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


def eliminate_constraints(s: ConstrainedZonotope, count: int) -> ConstrainedZonotope:
    """Remove ``count`` constraints (and as many generators) by inner constraint elimination.

    With rows R and pivots P (``_choose_rows``), F the other factors: A_R xi = b_R iff
    xi_P = p_P - K xi_F with K = A_RP^{-1} A_RF and p_P = A_RP^{-1} b_R. Put xi_F = diag(delta) z,
    z in B: the row sums of |[T, s]| are delta_f <= 1 (free rows) and |p_P| + |K| delta <= 1
    (pivot rows), so by the rule of the module docstring

        <c + G_P p_P, (G_F - G_P K) diag(delta), (A_R'F - A_R'P K) diag(delta), b_R' - A_R'P p_P>

    is a subset of s (R' = the other rows). delta maximises sum_f ||(G_F - G_P K) e_f||_2 delta_f
    (longer generators first, as in CORA's reductions) by one LP."""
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
    pP = np.linalg.solve(A_RP, s.b[rows])
    room = 1.0 - np.abs(pP)
    if room.min() <= 0:
        return s  # the particular solution already uses the whole box: nothing inner to fit
    G_new = s.G[:, free] - s.G[:, piv] @ K
    A_new = s.A[np.ix_(other, free)] - s.A[np.ix_(other, piv)] @ K
    weights = np.linalg.norm(G_new, axis=0)
    if not weights.any():
        weights = np.ones(free.size)
    res = solve_lp(-weights, np.abs(K), room, lb=0.0, ub=1.0, where="CZ inner constraint elimination LP")
    if not res.optimal:
        raise SolverError(f"CZ inner constraint elimination LP: {res.status} (delta = 0 is feasible)",
                          status=res.status)
    delta = np.clip(res.x, 0.0, 1.0)
    # exact feasibility of the row-sum rule, whatever the solver's tolerance
    lhs = np.abs(K) @ delta
    theta = min(1.0, float(np.min(room / np.maximum(lhs, 1e-300))))
    delta = delta * theta
    alive = delta > DEAD_FACTOR
    c = s.c + s.G[:, piv] @ pP
    b = s.b[other] - s.A[np.ix_(other, piv)] @ pP
    return _make(c, G_new[:, alive] * delta[alive], A_new[:, alive] * delta[alive], b)


def reduce_cz(s: ConstrainedZonotope, methods: Sequence[str], max_generators: int | None,
              max_constraints: int | None, *, remove_redundant: bool = True) -> ConstrainedZonotope:
    """OrderReduction of Theorem 8 for CZs: exact redundancy removal, then the inner methods in
    order until the budgets hold (None = no budget). The generator budget is raised to
    n + (number of constraints) if needed: below that [G; A] cannot have full row rank, which
    the next difference needs; with "eliminate" enabled the constraints are first cut to make
    room instead."""
    out = s
    if remove_redundant:
        cleaned = remove_redundancy(s)
        out = s if cleaned is None else cleaned
    n = out.dim
    target_c = max_constraints
    if max_generators is not None and "eliminate" in methods:
        room = max(0, max_generators - n)
        target_c = room if target_c is None else min(target_c, room)
    for method in methods:
        if method == "eliminate":
            if target_c is not None and out.num_constraints > target_c:
                out = eliminate_constraints(out, out.num_constraints - target_c)
        elif max_generators is not None and out.num_generators > max_generators:
            limit = max(int(max_generators), n + out.num_constraints)
            merged = merge_generators(out, limit, method)
            # keep the merge only if the next difference can use it ([G; A] of full row rank)
            out = merged if merged.lifted_pinv_rows() is not None else out
    return out
