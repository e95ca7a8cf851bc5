"""Constrained-zonotope backend: the CZ variant of Section V-A, made a first-class backend.

A constrained zonotope (Scott, Raimondo, Marseglia, Braatz, Automatica 2016) is

    <c, G, A, b> = {c + G xi : A xi = b, ||xi||_inf <= 1}.

Operators of the recursion (eq. (13)) and how they relate to the exact result:

- ``difference``: S minus [[-w_bar, w_bar]] by the closed form of Yang, Zhang, Jeannin, Ozay
  (IEEE TCAD 2022, ref. [24]) / Vinod et al.: Gamma0 = [G; A]^+ [I_n; 0] once per step, then
  <c, G D, A D, b> with D = diag(1 - |Gamma0| w_bar). Inner; the CZ analogue of Lemma 6.
- ``affine_map``, ``minkowski_sum``: exact (Scott et al. 2016, eqs. (11)-(12)).
- ``intersect_box``: the generalized intersection (Scott et al. 2016, eq. (13)) with the box,
  restricted to the coordinates whose faces the set reaches (the others are redundant). The box
  is first shrunk by the centre offset left by A_k^{-1} (Lemma 2; ~1e-16), so the box is centred
  exactly at c and b stays 0; hence the tag is "inner" (it is exact when the centres agree).
- ``candidate`` (the fused operator, all of eq. (13) for one candidate of Algorithm 1): the
  composition of the above, with the hull LPs of the intersection solved on persistent models
  that the step's ``VinodDifference`` holds and all its candidates share; tag "exact" (the
  composition's set).
- ``reduce``: exact redundancy removal, then the inner reductions of ``setreps_backends.cz_reduction``
  within the budgets ``max_generators`` / ``max_constraints``: by default "auto" (bounded by
  the dimension: ``auto_budgets``), or "none" for the paper's variant (no reduction: the
  complexity grows every step, without bound).
- ``size``: "hull_product" (the paper's heuristic of Section V-A: the product of interval-hull
  widths plus offsets, e.g. +3 on x3 for Dubins) or "inscribed" (the certified inscribed-box
  radius 1/||[G; A]^+ [I_n; 0]||_inf, the CZ analogue of footnote 5).

Every set of the recursion is kept centred at the nominal state with b = 0
(docs/operators.md#cz-representation): it is then symmetric about c, the interval hull needs
n LPs instead of 2n, and xi = 0 is always feasible (the Vinod difference cannot turn the set
empty through its constraints).
"""

from __future__ import annotations

from collections import Counter
from typing import Any, Callable, Mapping

import numpy as np
import scipy.linalg

from setreps.arrays import finite_array
from setreps.backend import LinearEncoding, SetBackend, StepDifference, StepSolution, StepSolver, Tag
from setreps.boxes import Box
from setreps.tolerances import needs_recentring
from setreps.errors import ContractError, ShapeError, SolverError, StudyFileError
from setreps.geometry import polygon_of_points
from setreps.controller_rows import TargetFrame, inf_norm_rows, normalize_rows, reference_input
from setreps.lp.highs import FEASIBILITY_TOL, TOLERANCES, LPResult, options, solve_lp
from setreps.lp.model import HighsModel
from setreps.next_state_lp import NextStateLP

#: |R_ii| of the pivoted QR of [G; A]^T below this (relative to the largest) counts as zero:
#: [G; A] is then not of full row rank and the closed-form difference does not apply.
RANK_TOL = 1e-10
#: The Cholesky route to [G; A]^+ is used when the Gram factor's diagonal spans less than
#: 1/GRAM_TOL (condition of [G; A] below ~1e7) ...
GRAM_TOL = 1e-7
#: ... and its result satisfies [G; A] Gamma0 = [I; 0] to this, relative to |[G; A]| |Gamma0|
#: (the rounding floor of the product itself is ~ p ulps of it); else the QR route.
PINV_RESIDUAL = 1e-12
#: ``optimized_gamma``: the total-shrink LP may exceed the optimal largest row sum by this.
GAMMA_SLACK = 0.01
#: Factors scaled by less than this by the difference are dropped (fixing xi_j = 0: a subset).
DEAD_GENERATOR = 1e-12
#: Co-centredness required by ``intersect_box`` (relative to 1 + |c|); the residual offset
#: shrinks the box (Lemma 2); a larger offset is not rounding but a wrong operator.
CENTER_TOL = 1e-6
#: HiGHS's feasibility tolerances when the controller LP is solved again because its point
#: missed the constraints by more than FEASIBILITY_TOL (``CZStepSolver._repaired``).
REPAIR_TOL = 1e-10
#: ``intersect_box`` recentres its result at the box's centre once the offset exceeds this
#: (relative to 1 + |c|): below it, the recentring least squares is not worth its cost.
RECENTRE_AT = 1e-12
#: A box face counts as reached (and is intersected with) when the hull radius of the
#: intersected set is within this relative distance of it. A face that the set stays away from
#: by more is redundant (the centre lies in the set, so by convexity the set would reach the
#: face if it crossed it), and dropping it is exact.
ACTIVE_TOL = 1e-7
#: Relative tolerance of the 2-D projection (for plots): an edge is final when no support point
#: lies beyond it by more than this times the polygon's size, which bounds the Hausdorff gap.
#: 1e-3 is below a pixel of any figure and costs ~0.8 s for a 742-generator set (1e-9, exact to
#: LP precision, ~5 s).
PROJECTION_TOL = 1e-3
#: Support directions of the 2-D projection before the edge refinement.
PROJECTION_DIRECTIONS = 64
#: Largest number of support LPs spent on one 2-D projection.
MAX_PROJECTION_LPS = 4000
#: Relative slack added to the certified upper bounds of the interval hull (rounding of the
#: dual certificate's arithmetic).
HULL_SLACK = 1e-12
#: HiGHS drops matrix entries below its ``small_matrix_value`` (1e-9) with a warning; the
#: matrices handed to it are cleaned the same way beforehand. Every decision that matters
#: (hull bounds, which box faces are redundant) is certified by LP duality with the exact
#: arrays, so the dropped entries cannot make a result wrong.
HIGHS_SMALL = 1e-9


#: HiGHS options of this module's models: HiGHS's own defaults (dual simplex, which re-solves
#: fastest after the bound changes these models see; scaling, since their rows are not
#: normalized). ``setreps.lp.HighsModel`` defaults to primal simplex without scaling, tuned
#: for the core's row-normalized controller LP.
MODEL_OPTIONS = {"simplex_strategy": 1, "simplex_scale_strategy": 2,
                 "primal_feasibility_tolerance": 1e-7, "dual_feasibility_tolerance": 1e-7}
#: HiGHS's primal simplex (for models whose objective changes between solves).
PRIMAL_SIMPLEX = 4


def new_model(cost, A, row_lower, row_upper, lb, ub, *, where: str) -> HighsModel:
    """A ``HighsModel`` with MODEL_OPTIONS, its matrix cleaned as HiGHS would (``_for_highs``)."""
    return HighsModel(cost, _for_highs(A), row_lower, row_upper, lb, ub, where=where, options=MODEL_OPTIONS)


