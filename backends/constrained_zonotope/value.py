"""The set value ``ConstrainedZonotope`` <c, G, A, b> (Scott et al. 2016): its exact
operations, the support / hull / membership LPs, the pseudo-inverse [G; A]^+ [I_n; 0] of the
difference (docs/operators.md#cz-difference) and the certified inscribed radius
(docs/operators.md#cz-inscribed-radius)."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg

from setreps.arrays import finite_array
from setreps.backend import LinearEncoding
from setreps.boxes import Box
from setreps.errors import ContractError, ShapeError, SolverError
from setreps.tolerances import needs_recentering

from .models import FactorLP, new_model, solve_model
from .pinv import PINV_RESIDUAL, min_norm_solve, pinv_cholesky, pinv_qr

class ConstrainedZonotope:
    """<c, G, A, b> = {c + G xi : A xi = b, ||xi||_inf <= 1} (Scott et al. 2016, Def. 1).

    An immutable value: c (n,), G (n, p), A (nc, p), b (nc,). ``A`` and ``b`` may be empty
    (nc = 0: a zonotope). The constructor validates every array with ``finite_array``.
    """

    __slots__ = ("c", "G", "A", "b", "_cache")
    c: np.ndarray
    G: np.ndarray
    A: np.ndarray
    b: np.ndarray
    #: lazily computed derived values ("hull", "hull_estimate", "gamma0"), set once each
    _cache: dict[str, Any]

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
        return self._mapped(M, t)

    def _mapped(self, M: np.ndarray, t: np.ndarray) -> "ConstrainedZonotope":
        """``affine_map`` of finite arrays of the right shapes (not checked)."""
        return ConstrainedZonotope._trusted(M @ self.c + t, M @ self.G, self.A, self.b)

    def minkowski_sum(self, center: np.ndarray, generators: np.ndarray) -> "ConstrainedZonotope":
        """<c, G, A, b> + <c_z, G_z> = <c + c_z, [G, G_z], [A, 0], b> (Scott et al. 2016, eq. (12), with a zonotope)."""
        cz = finite_array(center, "zonotope center", (self.dim,))
        Gz = finite_array(generators, "zonotope generators", (self.dim, None))
        return self._plus(cz, Gz)

    def _plus(self, cz: np.ndarray, Gz: np.ndarray) -> "ConstrainedZonotope":
        """``minkowski_sum`` of finite arrays of the right shapes (not checked)."""
        return self._mapped_plus(None, cz, Gz)

    def _mapped_plus(self, M: np.ndarray | None, t: np.ndarray, Gz: np.ndarray) -> "ConstrainedZonotope":
        """(M <c, G, A, b> + t) + <0, Gz> = <M c + t, [M G, Gz], [A, 0], b> (eqs. (11)-(12) of
        Scott et al. 2016; M None: the identity) of finite arrays of the right shapes (not
        checked), without the intermediate set."""
        p = self.num_generators
        G = np.empty((self.dim, p + Gz.shape[1]))
        if M is None:
            c = self.c + t
            G[:, :p] = self.G
        else:
            c = M @ self.c + t
            G[:, :p] = M @ self.G
        G[:, p:] = Gz
        A = np.zeros((self.num_constraints, G.shape[1]))
        A[:, :p] = self.A
        return ConstrainedZonotope._trusted(c, G, A, self.b)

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

    def recentered(self, x: np.ndarray) -> "ConstrainedZonotope | None":
        """An inner CZ of <c, G, A, 0> centred at x: <x, (1 - sigma) G, A, 0>, with
        sigma = ||eta||_inf for the least-norm eta with G eta = x - c, A eta = 0 (rounded up);
        None if no such eta exists or sigma >= 1.

        For A xi' = 0, ||xi'||_inf <= 1: x + (1 - sigma) G xi' = c + G (eta + (1 - sigma) xi'),
        where the factor satisfies A (.) = 0 and lies in the unit box. Needs b = 0 (the sets of
        the recursion: every intersection is about the centre)."""
        x = np.asarray(x, float)
        d = x - self.c
        if not needs_recentering(d, self.c):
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
        diag = np.arange(k)
        A[nc + diag, p + diag] = -np.asarray(radius, float)
        G = np.zeros((n, p + k))
        G[:, :p] = self.G
        return ConstrainedZonotope._trusted(self.c, G, A, np.concatenate([self.b, np.zeros(k)]))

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
            gamma0 = pinv_cholesky(M, E)
            if gamma0 is None:
                gamma0 = pinv_qr(M, E)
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
