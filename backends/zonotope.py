"""Zonotope backend: the paper's own set representation (Section IV-C).

- Minkowski difference by a box: Lemma 6, eq. (10), inner.
- Intersection with a co-centred box: Lemma 7 and the LP of eq. (12), inner.
- Order reduction, inner: CORA's 'sum' (what the paper used), a sign-aligned sum, and merging
  every short generator into its most aligned kept one.
- size~ = 1/||G^+||_inf (footnote 5): the radius of a max-norm ball about c inside Z.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from math import comb
from typing import Callable, Mapping

import numpy as np

from setreps.arrays import finite_array
from setreps.backend import LinearEncoding, SetBackend, StepDifference, Tag
from setreps.boxes import Box
from setreps.tolerances import CENTER_TOL, DEAD_GENERATOR, RANK_TOL, needs_recentering
from setreps.errors import ContractError, ShapeError, SolverError
from setreps.geometry import gauge, zonotope_polygon
from setreps.lp import WarmStartLP, solve_lp
from setreps.options import Option

from . import zonotope_kernels as kernels

#: Relative slack on the recentring shrink sigma of ``Zonotope.recentered`` (covers the rounding
#: of G^+ (x - c) and of the scaled generators).
RECENTER_SLACK = 1e-9
#: Primal and dual feasibility tolerance (eq. (11) in its O(1) scaled variables) for keeping
#: the previous optimal basis of the eq. (12) LP (``zonotope_kernels.eq11_basis_solution``).
BASIS_TOL = 1e-9
#: Largest C(p, n) for which ``volume`` evaluates the exact determinant sum.
MAX_VOLUME_SUBSETS = 200_000


@dataclass(frozen=True, eq=False)
class Zonotope:
    """Z = c + G B_p (Section II), with c (n,) and G (n, p)."""

    c: np.ndarray
    G: np.ndarray

    def __post_init__(self) -> None:
        c = finite_array(self.c, "zonotope center", (None,))
        G = finite_array(self.G, "zonotope generators", (c.size, None))
        object.__setattr__(self, "c", c)
        object.__setattr__(self, "G", G)

    @classmethod
    def _computed(cls, c: np.ndarray, G: np.ndarray) -> "Zonotope":
        """Wrap arrays computed by the operators below without re-validating them (the hot
        path of Algorithm 1); ``ZonotopeBackend.reduce`` validates each Lambda_k once."""
        z = object.__new__(cls)
        object.__setattr__(z, "c", c)
        object.__setattr__(z, "G", G)
        return z

    def validated(self) -> "Zonotope":
        """This zonotope with its arrays checked as the constructor checks them (``_computed``
        skips that); what it has cached (G^+) is kept."""
        self.__post_init__()
        return self

    @cached_property
    def pinv(self) -> np.ndarray | None:
        """G^+ (``pseudo_inverse``), computed once per set: Algorithm 1 needs it for the size of
        the chosen R_k and again for Lemma 6 on the same Lambda_k one step later."""
        return pseudo_inverse(self.G)

    @property
    def dim(self) -> int:
        return self.c.size

    @property
    def num_generators(self) -> int:
        return self.G.shape[1]

    def affine_map(self, M: np.ndarray, t: np.ndarray) -> "Zonotope":
        return Zonotope._computed(M @ self.c + t, M @ self.G)

    def minkowski_sum(self, center: np.ndarray, generators: np.ndarray) -> "Zonotope":
        return Zonotope._computed(self.c + center, np.concatenate([self.G, generators], axis=1))

    def hull_radius(self) -> np.ndarray:
        return np.abs(self.G).sum(axis=1)

    def recentered(self, x: np.ndarray) -> "Zonotope | None":
        """An inner zonotope of Z centred at x: x + (1 - sigma) G B_p with
        sigma = ||G^+ (x - c)||_inf, or None if sigma >= 1 (x is not inside Z's interior).

        With eta = G^+ (x - c) (so G eta = x - c for full-row-rank G), every
        x + (1 - sigma) G xi = c + G (eta + (1 - sigma) xi) has ||eta + (1 - sigma) xi||_inf <= 1.
        Lemma 7 needs co-centred sets; the centre of A_k^{-1}(Phi + Psi) is x~_k only up to
        rounding and the eq. (2) residual, both amplified by A_k^{-1} at every step (a stable
        f makes A_k^{-1} expanding), so eq. (12) recentres each step at x~_k instead of letting
        the offset compound along the chain."""
        x = np.asarray(x, float)
        d = x - self.c
        if not needs_recentering(d, self.c):
            return self
        Gp = self.pinv
        if Gp is None:
            return None
        sigma = float(np.abs(Gp @ d).max()) * (1.0 + RECENTER_SLACK) + np.finfo(float).eps
        if sigma >= 1.0:
            return None
        out = Zonotope._computed(x.copy(), (1.0 - sigma) * self.G)
        object.__setattr__(out, "pinv", Gp / (1.0 - sigma))  # the cached G^+ carries over
        return out

    def support(self, direction: np.ndarray) -> float:
        """h_Z(l) = l^T c + ||G^T l||_1."""
        return float(direction @ self.c + np.abs(self.G.T @ direction).sum())

    def encoding(self) -> LinearEncoding:
        n, p = self.G.shape
        return LinearEncoding(Ex=np.eye(n), El=-self.G, e=self.c, Px=np.zeros((2 * p, n)),
                              Pl=np.vstack([np.eye(p), -np.eye(p)]), p0=np.zeros(2 * p),
                              p1=np.ones(2 * p))


def inv_pinv_norm(G: np.ndarray, Gp: np.ndarray | None = None) -> float:
    """1/||G^+||_inf (footnote 5); 0 for a rank-deficient G."""
    if Gp is None:
        Gp = pseudo_inverse(G)
        if Gp is None:
            return 0.0
    return 1.0 / kernels.inf_norm(Gp)


def pseudo_inverse(G: np.ndarray) -> np.ndarray | None:
    """G^+ = Q R^{-T} for full-row-rank G (n x p), from the Householder QR G^T = Q R (as
    backward stable as an SVD, and a fraction of its cost on the per-candidate path of
    Algorithm 1); None if G is rank deficient: p < n, or cond_F(R) = ||R||_F ||R^{-1}||_F
    (between cond_2(G) and n cond_2(G)) above 1/RANK_TOL (``zonotope_kernels.pinv_qr``)."""
    Gp, ok = kernels.pinv_qr(np.asarray(G, dtype=float), RANK_TOL)
    return Gp if ok else None


# ---------------------------------------------------------------------------------------------
# Inner order reductions (each returns a subset of <c, G> with at most floor(o n) generators)
# ---------------------------------------------------------------------------------------------


def _split_longest(G: np.ndarray, keep: int, fixed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(the first ``fixed`` columns and the keep - fixed longest of the others, the rest)."""
    order = fixed + np.argsort(-np.einsum("ij,ij->j", G[:, fixed:], G[:, fixed:]), kind="stable")
    order = np.concatenate([np.arange(fixed), order])
    return G[:, order[:keep]], G[:, order[keep:]]


def reduce_sum(G: np.ndarray, limit: int, fixed: int = 0) -> np.ndarray:
    """CORA 'sum' (reduceUnderApprox, 2022): keep the limit-1 longest, add up the rest (the
    first ``fixed`` columns are kept whatever their length).

    Inner: tying the dropped factors together, beta_j = beta, gives a subset."""
    kept, rest = _split_longest(G, limit - 1, fixed)
    return np.hstack([kept, rest.sum(axis=1, keepdims=True)])


def reduce_signed_sum(G: np.ndarray, limit: int, fixed: int = 0) -> np.ndarray:
    """As 'sum', with the sign of each dropped generator chosen greedily (longest first) so
    that the sum grows: any choice of signs is a subset, this one avoids cancellation."""
    kept, rest = _split_longest(G, limit - 1, fixed)
    total = np.zeros(G.shape[0])
    for g in rest.T:
        total = total + g if np.dot(total, g) >= 0 else total - g
    return np.hstack([kept, total[:, None]])


def reduce_merge(G: np.ndarray, limit: int, fixed: int = 0) -> np.ndarray:
    """Keep the ``limit`` longest (and the first ``fixed``); add each short generator, with the
    sign of their dot product, to the kept generator it is most aligned with (largest |cosine|).

    Inner: each dropped factor is tied to one kept factor (xi_j = +-xi_i), a map with one
    +-1 per row."""
    kept, rest = _split_longest(G, limit, fixed)
    if rest.shape[1] == 0:
        return kept
    norms_k = np.linalg.norm(kept, axis=0)
    norms_r = np.linalg.norm(rest, axis=0)
    dots = kept.T @ rest
    cos = dots / np.maximum(np.outer(norms_k, norms_r), 1e-300)
    target = np.argmax(np.abs(cos), axis=0)
    signs = np.sign(dots[target, np.arange(rest.shape[1])])
    signs[signs == 0] = 1.0
    merged = kept.copy()
    np.add.at(merged.T, target, (rest * signs).T)
    return merged


@lru_cache(maxsize=256)
def _eq11_pattern(n: int, p: int) -> tuple[np.ndarray, np.ndarray]:
    """Column starts and row indices of the eq. (11) matrix (they depend on the shape only)."""
    eta_index = np.hstack([np.arange(p)[:, None], np.broadcast_to(p + np.arange(n), (p, n))])
    xi_index = np.hstack([np.broadcast_to(np.arange(p), (n, p)), (p + np.arange(n))[:, None]])
    start = np.concatenate([np.arange(p + 1) * (n + 1), p * (n + 1) + np.arange(1, n + 1) * (p + 1)])
    return start.astype(np.int32), np.concatenate([eta_index.ravel(), xi_index.ravel()]).astype(np.int32)


@lru_cache(maxsize=256)
def _eq11_constants(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upper column bounds (+inf), row lower bounds (-inf) and row upper bounds (1) of eq. (11)
    in its scaled variables (read-only: shared by every LP of that size)."""
    arrays = (np.full(size, np.inf), np.full(size, -np.inf), np.ones(size))
    for a in arrays:
        a.setflags(write=False)
    return arrays


#: name -> reduction(G, limit, fixed=0): at most ``limit`` columns, the first ``fixed`` kept.
REDUCTIONS: dict[str, Callable[..., np.ndarray]] = {
    "sum": reduce_sum,
    "signed_sum": reduce_signed_sum,
    "merge": reduce_merge,
}


def lp_difference(G: np.ndarray, Gp: np.ndarray, w_bar: np.ndarray, d0: np.ndarray) -> np.ndarray:
    """Scales d >= d0 with <c, G diag(d)> inside <c, G> minus [[-w_bar, w_bar]] (Remark 3).

    Lemma 6's proof works for any Gamma with G Gamma = diag(w_bar): then every row of
    |[diag(d), Gamma]| summing to at most 1 gives the containment. Here Gamma is chosen by an
    LP maximizing sum_i ||g_i|| d_i, starting from Lemma 6's feasible point (Gamma = G^+
    diag(w_bar), d = d0), with d >= d0 so the result contains Lemma 6's. The LP's Gamma is
    then corrected onto G Gamma = diag(w_bar) exactly (Gamma += G^+ residual) and d recomputed
    from it, so the certificate holds in floating point, not only up to solver tolerance.
    """
    n, p = G.shape
    nv = 2 * p * n + p  # Gamma+ (p x n), Gamma- (p x n), d (p), row-major
    weight = np.linalg.norm(G, axis=0)
    cost = np.zeros(nv)
    cost[2 * p * n:] = -weight
    # G Gamma = diag(w_bar): n*n equations (i, j): sum_l G[i, l] (Gp[l, j] - Gm[l, j])
    eq = np.zeros((n * n, nv))
    for i in range(n):
        for j in range(n):
            cols = np.arange(p) * n + j
            eq[i * n + j, cols] = G[i]
            eq[i * n + j, p * n + cols] = -G[i]
    rhs_eq = np.diag(w_bar).ravel()
    ub_rows = np.zeros((p, nv))
    for l in range(p):
        ub_rows[l, l * n:(l + 1) * n] = 1.0
        ub_rows[l, p * n + l * n:p * n + (l + 1) * n] = 1.0
        ub_rows[l, 2 * p * n + l] = 1.0
    lb = np.r_[np.zeros(2 * p * n), d0]
    res = solve_lp(cost, ub_rows, np.ones(p), eq, rhs_eq, lb=lb, ub=np.r_[np.full(2 * p * n, np.inf), np.ones(p)],
                   where="LP-optimized generalized inverse (Remark 3)")
    if not res.optimal:
        return d0
    assert res.x is not None  # an optimal LP has a solution
    gamma = (res.x[:p * n] - res.x[p * n:2 * p * n]).reshape(p, n)
    gamma = gamma + Gp @ (np.diag(w_bar) - G @ gamma)  # exactly onto G Gamma = diag(w_bar)
    d = np.minimum(res.x[2 * p * n:], 1.0 - np.abs(gamma).sum(axis=1))
    return d if d.min() > 0 and weight @ d >= weight @ d0 else d0


class Lemma6Difference(StepDifference[Zonotope]):
    """w_bar -> Z minus [[-w_bar, w_bar]] by Lemma 6 / eq. (10), with |G^+| computed once.

    With ``optimize``, calls with ``final=True`` replace the Moore-Penrose inverse by a
    generalized inverse chosen by an LP, as Remark 3 suggests (``lp_difference``)."""

    def __init__(self, minuend: Zonotope, optimize: bool = False) -> None:
        self.c, self.G = minuend.c, minuend.G
        Gp = minuend.pinv
        self.Gp = Gp
        self.abs_gp = None if Gp is None else np.abs(Gp)
        self.optimize = optimize

    def empty(self, w_bars: np.ndarray) -> np.ndarray:
        """Batched emptiness: True where Lemma 6's condition |G^+| w_bar < 1 fails."""
        if self.abs_gp is None:
            return np.ones(len(w_bars), bool)
        return (w_bars @ self.abs_gp.T).max(axis=1) >= 1.0

    def __call__(self, w_bar: np.ndarray, final: bool = False) -> Zonotope | None:
        if self.abs_gp is None:
            return None
        scale = 1.0 - self.abs_gp @ w_bar
        low = scale.min()
        if low <= 0.0:
            return None
        if final and self.optimize:
            assert self.Gp is not None  # abs_gp, checked above, is set exactly when Gp is
            scale = lp_difference(self.G, self.Gp, w_bar, scale)
            low = scale.min()
        if low > DEAD_GENERATOR:
            return Zonotope._computed(self.c, self.G * scale)
        alive = scale > DEAD_GENERATOR
        return Zonotope._computed(self.c, self.G[:, alive] * scale[alive])


class ZonotopeBackend(SetBackend[Zonotope]):
    """Zonotopes with the operators of Section IV-C (Lemma 6, eq. (12), inner order reduction).

    Options: ``epsilon`` (eq. (12)), ``order`` (o of Theorem 8), ``reduction`` (one of
    ``REDUCTIONS``), ``difference`` ("lemma6", or "lp" for the LP-optimized generalized
    inverse of Remark 3 on the candidate Algorithm 1 chooses).
    """

    name = "zonotope"
    description = "zonotopes c + G B_p: Lemma 6 difference, eq. (12) intersection LP, inner order reduction"
    tags = {
        "from_box": Tag.EXACT,
        "difference": Tag.INNER,
        "affine_map": Tag.EXACT,
        "minkowski_sum": Tag.EXACT,
        "intersect_box": Tag.INNER,
        "reduce": Tag.INNER,
    }
    options = {"epsilon": Option(0.2, number=float, low=0.0, low_open=True, high=1.0),  # eq. (12)
               "order": Option(30, number=float, low=1.0),
               "reduction": Option("sum", choices=tuple(sorted(REDUCTIONS))),
               "difference": Option("lemma6", choices=("lemma6", "lp"))}

    def __init__(self, **options) -> None:
        super().__init__(**options)
        # "lp": Algorithm 1 searches with Lemma 6 and re-evaluates its choice with the
        # LP-optimized generalized inverse of Remark 3
        self.refines_final = self.params["difference"] == "lp"
        self._epsilon = float(self.params["epsilon"])
        self._lp = WarmStartLP("intersection LP of eq. (12)",
                               {"simplex_strategy": 4, "simplex_scale_strategy": 0})
        #: eq. (12) LPs solved by HiGHS, and answered by the previous optimal basis
        self.lp_counts = {"solved": 0, "basis_kept": 0}

    # -- recursion operators -------------------------------------------------------------------
    def from_box(self, box: Box) -> Zonotope:
        return Zonotope(box.center, np.diag(box.radius))

    def difference(self, minuend: Zonotope) -> "Lemma6Difference":
        """Lemma 6 with Z2 = [[-w_bar, w_bar]]: <c, G diag(1 - |G^+| w_bar)>; G^+ once per step."""
        return Lemma6Difference(minuend, optimize=self.params["difference"] == "lp")

    def affine_map(self, s: Zonotope, M: np.ndarray, t: np.ndarray) -> Zonotope:
        return s.affine_map(M, t)

    def minkowski_sum(self, s: Zonotope, center: np.ndarray, generators: np.ndarray) -> Zonotope:
        return s.minkowski_sum(center, generators)

    def intersect_box(self, s: Zonotope, box: Box, *, final: bool = False) -> Zonotope | None:
        """Lemma 7 / eq. (12): x + G diag(eta*) B_p + [[-xi*, xi*]] with (eta*, xi*) maximizing
        sum(eta) + sum(xi) s.t. eq. (11) and eta >= alpha_min.

        eq. (11) is solved in the variables (eta, xi / r): every row and column is then O(1),
        also for the thin sets of long horizons (no scaling is needed and primal simplex is
        fastest). The box used is the one about s.c inside ``box`` (Lemma 2), and the LP's
        point is scaled so that eq. (11) holds exactly (``zonotope_kernels``). The result is
        recentred at the box's centre x~_k (``Zonotope.recentered``, inner), so the rounding
        offset of one step never compounds along the chain."""
        status, offset, G, Gp, r, cost, lower, value = kernels.eq11_setup(
            s.c, s.G, box.lo, box.hi, self._epsilon, CENTER_TOL, RANK_TOL)
        if status == kernels.NOT_COCENTRED:
            raise ContractError(f"eq. (12) needs co-centred sets; the centres differ by {offset:.3g}")
        if status == kernels.EMPTY:
            return None
        n, p = G.shape
        basis = self._lp.basis_status((p + n, p + n))
        if basis is not None:  # the previous optimal basis, if still optimal, gives the vertex
            kept, x = kernels.eq11_basis_solution(G, Gp, r, lower[0], *basis, BASIS_TOL)
            if kept:
                self.lp_counts["basis_kept"] += 1
                return Zonotope._computed(s.c, kernels.eq11_finish(G, Gp, x, r)).recentered(box.center)
        upper, row_lower, row_upper = _eq11_constants(p + n)
        res = self._lp.solve(cost, lower, upper, row_lower, row_upper, *_eq11_pattern(n, p), value)
        if not res.optimal:
            raise SolverError(f"intersection LP of eq. (12): {res.status} (it is always feasible)",
                              status=res.status)
        self.lp_counts["solved"] += 1
        assert res.x is not None  # an optimal LP has a solution
        return Zonotope._computed(s.c, kernels.eq11_finish(G, Gp, res.x, r)).recentered(box.center)

    def reduce(self, s: Zonotope) -> Zonotope:
        alive = np.abs(s.G).sum(axis=0) > 0
        limit = int(np.floor(float(self.params["order"]) * s.dim))
        if alive.all() and s.num_generators <= limit:
            return s.validated()  # unchanged: its G^+ (from Algorithm 1's size) carries over
        G = s.G[:, alive]
        if G.shape[1] <= limit:
            return Zonotope(s.c, G)
        return Zonotope(s.c, REDUCTIONS[self.params["reduction"]](G, limit))

    def size(self, s: Zonotope) -> float:
        return 0.0 if s.pinv is None else inv_pinv_norm(s.G, s.pinv)

    # -- geometry ------------------------------------------------------------------------------
    def contains(self, s: Zonotope, x: np.ndarray, tol: float = 1e-9) -> bool:
        return gauge(s.encoding(), x) <= 1.0 + tol

    def interval_hull(self, s: Zonotope) -> Box:
        r = s.hull_radius()
        return Box(s.c - r, s.c + r)

    def inscribed_radius(self, s: Zonotope, x: np.ndarray) -> float:
        """1/||G^+||_inf about the centre (footnote 5); about another point x, that radius
        minus the gauge-scaled offset ||G^+ (x - c)||_inf / ||G^+||_inf (still certified)."""
        Gp = s.pinv
        if Gp is None:
            return 0.0
        norm = float(np.abs(Gp).sum(axis=1).max())
        offset = float(np.abs(Gp @ (np.asarray(x, float) - s.c)).max())
        return max(0.0, (1.0 - offset) / norm)

    def complexity(self, s: Zonotope) -> dict[str, int]:
        return {"generators": s.num_generators}

    def project(self, s: Zonotope, dims: tuple[int, int]) -> np.ndarray:
        idx = list(dims)
        return zonotope_polygon(s.c[idx], s.G[idx])

    def sample(self, s: Zonotope, rng: np.random.Generator, count: int) -> np.ndarray:
        """Half extreme points (lambda = sign(G^T d) for random d), half random combinations."""
        k_ext = count // 2
        d = rng.normal(size=(k_ext, s.dim))
        lam = np.vstack([np.sign(d @ s.G), rng.uniform(-1, 1, size=(count - k_ext, s.num_generators))])
        return s.c + lam @ s.G.T

    def support(self, s: Zonotope, direction: np.ndarray) -> float:
        return s.support(np.asarray(direction, float))

    def volume(self, s: Zonotope) -> float | None:
        """2^n sum over n-subsets S of |det G_S| (exact), when C(p, n) is small."""
        n, p = s.G.shape
        if comb(p, n) > MAX_VOLUME_SUBSETS:
            return None
        from itertools import combinations

        idx = np.array(list(combinations(range(p), n)))
        return float(2**n * np.abs(np.linalg.det(s.G.T[idx])).sum())

    def center(self, s: Zonotope) -> np.ndarray:
        return s.c

    def to_arrays(self, s: Zonotope) -> dict[str, np.ndarray]:
        return {"c": s.c, "G": s.G}

    def from_arrays(self, arrays: Mapping[str, np.ndarray]) -> Zonotope:
        try:
            return Zonotope(arrays["c"], arrays["G"])
        except KeyError as exc:
            raise ShapeError(f"zonotope arrays need 'c' and 'G', missing {exc}") from None

    def linear_encoding(self, s: Zonotope) -> LinearEncoding:
        return s.encoding()