def solve_model(model: HighsModel, start=None, *, want_basis: bool = False, compiled: bool = True) -> LPResult:
    """``model.solve_warm(start, want_basis=..., compiled=...)``: by HiGHS with the retries of
    ``setreps.lp.highs.RETRIES``. Where a result matters it is certified by duality separately."""
    return model.solve_warm(start, want_basis=want_basis, compiled=compiled)


def _for_highs(M: np.ndarray) -> np.ndarray:
    """M with the entries HiGHS would drop (|m| < HIGHS_SMALL) set to zero."""
    M = np.asarray(M, float)
    small = np.abs(M) < HIGHS_SMALL
    return np.where(small, 0.0, M) if small.any() else M


class ConstrainedZonotope:
    """<c, G, A, b> = {c + G xi : A xi = b, ||xi||_inf <= 1} (Scott et al. 2016, Def. 1).

    An immutable value: c (n,), G (n, p), A (nc, p), b (nc,). ``A`` and ``b`` may be empty
    (nc = 0: a zonotope). The constructor validates every array with ``finite_array``.
    """

    __slots__ = ("c", "G", "A", "b", "_cache")

    def __init__(self, c: object, G: object, A: object | None = None, b: object | None = None) -> None:
        c = finite_array(c, "constrained zonotope center", (None,))
        G = finite_array(G, "constrained zonotope generators G", (c.size, None))
        p = G.shape[1]
        A = finite_array(np.zeros((0, p)) if A is None else A, "constrained zonotope constraints A", (None, p))
        b = finite_array(np.zeros(A.shape[0]) if b is None else b, "constrained zonotope right-hand side b",
                         (A.shape[0],))
        self._set(c, G, A, b)

    def _set(self, c: np.ndarray, G: np.ndarray, A: np.ndarray, b: np.ndarray) -> None:
        object.__setattr__(self, "c", c)
        object.__setattr__(self, "G", G)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "_cache", {})

    @classmethod
    def _trusted(cls, c: np.ndarray, G: np.ndarray, A: np.ndarray, b: np.ndarray) -> "ConstrainedZonotope":
        """Construction from arrays computed by this module out of validated ones (finite
        arithmetic on finite data, shapes by construction): no copy, only made read-only."""
        out = cls.__new__(cls)
        for arr in (c, G, A, b):
            if arr.flags.writeable:
                arr.setflags(write=False)
        out._set(c, G, A, b)
        return out

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("ConstrainedZonotope is immutable")

    def __repr__(self) -> str:
        return (f"ConstrainedZonotope(n={self.dim}, generators={self.num_generators}, "
                f"constraints={self.num_constraints})")

    # -- sizes -----------------------------------------------------------------------------------
    @property
    def dim(self) -> int:
        return self.c.size

    @property
    def num_generators(self) -> int:
        return self.G.shape[1]

    @property
    def num_constraints(self) -> int:
        return self.A.shape[0]

    @property
    def is_centered(self) -> bool:
        """b = 0: the set is symmetric about c and contains it (xi = 0 is feasible)."""
        return not self.b.any()

    # -- exact operations (Scott et al. 2016) -------------------------------------------------------
    def affine_map(self, M: np.ndarray, t: np.ndarray) -> "ConstrainedZonotope":
        """M <c, G, A, b> + t = <M c + t, M G, A, b> (Scott et al. 2016, eq. (11))."""
        M = finite_array(M, "affine map matrix", (None, self.dim))
        t = finite_array(t, "affine map offset", (M.shape[0],))
        return ConstrainedZonotope._trusted(M @ self.c + t, M @ self.G, self.A, self.b)

    def minkowski_sum(self, center: np.ndarray, generators: np.ndarray) -> "ConstrainedZonotope":
        """<c, G, A, b> + <c_z, G_z> = <c + c_z, [G, G_z], [A, 0], b> (Scott et al. 2016, eq. (12), with a zonotope)."""
        cz = finite_array(center, "zonotope center", (self.dim,))
        Gz = finite_array(generators, "zonotope generators", (self.dim, None))
        A = np.hstack([self.A, np.zeros((self.num_constraints, Gz.shape[1]))])
        return ConstrainedZonotope._trusted(self.c + cz, np.hstack([self.G, Gz]), A, self.b)

    def minkowski_sum_cz(self, other: "ConstrainedZonotope") -> "ConstrainedZonotope":
        """<c1 + c2, [G1, G2], blkdiag(A1, A2), [b1; b2]> (Scott et al. 2016, eq. (12))."""
        A = scipy.linalg.block_diag(self.A, other.A) if (self.A.size or other.A.size) else \
            np.zeros((0, self.num_generators + other.num_generators))
        return ConstrainedZonotope._trusted(self.c + other.c, np.hstack([self.G, other.G]), A,
                                            np.r_[self.b, other.b])

    def intersection(self, other: "ConstrainedZonotope", R: np.ndarray | None = None) -> "ConstrainedZonotope":
        """Generalized intersection {z in self : R z in other} (Scott et al. 2016, eq. (13)):

            <c1, [G1, 0], [[A1, 0], [0, A2], [R G1, -G2]], [b1; b2; c2 - R c1]>.
        """
        R = np.eye(self.dim) if R is None else finite_array(R, "intersection map R", (other.dim, self.dim))
        p1, p2 = self.num_generators, other.num_generators
        A = np.block([[self.A, np.zeros((self.num_constraints, p2))],
                      [np.zeros((other.num_constraints, p1)), other.A],
                      [R @ self.G, -other.G]])
        b = np.r_[self.b, other.b, other.c - R @ self.c]
        return ConstrainedZonotope._trusted(self.c, np.hstack([self.G, np.zeros((self.dim, p2))]), A, b)

    def recentred(self, x: np.ndarray) -> "ConstrainedZonotope | None":
        """An inner CZ of <c, G, A, 0> centred at x: <x, (1 - sigma) G, A, 0>, with
        sigma = ||eta||_inf for the least-norm eta with G eta = x - c, A eta = 0 (rounded up);
        None if no such eta exists or sigma >= 1.

        For A xi' = 0, ||xi'||_inf <= 1: x + (1 - sigma) G xi' = c + G (eta + (1 - sigma) xi'),
        where the factor satisfies A (.) = 0 and lies in the unit box. Needs b = 0 (the sets of
        the recursion: every intersection is about the centre)."""
        x = np.asarray(x, float)
        d = x - self.c
        if not needs_recentring(d, self.c):
            return self
        if self.b.any():
            raise ContractError("recentring a constrained zonotope needs b = 0")
        K = np.vstack([self.G, self.A])
        rhs = np.r_[d, np.zeros(self.num_constraints)]
        eta = np.linalg.lstsq(K, rhs, rcond=None)[0]
        residual = float(np.abs(K @ eta - rhs).max())
        if residual > PINV_RESIDUAL * (float(np.abs(d).max()) + float(np.abs(K).max()) * float(np.abs(eta).max())):
            return None
        sigma = float(np.abs(eta).max()) * (1.0 + 1e-9) + np.finfo(float).eps
        if sigma >= 1.0:
            return None
        out = ConstrainedZonotope._trusted(x.copy(), (1.0 - sigma) * self.G, self.A, self.b)
        est = self._cache.get("hull_estimate")
        if est is not None:
            out._cache["hull_estimate"] = ((1.0 - sigma) * est[0], (1.0 - sigma) * est[1])
        return out

    def intersect_coordinates(self, rows: np.ndarray, radius: np.ndarray) -> "ConstrainedZonotope":
        """Exact intersection with the slab |x_i - c_i| <= radius_i for i in ``rows``: Scott et al.
        2016, eq. (13), with R = the selected rows of I and Y = <c_rows, diag(radius)> (one factor and one
        equality per row; b gains zeros because the box is centred at c)."""
        rows = np.asarray(rows, dtype=int)
        k = rows.size
        if k == 0:
            return self
        n, p, nc = self.dim, self.num_generators, self.num_constraints
        A = np.zeros((nc + k, p + k))
        A[:nc, :p] = self.A
        A[nc:, :p] = self.G[rows]
        A[nc:, p:] = -np.diag(radius)
        G = np.hstack([self.G, np.zeros((n, k))])
        return ConstrainedZonotope._trusted(self.c, G, A, np.r_[self.b, np.zeros(k)])

    def intersect_box(self, box: Box) -> "ConstrainedZonotope":
        """Exact intersection with any box (Scott et al. 2016, eq. (13), with
        Y = <center(box), diag(radius(box))>), in the coordinates where the cheap outer bound
        c +- |G| 1 leaves the box."""
        if box.dim != self.dim:
            raise ShapeError(f"box of dimension {box.dim} for a constrained zonotope in R^{self.dim}")
        reach = np.abs(self.G).sum(axis=1)
        rows = np.flatnonzero((self.c + reach > box.hi) | (self.c - reach < box.lo))
        if rows.size == 0:
            return self
        Y = ConstrainedZonotope._trusted(box.center[rows], np.diag(box.radius[rows]), np.zeros((0, rows.size)),
                                         np.zeros(0))
        return self.intersection(Y, np.eye(self.dim)[rows])

    # -- LP geometry --------------------------------------------------------------------------
    def factor_lp(self) -> "FactorLP":
        """A persistent LP over the factors (A xi = b, -1 <= xi <= 1) for a series of support
        queries (not cached on the set: the sets of a long horizon would each hold a model)."""
        return FactorLP(self)

    def support(self, direction: np.ndarray) -> float:
        """h(l) = l^T c + max{l^T G xi : A xi = b, ||xi||_inf <= 1} (one LP; closed form
        l^T c + ||G^T l||_1 when nc = 0)."""
        d = finite_array(direction, "support direction", (self.dim,))
        if self.num_constraints == 0:
            return float(d @ self.c + np.abs(self.G.T @ d).sum())
        xi = self.factor_lp().maximize(self.G.T @ d)
        return float(d @ (self.c + self.G @ xi))

    def support_point(self, direction: np.ndarray) -> np.ndarray:
        """A maximiser of l^T x over the set."""
        d = np.asarray(direction, float)
        if self.num_constraints == 0:
            return self.c + self.G @ np.sign(self.G.T @ d)
        return self.c + self.G @ self.factor_lp().maximize(self.G.T @ d)

    def is_empty(self) -> bool:
        """Emptiness: the LP A xi = b, -1 <= xi <= 1 is infeasible."""
        if self.num_constraints == 0 or self.is_centered:
            return False
        return self.factor_lp().maximize(np.zeros(self.num_generators), allow_infeasible=True) is None

    def contains(self, x: np.ndarray, tol: float = 1e-9) -> bool:
        """x in the set, up to tol: some xi with G xi = x - c, A xi = b, |xi| <= 1 + tol (an LP
        feasibility problem; for b = 0 this is x in c + (1 + tol)(S - c))."""
        x = finite_array(x, "point", (self.dim,))
        model = new_model(np.zeros(self.num_generators), np.vstack([self.G, self.A]),
                          np.r_[x - self.c, self.b], np.r_[x - self.c, self.b],
                          np.full(self.num_generators, -1.0 - tol), np.full(self.num_generators, 1.0 + tol),
                          where="constrained zonotope membership LP")
        res = solve_model(model)
        if res.status == "infeasible":
            return False
        if not res.optimal:
            raise SolverError(f"constrained zonotope membership LP: {res.status}", status=res.status)
        return True

    def interval_hull(self) -> Box:
        """The tight interval hull by support LPs on one model (only the cost changes): n LPs
        when b = 0 (symmetry about c), else 2n. Every bound is certified by LP duality
        (h(l) <= l^T c + ||G^T l - A^T y||_1 + y^T b for any y; y = the solver's row duals), so
        the box contains the set exactly, not merely up to the solver's tolerance."""
        cached = self._cache.get("hull")
        if cached is not None:
            return cached
        n = self.dim
        if self.num_constraints == 0:
            r = np.abs(self.G).sum(axis=1)
            hull = Box(self.c - r, self.c + r)
        else:
            lp = self.factor_lp()
            hi = np.array([lp.certified_max(self.G[i]) for i in range(n)])
            if self.is_centered:
                lo = -hi
            else:
                lo = -np.array([lp.certified_max(-self.G[i]) for i in range(n)])
            hull = Box(self.c + lo, self.c + hi)
        self._cache["hull"] = hull
        return hull

    def lifted_pinv_rows(self) -> np.ndarray | None:
        """Gamma0 = [G; A]^+ [I_n; 0] (p x n), or None if [G; A] is not of full row rank.

        Fast path: M^+ E = M^T (M M^T)^{-1} E by a Cholesky factor of the Gram matrix, with one
        step of iterative refinement; accepted only if M Gamma0 = E holds to PINV_RESIDUAL (the
        difference's proof needs G Gamma0 = I and A Gamma0 = 0). Otherwise the pivoted QR
        M^T P = Q R gives M^+ = Q R^{-T} P^T (backward stable, reveals the rank). Cached."""
        if "gamma0" in self._cache:
            return self._cache["gamma0"]
        n, p, nc = self.dim, self.num_generators, self.num_constraints
        gamma0 = None
        if p >= n + nc:
            M = np.vstack([self.G, self.A])
            E = np.zeros((n + nc, n))
            E[np.arange(n), np.arange(n)] = 1.0
            gamma0 = _pinv_cholesky(M, E)
            if gamma0 is None:
                gamma0 = _pinv_qr(M, E)
        self._cache["gamma0"] = gamma0
        return gamma0

    def inscribed_radius(self, x: np.ndarray | None = None) -> float:
        """A certified rho with x + rho B_n inside the set (after Vinod et al.;
        docs/operators.md#cz-inscribed-radius):

        with Gamma0 = [G; A]^+ [I_n; 0] and xi0 = [G; A]^+ [x - c; b] (so G xi0 = x - c and
        A xi0 = b), any y with ||y||_inf <= rho gives xi = xi0 + Gamma0 y with G xi = x + y - c,
        A xi = b and |xi_i| <= |xi0_i| + rho ||row_i(Gamma0)||_1 <= 1 when
        rho = min_i (1 - |xi0_i|) / ||row_i(Gamma0)||_1. At x = c with b = 0 this is the
        closed form 1/||Gamma0||_inf. 0 if [G; A] is rank deficient or x is too far out."""
        gamma0 = self.lifted_pinv_rows()
        if gamma0 is None:
            return 0.0
        x = self.c if x is None else np.asarray(x, float)
        rows = np.abs(gamma0).sum(axis=1)
        if not np.any(x != self.c) and self.is_centered:
            return float(1.0 / rows.max())
        if self.is_centered:
            xi0 = gamma0 @ (x - self.c)  # = [G; A]^+ [x - c; 0]
        else:
            xi0 = min_norm_solve(np.vstack([self.G, self.A]), np.r_[x - self.c, self.b][:, None])
            if xi0 is None:
                return 0.0
            xi0 = xi0[:, 0]
        slack = 1.0 - np.abs(xi0)
        if slack.min() <= 0:
            return 0.0
        with np.errstate(divide="ignore"):
            return float(np.min(np.where(rows > 0, slack / rows, np.inf)))

    def encoding(self) -> LinearEncoding:
        """Ex = [I; 0], El = [-G; A], e = [c; b], and the factor bounds |lam| <= s (gauge s)."""
        n, p, nc = self.dim, self.num_generators, self.num_constraints
        return LinearEncoding(Ex=np.vstack([np.eye(n), np.zeros((nc, n))]), El=np.vstack([-self.G, self.A]),
                              e=np.r_[self.c, self.b], Px=np.zeros((2 * p, n)),
                              Pl=np.vstack([np.eye(p), -np.eye(p)]), p0=np.zeros(2 * p), p1=np.ones(2 * p))


