"""The set value ``HPolytope`` P(H, h) = {x : H x <= h} (unit rows, an optional centre of
symmetry): its exact translation and affine map (docs/operators.md#hpolytope), gauge and
inscribed radius, and its cached vertices (``vertices.enumerate_vertices``)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from setreps.arrays import finite_array
from setreps.errors import InputError, SolverError
from setreps.lp import solve_lp

from .tolerances import COCENTRED_TOL, THIN_REL, UNIT_ROW, ZERO_ROW
from .vertices import FAST, ROBUST, PolytopeComputationError, VRep, enumerate_vertices


@dataclass(frozen=True, eq=False)
class HPolytope:
    """P(H, h) = {x : H x <= h} (rows stored with unit Euclidean norm).

    ``c``: the centre, a point of the interior about which P is centrally symmetric (every set
    of the recursion is symmetric about x~_k, docs/operators.md#symmetry, up to the rounding
    drift of x~_k that ``intersect_box`` absorbs); None if unknown (a Chebyshev centre is then
    used where an interior point is needed). The operators need only that c is interior. ``scale``: an optional
    estimate of the hull radius, used only to condition the vertex enumeration.
    """

    H: np.ndarray
    h: np.ndarray
    c: np.ndarray | None = None
    scale: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        H = finite_array(self.H, "H-polytope H", (None, None))
        h = finite_array(self.h, "H-polytope h", (H.shape[0],))
        norms = np.linalg.norm(H, axis=1)
        zero = norms <= ZERO_ROW * (norms.max() if norms.size else 0.0)
        if np.any(h[zero] < 0):
            raise InputError("H-polytope: a zero row with a negative offset (0 <= h_i < 0): the set is empty")
        H, h, norms = H[~zero], h[~zero], norms[~zero]
        norms[np.abs(norms - 1.0) <= UNIT_ROW] = 1.0  # already normalized: keep bit for bit
        if H.shape[0] == 0:
            raise InputError("H-polytope: no constraints (the set is all of R^n, not a polytope)")
        H = H / norms[:, None]
        h = h / norms
        H.setflags(write=False)
        h.setflags(write=False)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "h", h)
        n = H.shape[1]
        if self.c is not None:
            c = finite_array(self.c, "H-polytope centre c", (n,))
            viol = float(np.max(H @ c - h))
            if viol > COCENTRED_TOL * (1.0 + float(np.abs(h).max())):
                raise InputError(f"H-polytope: the centre violates a row by {viol:.3g}")
            object.__setattr__(self, "c", c)
        if self.scale is not None:
            s = finite_array(self.scale, "H-polytope scale", (n,))
            if np.any(s <= 0):
                raise InputError(f"H-polytope: scale must be positive, got {s}")
            object.__setattr__(self, "scale", s)

    def with_offsets(self, h: np.ndarray, c: np.ndarray | None, scale: np.ndarray | None) -> "HPolytope":
        """{x : H x <= h} with this polytope's rows (already validated: unit, finite, nonzero)
        and new offsets, without the checks of the constructor: for the operators whose
        offsets are finite by construction (a translation by a finite vector, the
        Kolmanovsky-Gilbert difference, a homothety about an interior point) and whose centre
        is interior by construction."""
        out = object.__new__(HPolytope)
        h = np.asarray(h, float)
        h.setflags(write=False)
        for name, value in (("H", self.H), ("h", h), ("c", c), ("scale", scale), ("_cache", {})):
            object.__setattr__(out, name, value)
        return out

    @property
    def dim(self) -> int:
        return self.H.shape[1]

    @property
    def rows(self) -> int:
        return self.H.shape[0]

    def center(self) -> np.ndarray:
        """``c``, or the Chebyshev centre (Boyd and Vandenberghe section 8.5.1) if c is None."""
        if self.c is not None:
            return self.c
        if "chebyshev" not in self._cache:
            self._cache["chebyshev"] = chebyshev_center(self.H, self.h)
        return self._cache["chebyshev"]

    @property
    def vrep(self) -> VRep:
        """Vertices and incidence (one enumeration with ``FAST``, or ``ROBUST`` if that fails;
        cached)."""
        if "vrep" not in self._cache:
            try:
                self._cache["vrep"] = enumerate_vertices(self, FAST)
            except PolytopeComputationError:
                self._cache["vrep"] = enumerate_vertices(self, ROBUST)
        return self._cache["vrep"]

    def enumerate_again(self, methods: tuple) -> VRep:
        """Replace the cached vertices by an enumeration with ``methods`` (e.g. ``ROBUST``)."""
        self._cache["vrep"] = enumerate_vertices(self, methods)
        return self._cache["vrep"]

    @property
    def vertices(self) -> np.ndarray:
        return self.vrep.vertices

    def has_vertices(self) -> bool:
        return "vrep" in self._cache

    def hull_radius(self) -> np.ndarray:
        """Per coordinate, max |x_i - c_i| over the set (from the vertices)."""
        return np.abs(self.vertices - self.center()).max(axis=0)

    def scale_hint(self) -> np.ndarray:
        """Per-coordinate scaling for the enumeration: the hull radius when the vertices are
        known, else ``scale``, else the interval hull by 2n LPs."""
        if self.has_vertices():
            d = self.hull_radius()
        elif self.scale is not None:
            d = self.scale
        else:
            if "lp_scale" not in self._cache:
                self._cache["lp_scale"] = _lp_hull_radius(self)
            d = self._cache["lp_scale"]
        top = float(d.max())
        if not top > 0:
            raise PolytopeComputationError("H-polytope: the set is a single point (zero hull radius)")
        return np.maximum(d, THIN_REL * top)

    def slack(self, x: np.ndarray) -> np.ndarray:
        return self.h - self.H @ x

    def inscribed_radius(self, x: np.ndarray) -> float:
        """The largest rho with x + rho [-1, 1]^n inside P: min_i (h_i - H_i x)/||H_i||_1
        (docs/operators.md#hpolytope; exact, redundant rows never bind below the true value)."""
        return max(0.0, float(np.min(self.slack(x) / np.abs(self.H).sum(axis=1))))

    def gauge(self, x: np.ndarray) -> float:
        """min s with x in c + s (P - c) (inf if x is not in any scaling)."""
        c = self.center()
        denom = self.slack(c)
        num = self.H @ (np.asarray(x, float) - c)
        return float(np.max(num / denom))

    def translate(self, t: np.ndarray) -> "HPolytope":
        t = finite_array(t, "translation t", (self.dim,))
        out = self.with_offsets(self.h + self.H @ t, None if self.c is None else self.c + t, self.scale)
        if self.has_vertices():
            vr = self.vrep
            out._cache["vrep"] = VRep(vr.vertices + t, vr.incidence, vr.keep)
        return out

    def affine_map(self, M: np.ndarray, t: np.ndarray) -> "HPolytope":
        """{M x + t : x in P} = {y : H M^{-1} (y - t) <= h} for invertible M (exact)."""
        n = self.dim
        M = finite_array(M, "affine map M", (n, n))
        t = finite_array(t, "affine map t", (n,))
        try:
            if np.linalg.cond(M) > 1e12:
                raise np.linalg.LinAlgError
            HM = np.linalg.solve(M.T, self.H.T).T
        except np.linalg.LinAlgError:
            raise InputError("H-polytope affine_map needs an invertible M (the preimage form)") from None
        base = self.hull_radius() if self.has_vertices() else self.scale
        scale = None if base is None else np.abs(M) @ base
        out = HPolytope(HM, self.h + HM @ t, None if self.c is None else M @ self.c + t, scale)
        if self.has_vertices():
            vr = self.vrep
            out._cache["vrep"] = VRep(vr.vertices @ M.T + t, vr.incidence, vr.keep)
        return out


def chebyshev_center(H: np.ndarray, h: np.ndarray) -> np.ndarray:
    """argmax r s.t. H x + r ||H_i||_2 <= h (an LP; raises if P is empty or unbounded)."""
    F, n = H.shape
    norms = np.linalg.norm(H, axis=1)
    res = solve_lp(np.r_[np.zeros(n), -1.0], np.hstack([H, norms[:, None]]), h,
                   lb=np.r_[np.full(n, -np.inf), 0.0], ub=np.inf, where="Chebyshev centre LP")
    if res.status == "infeasible":
        raise InputError("H-polytope: the set is empty (Chebyshev centre LP infeasible)")
    if not res.optimal:
        raise SolverError(f"Chebyshev centre LP: {res.status} (is the set bounded?)", status=res.status)
    assert res.x is not None  # an optimal LP has a solution
    if res.x[-1] <= 0:
        raise InputError("H-polytope: the set has no interior (Chebyshev radius 0)")
    return res.x[:n]


def _lp_hull_radius(P: HPolytope) -> np.ndarray:
    """max |x_i - c_i| over P by 2n LPs."""
    c = P.center()
    n = P.dim
    out = np.empty(n)
    for i in range(n):
        best = 0.0
        for sign in (1.0, -1.0):
            cost = np.zeros(n)
            cost[i] = -sign
            res = solve_lp(cost, P.H, P.h, lb=-np.inf, ub=np.inf, where="H-polytope hull LP")
            if not res.optimal:
                raise SolverError(f"H-polytope hull LP: {res.status} (is the set bounded?)", status=res.status)
            assert res.x is not None  # an optimal LP has a solution
            best = max(best, sign * (res.x[i] - c[i]))
        out[i] = best
    return out