def _residual_ok(M: np.ndarray, X: np.ndarray, E: np.ndarray) -> bool:
    """M X = E up to PINV_RESIDUAL relative to |M| |X| (entrywise)."""
    return bool(np.all(np.abs(M @ X - E) <= PINV_RESIDUAL * (1.0 + np.abs(M) @ np.abs(X))))


def _pinv_cholesky(M: np.ndarray, E: np.ndarray) -> np.ndarray | None:
    """M^+ E for full-row-rank M by the normal equations (see ``lifted_pinv_rows``)."""
    try:
        factor = scipy.linalg.cho_factor(M @ M.T, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return None
    d = np.abs(np.diag(factor[0]))
    if d.min() <= GRAM_TOL * d.max():
        return None
    X = M.T @ scipy.linalg.cho_solve(factor, E, check_finite=False)
    X += M.T @ scipy.linalg.cho_solve(factor, E - M @ X, check_finite=False)
    return X if _residual_ok(M, X, E) else None


def min_norm_solve(M: np.ndarray, R: np.ndarray) -> np.ndarray | None:
    """The least-norm X with M X = R (M of full row rank): Cholesky route, QR fallback."""
    X = _pinv_cholesky(M, R)
    return _pinv_qr(M, R) if X is None else X


def optimized_gamma(cz: ConstrainedZonotope, gamma0: np.ndarray) -> np.ndarray:
    """A Gamma with G Gamma = I, A Gamma = 0 chosen by LP (docs/operators.md#cz-difference;
    [P] Remark 3: other generalized inverses trade computation for accuracy), instead of the
    least-norm Gamma0 = [G; A]^+ [I; 0]:

    1. min t s.t. [G; A] Gamma = [I; 0], sum_j |Gamma_ij| <= t (the largest certified inscribed box
       1/t, and the smallest worst-case shrink of a factor by any w_bar);
    2. with that row bound (times 1 + GAMMA_SLACK), min sum_i v_i sum_j |Gamma_ij| (the total shrink,
       v_i = the length of generator i, as in the weighted LP of docs/operators.md#cz-difference).

    Gamma = Gamma+ - Gamma- with Gamma+-, >= 0. The LP's point is then moved onto
    [G; A] Gamma = [I; 0] exactly (to rounding) by the least-norm correction, so the difference stays
    sound whatever the LP's tolerance. Falls back to Gamma0 if the result is not better, or if
    an LP fails its residual check (an ill-conditioned [G; A])."""
    n, p, nc = cz.dim, cz.num_generators, cz.num_constraints
    M = np.vstack([cz.G, cz.A])
    E = np.zeros((n + nc, n))
    E[np.arange(n), np.arange(n)] = 1.0
    nv = 2 * p * n + 1
    # Gamma+ in columns [0, pn), Gamma- in [pn, 2pn) (column-major blocks per state j), then t
    A_eq = np.zeros(((n + nc) * n, nv))
    for j in range(n):
        A_eq[j * (n + nc):(j + 1) * (n + nc), j * p:(j + 1) * p] = M
        A_eq[j * (n + nc):(j + 1) * (n + nc), p * n + j * p:p * n + (j + 1) * p] = -M
    b_eq = E.T.ravel()
    rowsum = np.zeros((p, nv))
    for j in range(n):
        rowsum[np.arange(p), j * p + np.arange(p)] = 1.0
        rowsum[np.arange(p), p * n + j * p + np.arange(p)] = 1.0
    rowsum[:, -1] = -1.0
    cost = np.zeros(nv)
    cost[-1] = 1.0
    try:
        first = solve_lp(cost, rowsum, np.zeros(p), A_eq, b_eq, lb=0.0, ub=np.inf, where="CZ Gamma LP (max row)")
    except SolverError:  # an ill-conditioned [G; A]: the closed form is the safe answer
        return gamma0
    if not first.optimal:
        return gamma0
    t_star = float(first.x[-1]) * (1.0 + GAMMA_SLACK)
    v = np.linalg.norm(cz.G, axis=0)
    v = v / v.max() if v.max() > 0 else np.ones(p)
    cost2 = np.r_[np.tile(v, 2 * n), 0.0]
    try:
        second = solve_lp(cost2, rowsum, np.zeros(p), A_eq, b_eq, lb=0.0,
                          ub=np.r_[np.full(nv - 1, np.inf), t_star], where="CZ Gamma LP (total shrink)")
    except SolverError:
        second = first
    x = second.x if second.optimal else first.x
    gamma = (x[:p * n] - x[p * n:2 * p * n]).reshape(n, p).T
    correction = min_norm_solve(M, E - M @ gamma)
    if correction is None:
        return gamma0
    gamma = gamma + correction
    if not _residual_ok(M, gamma, E):
        return gamma0
    return gamma if np.abs(gamma).sum(axis=1).max() <= np.abs(gamma0).sum(axis=1).max() else gamma0


def _pinv_qr(M: np.ndarray, E: np.ndarray) -> np.ndarray | None:
    """M^+ E by the pivoted QR of M^T (M^+ = Q R^{-T} P^T), with one step of iterative
    refinement; None if M is rank deficient (RANK_TOL)."""
    Q, R, perm = scipy.linalg.qr(M.T, mode="economic", pivoting=True, check_finite=False)
    diag = np.abs(np.diag(R))
    if not diag.size or diag[-1] <= RANK_TOL * diag[0]:
        return None

    def apply(rhs: np.ndarray) -> np.ndarray:
        return Q @ scipy.linalg.solve_triangular(R, rhs[perm], trans="T", check_finite=False)

    X = apply(E)
    return X + apply(E - M @ X)


class FactorLP:
    """max g^T xi s.t. A xi = b, -1 <= xi <= 1 on one persistent HiGHS model: only the cost
    changes between calls, so every solve starts from the previous optimal basis."""

    def __init__(self, cz: ConstrainedZonotope) -> None:
        p = cz.num_generators
        self.A, self.b = cz.A, cz.b
        self.model = new_model(np.zeros(p), cz.A, cz.b, cz.b, -np.ones(p), np.ones(p),
                               where="constrained zonotope support LP")
        # only the cost changes: the last optimal basis stays primal feasible
        self.model.h.setOptionValue("simplex_strategy", PRIMAL_SIMPLEX)

    def _solve(self, g: np.ndarray, allow_infeasible: bool = False) -> tuple[LPResult, float] | None:
        """Solve max g^T xi with the cost scaled to unit max-norm (HiGHS's tolerances are
        absolute: a 1e-5 small set would otherwise look dual feasible from the start).
        Returns the result and the scale."""
        g = np.asarray(g, float)
        scale = float(np.abs(g).max()) if g.size else 0.0
        scale = scale if scale > 0 else 1.0
        self.model.set_cost(-g / scale)
        res = solve_model(self.model)
        if res.status == "infeasible" and allow_infeasible:
            return None
        if not res.optimal:
            raise SolverError(f"constrained zonotope support LP: {res.status} (empty set?)", status=res.status)
        return res, scale

    def maximize(self, g: np.ndarray, allow_infeasible: bool = False) -> np.ndarray | None:
        """The optimal factors xi (a vertex of the factor polytope)."""
        out = self._solve(g, allow_infeasible)
        return None if out is None else np.clip(out[0].x, -1.0, 1.0)

    def certified_max(self, g: np.ndarray) -> float:
        """An upper bound on max g^T xi that holds exactly: with the row duals y of the solve,
        g^T xi = (g - A^T y)^T xi + y^T b <= ||g - A^T y||_1 + y^T b for every feasible xi."""
        g = np.asarray(g, float)
        res, scale = self._solve(g)
        y = -np.asarray(self.model.h.getSolution().row_dual, float) * scale
        bound = float(np.abs(g - self.A.T @ y).sum() + y @ self.b)
        primal = float(g @ res.x)
        # HiGHS' sign convention gives the tight certificate; any y gives a valid bound
        best = max(bound, primal)
        return best + HULL_SLACK * (abs(best) + float(np.abs(g).sum()))


# ---------------------------------------------------------------------------------------------
# The controller LP of eq. (15) on a CZ target
# ---------------------------------------------------------------------------------------------


class CZStepSolver:
    """``StepSolver`` for a CZ target <c, G, A, b> and the objectives "inf" / "tracking":

        min t  s.t.  (G lam - M u) / d = (y - c) / d     (n rows: x+ = y + M u = c + G lam)
                     A lam = b                          (rows scaled to unit max-norm)
                     -t <= u_i - ref_i <= t,  u in the input box,  -1 <= lam <= 1.

    The factor bounds are column bounds, so the LP has n + nc + 2m rows (the generic encoding
    needs 2q more rows for |lam| <= s). The dynamics rows are divided by the target's hull
    radius d (``setreps.controller_rows.TargetFrame``), so that HiGHS's absolute tolerance is
    relative to the set's size (thin sets); the objective rows are ``inf_norm_rows``.
    Every returned input is checked on the exact data, by the compiled path of
    ``HighsModel.solve_warm`` on these rows or here; a point that misses them is repaired
    (``_repaired``: HiGHS's basis polished in double precision, else HiGHS from scratch at
    REPAIR_TOL), else the generic LP answers (its own checks), else SolverError. ``gauge`` (only needed when no input exists) goes to the
    generic LP of ``setreps.tracking_lp``, built on first use. The reported gauge is max |lam|,
    an upper bound of the target's gauge at x+."""

    def __init__(self, target: ConstrainedZonotope, input_box: Box, objective: str, u_nominal: np.ndarray,
                 hull: Box) -> None:
        if objective not in ("inf", "tracking"):
            raise StudyFileError(f"CZStepSolver handles the objectives 'inf' and 'tracking', not {objective!r}")
        self.target, self.input_box, self.objective = target, input_box, objective
        self.u_nominal = np.asarray(u_nominal, float)
        n, q, nc, m = target.dim, target.num_generators, target.num_constraints, input_box.dim
        self.n, self.q, self.nc, self.m = n, q, nc, m
        self.hull = hull
        frame = TargetFrame.of(target.c, hull.radius)
        self.d = frame.d
        constraints = normalize_rows(target.A, target.b)
        self.w = constraints.width
        self.iu, self.il, self.it = slice(0, m), slice(m, m + q), m + q  # u, lam, t
        nv = m + q + 1
        rows = n + nc + 2 * m
        A = np.zeros((rows, nv))
        A[:n, self.il] = frame.generators(target.G)
        A[n:n + nc, self.il] = constraints.matrix
        lo, hi = np.zeros(rows), np.zeros(rows)
        lo[n:n + nc] = hi[n:n + nc] = constraints.rhs
        A[n + nc:], lo[n + nc:], hi[n + nc:] = inf_norm_rows(reference_input(objective, self.u_nominal, m), self.it, nv)
        cost = np.zeros(nv)
        cost[self.it] = 1.0
        lb = np.r_[input_box.lo, -np.ones(q), 0.0]
        ub = np.r_[input_box.hi, np.ones(q), np.inf]
        self.model = new_model(cost, A, lo, hi, lb, ub, where="CZ controller LP")
        self._lp = NextStateLP(self.model, n, m, frame)
        self._generic: StepSolver | None = None
        self._s_max = 1.0

    @property
    def dense_counts(self) -> Counter[str]:
        """Outcomes of the compiled dual simplex over this solver's LPs (``HighsModel.solve_warm``)."""
        return self.model.dense_counts

    def _violation(self, v: np.ndarray, y: np.ndarray, M: np.ndarray) -> float:
        u, lam = v[self.iu], v[self.il]
        t = self.target
        viol = float(np.max(np.abs(t.G @ lam - M @ u - (y - t.c)) / self.d))
        if self.nc:
            viol = max(viol, float(np.max(np.abs(t.A @ lam - t.b) / self.w)))
        viol = max(viol, float(np.max(np.abs(lam))) - self._s_max if self.q else 0.0,
                   float(np.max(self.input_box.lo - u)), float(np.max(u - self.input_box.hi)))
        return viol

    def solve(self, y: np.ndarray, M: np.ndarray) -> StepSolution | None:
        y, M = np.asarray(y, float), np.asarray(M, float)
        res = self._lp.solve(y, M)
        if res.status == "infeasible":
            return None
        if not res.optimal:
            raise SolverError(f"CZ controller LP: {res.status}", status=res.status)
        v = res.x
        if not res.certified and self._violation(v, y, M) > FEASIBILITY_TOL:
            repaired = self._repaired(y, M)
            if repaired is None:
                return self._generic_solver().solve_scaled(y, M, self._s_max)
            v = repaired
        return StepSolution(v[self.iu].copy(), float(np.abs(v[self.il]).max()) if self.q else 0.0)

    def _repaired(self, y: np.ndarray, M: np.ndarray) -> np.ndarray | None:
        """A point within FEASIBILITY_TOL where HiGHS's missed it (thin targets make the next
        state very sensitive to u): HiGHS's basis polished in double precision, else HiGHS
        again from scratch at REPAIR_TOL; None if neither point passes."""
        polished = self.model.polish()
        if polished is not None and self._violation(polished, y, M) <= FEASIBILITY_TOL:
            return polished
        h = self.model.h
        h.clearSolver()
        try:
            with options(h, {key: REPAIR_TOL for key in TOLERANCES}):
                res = self.model.solve_warm(None, compiled=False)
        except SolverError:
            return None
        finally:
            h.clearSolver()
        if not res.optimal or self._violation(res.x, y, M) > FEASIBILITY_TOL:
            return None
        return res.x

    def _generic_solver(self) -> StepSolver:
        """The generic LP of ``setreps.tracking_lp`` on the target's encoding (gauge queries,
        and the last resort of ``solve``: its own checks and polish), built on first use."""
        if self._generic is None:
            from setreps.tracking_lp import LinearStepSolver

            self._generic = LinearStepSolver(self.target.encoding(), self.input_box, self.objective,
                                             self.u_nominal, center=self.hull.center, scale=self.hull.radius)
        return self._generic

    def gauge(self, y: np.ndarray, M: np.ndarray) -> float:
        return self._generic_solver().gauge(y, M)

    def solve_scaled(self, y: np.ndarray, M: np.ndarray, s_max: float) -> StepSolution | None:
        """As ``solve`` with |lam| <= s_max (the target scaled by s_max about c when b = 0)."""
        self.model.set_col_bounds(self.il, np.full(self.q, -s_max), np.full(self.q, s_max))
        self._s_max = s_max
        try:
            return self.solve(y, M)
        finally:
            self.model.set_col_bounds(self.il, -np.ones(self.q), np.ones(self.q))
            self._s_max = 1.0


# ---------------------------------------------------------------------------------------------
# The per-step machinery of Algorithm 1 (what depends only on Lambda_{k+1} is built once)
# ---------------------------------------------------------------------------------------------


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
        first = new_model(costs[0][0], self.rows_exact, rl, ru, -np.ones(q), np.ones(q),
                          where="constrained zonotope hull LP") if n else None
        self.models = [[first if (i, j) == (0, 0) else first.with_cost(cost) for j, cost in enumerate(row)]
                       for i, row in enumerate(costs)]
        self.symmetric = symmetric
        self._rows = self.nc + np.arange(n)
        self._cols = np.arange(q)
        self._starts: dict[HighsModel, object] = {}  # each model's last optimal basis

    def radii(self, ub: np.ndarray, r: np.ndarray, need_hull: bool = True):
        """For S = {C y : A_eq y = b, |C y| <= r, |y| <= ub}: (lo, hi, reach), where lo, hi are
        the LP values of min/max of each coordinate (the hull, for ``size``) and reach_i is a
        certified upper bound of max |x_i| over S (LP duality with the exact arrays), computed
        only where the LP value stays below r_i (elsewhere reach_i = r_i). None if S is empty.

        Without ``need_hull``, a coordinate whose outer bound (|C| ub)_i (the constraints
        ignored) is at most r_i gets reach_i = that bound and no LP (lo_i = hi_i = nan)."""
        lo, hi, reach = np.full(self.n, np.nan), np.full(self.n, np.nan), r.astype(float).copy()
        cheap = np.abs(self.C) @ ub
        first: HighsModel | None = None
        for i, models in enumerate(self.models):
            if not need_hull and cheap[i] <= r[i]:
                reach[i] = cheap[i]
                continue
            vals, bounds = [], []
            for sign, model in zip(self.signs, models):
                model.set_col_bounds(self._cols, -ub, ub)
                model.set_row_bounds(self._rows, -r, r)
                # from the model's own last basis (only bounds changed: still dual feasible);
                # on its first solve, from its dual feasible slack basis (the compiled path),
                # else from the first model's of this call (same rows and bounds, another
                # objective: primal feasible, for HiGHS) instead of a cold start
                start = self._starts.get(model)
                if start is None:
                    start = model.slack_basis()
                if start is None and first is not None:
                    start = self._starts[first]
                res = solve_model(model, start, want_basis=True)
                if res.status == "infeasible":
                    return None
                if not res.optimal:
                    raise SolverError(f"constrained zonotope hull LP: {res.status}", status=res.status)
                self._starts[model] = res.basis
                first = model if first is None else first
                val = -res.objective * self.cost_scale[i]
                vals.append(val)
                if val < r[i] * (1.0 - ACTIVE_TOL):
                    bounds.append(self._certificate(model, res, sign * self.C[i], ub, r, self.cost_scale[i]))
                else:
                    bounds.append(np.inf)
            hi[i] = vals[0]
            lo[i] = -vals[0] if self.symmetric else -vals[1]
            reach[i] = min(r[i], max(bounds))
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


# ---------------------------------------------------------------------------------------------
# The backend
# ---------------------------------------------------------------------------------------------

SIZES = ("hull_product", "inscribed")
#: "auto" reduction budgets: max(AUTO_GENERATORS, AUTO_GENERATORS_PER_DIM n) generators and
#: max(AUTO_CONSTRAINTS, AUTO_CONSTRAINTS_PER_DIM n) constraints (on the Dubins study, n = 3,
#: 200 / 60 keep 0.93 of the unreduced Lambda_0's inscribed radius at 0.4 of its time).
AUTO_GENERATORS, AUTO_GENERATORS_PER_DIM = 200, 25
AUTO_CONSTRAINTS, AUTO_CONSTRAINTS_PER_DIM = 60, 8


def auto_budgets(n: int) -> tuple[int, int]:
    """The "auto" (max_generators, max_constraints) of a CZ in R^n: bounded complexity, so the
    memory and the per-step LPs stay bounded on any horizon."""
    return max(AUTO_GENERATORS, AUTO_GENERATORS_PER_DIM * n), max(AUTO_CONSTRAINTS, AUTO_CONSTRAINTS_PER_DIM * n)
GAMMAS = ("pinv", "lp")


class ConstrainedZonotopeBackend(SetBackend[ConstrainedZonotope]):
    """Constrained zonotopes: closed-form inner difference, exact intersection, inner reduction.

    Options:
    - ``size``: "hull_product" ([P] Section V-A) or "inscribed" (1/||[G; A]^+ [I; 0]||_inf).
    - ``size_offsets``: per-coordinate offsets added to the hull widths ("hull_product"),
      e.g. [0, 0, 3] for Dubins; None = zeros.
    - ``max_generators``, ``max_constraints``: reduction budgets: a number, "auto" (the
      default: ``auto_budgets`` of the dimension) or "none" (no reduction: the paper's variant,
      whose complexity grows every step without bound; None means the same).
    - ``reduction``: the inner methods, applied in order, e.g. "eliminate+merge" (see
      ``setreps_backends.cz_reduction.METHODS``).
    - ``remove_redundant``: exact redundancy removal in ``reduce`` (does not change the set).
    - ``headroom``: when the constraints exceed their budget they are cut to
      (1 - headroom) * max_constraints (the elimination LPs are then paid every few steps).
    - ``gamma``: "pinv" (the closed form [G; A]^+ [I; 0]) or "lp" (``optimized_gamma``: two LPs
      per step with 2 p n variables; for reduced sets).
    """

    name = "constrained_zonotope"
    description = ("constrained zonotopes <c, G, A, b>: closed-form inner difference (Yang et al. 2022), "
                   "exact box intersection, inner reduction")
    tags = {
        "from_box": Tag.EXACT,
        "pontryagin_difference": Tag.INNER,
        "affine_map": Tag.EXACT,
        "minkowski_sum": Tag.EXACT,
        # exact generalized intersection with the box shrunk by the centre offset (Lemma 2)
        "intersect_box": Tag.INNER,
        "reduce": Tag.INNER,
        # the composition's set, by LP models shared between the candidates of a step
        "candidate": Tag.EXACT,
    }
    options = {"size": "hull_product", "size_offsets": None, "max_generators": "auto",
               "max_constraints": "auto", "reduction": "eliminate_private+sum", "remove_redundant": True,
               "headroom": 0.25, "gamma": "pinv"}

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        from .cz_reduction import parse_methods

        p = self.params
        if p["size"] not in SIZES:
            raise StudyFileError(f"constrained_zonotope size {p['size']!r}: expected one of {SIZES}")
        if p["size_offsets"] is not None:
            off = np.asarray(p["size_offsets"], dtype=float)
            if off.ndim != 1 or not np.all(np.isfinite(off)) or np.any(off < 0):
                raise StudyFileError(f"constrained_zonotope size_offsets must be non-negative numbers, "
                                     f"got {p['size_offsets']!r}")
        for key in ("max_generators", "max_constraints"):
            v = p[key]
            if v is not None and v not in ("auto", "none") and (
                    isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0):
                raise StudyFileError(f"constrained_zonotope {key} must be a non-negative integer, 'auto' or "
                                     f"'none', got {v!r}")
        self.methods = parse_methods(p["reduction"])
        if p["gamma"] not in GAMMAS:
            raise StudyFileError(f"constrained_zonotope gamma {p['gamma']!r}: expected one of {GAMMAS}")
        if not 0.0 <= float(p["headroom"]) < 1.0:
            raise StudyFileError(f"constrained_zonotope headroom must lie in [0, 1), got {p['headroom']!r}")

    # -- recursion operators -------------------------------------------------------------------
    def from_box(self, box: Box) -> ConstrainedZonotope:
        return ConstrainedZonotope(box.center, np.diag(box.radius))

    def difference(self, minuend: ConstrainedZonotope) -> "VinodDifference":
        """S minus [[-w_bar, w_bar]] by ``VinodDifference`` (Gamma0 computed once here)."""
        gamma0 = minuend.lifted_pinv_rows()
        if gamma0 is not None and self.params["gamma"] == "lp":
            gamma0 = optimized_gamma(minuend, gamma0)
        return VinodDifference(minuend, gamma0)

    def affine_map(self, s: ConstrainedZonotope, M: np.ndarray, t: np.ndarray) -> ConstrainedZonotope:
        return s.affine_map(M, t)

    def minkowski_sum(self, s: ConstrainedZonotope, center: np.ndarray, generators: np.ndarray) -> ConstrainedZonotope:
        return s.minkowski_sum(center, generators)

    def intersect_box(self, s: ConstrainedZonotope, box: Box, *, final: bool = False) -> ConstrainedZonotope | None:
        """s intersected with the box, exactly, after shrinking the box to be centred at s.c
        (``_intersect``), with the hull LPs of a model built for s."""
        return self._intersect(s, box, _own_hull(s))

    def candidate(self, difference: StepDifference[ConstrainedZonotope], w_bar: np.ndarray, A_inv: np.ndarray,
                  t: np.ndarray, input_generators: np.ndarray, box: Box, *,
                  final: bool = False) -> tuple[ConstrainedZonotope, ConstrainedZonotope] | tuple[None, None]:
        """eq. (13) for one candidate, as the composition computes it (Phi = ``difference(w_bar)``,
        the exact affine map and sum, ``_intersect``), but with the hull LPs of the step's
        persistent models (``_StepContext``), which see only bound changes from one candidate
        to the next: the candidate set is {c' + A_k^{-1} G xi' + G_u0 v : A xi' = b, |xi'| <= d,
        |v| <= s_u}, with d the difference's column scaling and G_u = G_u0 diag(s_u) the input
        generators (G_u0 those of the step's first candidate). Where the step's models do not
        apply (another A_k^{-1}, input generators not a scaling of G_u0), a model built for the
        candidate set; for a difference not made by this backend, the default composition."""
        if not isinstance(difference, VinodDifference) or difference.ctx is None:
            return super().candidate(difference, w_bar, A_inv, t, input_generators, box, final=final)
        scaled = difference.scaled(w_bar)
        if scaled is None:
            return None, None
        phi, d = scaled
        pre = phi.affine_map(A_inv, t).minkowski_sum(np.zeros(phi.dim), input_generators)
        ctx = difference.ctx
        M, Gz = np.asarray(A_inv, float), np.asarray(input_generators, float)

        def hull(r: np.ndarray, need_hull: bool) -> tuple | None:
            shared = ctx.hull_models(M, Gz)
            if shared is None:
                return _own_hull(pre)(r, need_hull)
            models, scale = shared
            return models.radii(np.r_[d, scale], r, need_hull)

        rset = self._intersect(pre, box, hull)
        if rset is None:
            return None, None
        return rset, phi

    def _intersect(self, s: ConstrainedZonotope, box: Box,
                   hull: Callable[[np.ndarray, bool], tuple | None]) -> ConstrainedZonotope | None:
        """s intersected with the box, exactly, after shrinking the box to be centred at s.c.

        The offset o = |s.c - center(box)| left by A_k^{-1} (about 1e-16) is removed by Lemma 2:
        s.c + [[-(r - o), r - o]] is inside the box. ``hull(r, need_hull)`` gives the hull of
        the result by LPs (``_HullModels.radii``: n by symmetry) with every face present; the
        faces it stays away from are redundant and are left out of the representation (exact).
        The faces it reaches are added by eq. (13) of Scott et al. 2016 (one factor and one
        equality each, right-hand side 0). The LP hull is kept for ``size``. Without the
        hull_product size only the coordinates that the outer bound |G| 1 does not show inside
        the box get an LP. Once the offset exceeds RECENTRE_AT the result is recentred at the
        box's centre x~_k (``ConstrainedZonotope.recentred``, inner), so that the offset,
        amplified by A_k^{-1} at every step, never compounds along the chain."""
        offset = np.abs(s.c - box.center)
        if offset.max() > CENTER_TOL * (1.0 + np.abs(s.c).max()):
            raise ContractError(f"intersect_box needs a box centred at the set's centre; they differ by "
                                f"{offset.max():.3g}")
        r = box.radius - offset
        if (r <= 0).any():
            return None
        need_hull = self.params["size"] == "hull_product"
        bounds = hull(r, need_hull)
        if bounds is None:
            return None
        lo, hi, reach = bounds
        rows = np.flatnonzero(reach >= r)
        out = s.intersect_coordinates(rows, r[rows])
        if need_hull:
            out._cache["hull_estimate"] = (np.minimum(lo, 0.0), np.maximum(hi, 0.0))
        if offset.max() > RECENTRE_AT * (1.0 + np.abs(s.c).max()):
            return out.recentred(box.center)
        return out

    def reduce(self, s: ConstrainedZonotope) -> ConstrainedZonotope:
        from .cz_reduction import reduce_cz

        max_generators, max_constraints = self.budgets(s.dim)
        return reduce_cz(s, self.methods, max_generators, max_constraints,
                         remove_redundant=bool(self.params["remove_redundant"]),
                         headroom=float(self.params["headroom"]))

    def budgets(self, n: int) -> tuple[int | None, int | None]:
        """(max_generators, max_constraints) for sets in R^n: the options resolved ("auto":
        ``auto_budgets``; "none" or None: no reduction)."""
        auto = auto_budgets(n)
        out = []
        for key, default in zip(("max_generators", "max_constraints"), auto):
            v = self.params[key]
            out.append(default if v == "auto" else None if v in (None, "none") else int(v))
        return out[0], out[1]

    def size(self, s: ConstrainedZonotope) -> float:
        """size~ of Algorithm 1: the inscribed radius, or the product of the hull widths (plus
        ``size_offsets``). The widths are the set's own interval hull about c: the LP values
        that ``_intersect`` kept with the set (``hull_estimate``, a cache of the value like
        ``hull``), else the certified ``interval_hull``."""
        if self.params["size"] == "inscribed":
            return s.inscribed_radius()
        est = s._cache.get("hull_estimate")
        if est is None:
            hull = s.interval_hull()
            lo, hi = hull.lo - s.c, hull.hi - s.c
        else:
            lo, hi = est
        widths = hi - lo
        off = self.params["size_offsets"]
        if off is not None:
            off = np.asarray(off, float)
            if off.shape != widths.shape:
                raise ShapeError(f"size_offsets has {off.size} entries for a set in R^{widths.size}")
            widths = widths + off
        return float(np.prod(widths))

    # -- geometry ------------------------------------------------------------------------------
    def contains(self, s: ConstrainedZonotope, x: np.ndarray, tol: float = 1e-9) -> bool:
        return s.contains(x, tol)

    def interval_hull(self, s: ConstrainedZonotope) -> Box:
        return s.interval_hull()

    def inscribed_radius(self, s: ConstrainedZonotope, x: np.ndarray) -> float:
        return s.inscribed_radius(x)

    def complexity(self, s: ConstrainedZonotope) -> dict[str, int]:
        return {"generators": s.num_generators, "constraints": s.num_constraints}

    def project(self, s: ConstrainedZonotope, dims: tuple[int, int]) -> np.ndarray:
        return project(s, dims)

    def sample(self, s: ConstrainedZonotope, rng: np.random.Generator, count: int) -> np.ndarray:
        return sample(s, rng, count)

    def center(self, s: ConstrainedZonotope) -> np.ndarray:
        return s.c

    def to_arrays(self, s: ConstrainedZonotope) -> dict[str, np.ndarray]:
        return {"c": s.c, "G": s.G, "A": s.A, "b": s.b}

    def from_arrays(self, arrays: Mapping[str, np.ndarray]) -> ConstrainedZonotope:
        try:
            return ConstrainedZonotope(arrays["c"], arrays["G"], arrays["A"], arrays["b"])
        except KeyError as exc:
            raise ShapeError(f"constrained zonotope arrays need 'c', 'G', 'A' and 'b', missing {exc}") from None

    def linear_encoding(self, s: ConstrainedZonotope) -> LinearEncoding:
        return s.encoding()

    def step_solver(self, target: ConstrainedZonotope, input_box: Box, objective: str,
                    u_nominal: np.ndarray) -> StepSolver:
        """``CZStepSolver`` (factor bounds as column bounds) for "inf" and "tracking"; the generic
        LP of ``setreps.tracking_lp`` for "interior" (its objective is the gauge)."""
        if objective in ("inf", "tracking"):
            return CZStepSolver(target, input_box, objective, u_nominal, self.interval_hull(target))
        return super().step_solver(target, input_box, objective, u_nominal)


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
    if not np.allclose(Gz, Gz0 * s, rtol=1e-13, atol=0.0) or np.any(s < 0):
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


# ---------------------------------------------------------------------------------------------
# Projection and sampling (support LPs on one persistent model)
# ---------------------------------------------------------------------------------------------


def project(s: ConstrainedZonotope, dims: tuple[int, int]) -> np.ndarray:
    """The projection on ``dims`` as a counter-clockwise polygon, inside the true projection and
    within PROJECTION_TOL times its size of it (Hausdorff distance; with a tiny tolerance this
    is exact vertex enumeration of the projection).

    Support points in PROJECTION_DIRECTIONS directions sorted by angle (each LP starts from its
    neighbour's optimal basis); then, for each edge of their hull, the support point along the
    edge's outward normal: if nothing lies beyond the edge by more than the tolerance, the edge
    is final, else the new point splits it. Every vertex is the projection of a point of the
    set (an LP solution), so the polygon is inner; the edge test bounds the gap. At most
    MAX_PROJECTION_LPS support LPs (then the polygon is still inner)."""
    idx = list(dims)
    Gp, cp = s.G[idx], s.c[idx]
    lp = s.factor_lp() if s.num_constraints else None

    def point(l2: np.ndarray) -> np.ndarray:
        if lp is None:
            return cp + Gp @ np.sign(Gp.T @ l2)
        return cp + Gp @ lp.maximize(Gp.T @ l2)

    angles = np.linspace(0, 2 * np.pi, PROJECTION_DIRECTIONS, endpoint=False)
    pts = [point(np.array([np.cos(a), np.sin(a)])) for a in angles]
    scale = max(1e-300, float(np.abs(np.array(pts) - cp).max()))
    done: set[tuple] = set()
    lps = len(pts)
    while True:
        poly = polygon_of_points(np.array(pts))
        if len(poly) < 3:
            return poly
        new = False
        for a, b in zip(poly, np.roll(poly, -1, axis=0)):
            key = (tuple(np.round(a / scale, 12)), tuple(np.round(b / scale, 12)))
            if key in done:
                continue
            e = b - a
            nrm = np.array([e[1], -e[0]])  # outward for a counter-clockwise polygon
            if not np.any(nrm):
                continue
            nrm = nrm / np.linalg.norm(nrm)
            q = point(nrm)
            lps += 1
            if nrm @ (q - a) > PROJECTION_TOL * scale:
                pts.append(q)
                new = True
            else:
                done.add(key)
            if lps >= MAX_PROJECTION_LPS:
                return polygon_of_points(np.array(pts))
        if not new:
            return poly


def sample(s: ConstrainedZonotope, rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` points of the set: half support points in random directions (extreme points),
    half random convex combinations of those and the centre (in the set by convexity)."""
    if count <= 0:
        return np.zeros((0, s.dim))
    k_ext = max(1, count // 2)
    dirs = rng.normal(size=(k_ext, s.dim))
    if s.num_constraints == 0:
        xi = np.sign(dirs @ s.G)
    else:
        lp = s.factor_lp()
        xi = np.array([lp.maximize(s.G.T @ d) for d in dirs])
    if s.is_centered:
        xi = np.vstack([xi, np.zeros(s.num_generators)])  # the centre (xi = 0)
    k_mix = count - k_ext
    weights = rng.dirichlet(np.full(len(xi), 0.5), size=k_mix) if k_mix else np.zeros((0, len(xi)))
    lam = np.vstack([xi[:k_ext], weights @ xi])
    return s.c + lam @ s.G.T
