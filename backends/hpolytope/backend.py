"""``HPolytopeBackend``: exact H-polytopes (Section IV-C-1), the yardstick for the inner
backends; the package docstring lists each operator."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from setreps.arrays import finite_array
from setreps.backend import LinearEncoding, SetBackend, StepDifference, Tag
from setreps.boxes import Box
from setreps.errors import InputError, ShapeError
from setreps.geometry import polygon_of_points
from setreps.options import Option

from .operators import intersect_box, kept_centre, minkowski_sum, pontryagin_box
from .step import EXACT_SIZE_MAX_DIM, PolytopeStepDifference, exact_size, outer_size
from .vertices import PolytopeComputationError
from .tolerances import MAX_VOLUME_DIM, MAX_VOLUME_VERTICES, THIN_REL
from .value import HPolytope


#: A partial Minkowski sum (before its last segment) of a sum with at least PARTIAL_MIN
#: generators is capped when it has more than PARTIAL_CAP times the vertex or facet budget
#: (each segment can double the vertices: m segments multiply them by up to 2^m). Sums of
#: fewer generators (the Dubins car's two inputs) are exact.
PARTIAL_CAP = 4
PARTIAL_MIN = 3
#: A candidate is rejected without its Minkowski sum only if its size bound is below the best
#: size so far by this relative margin (far above the rounding of either value).
REJECT_MARGIN = 1e-9

#: A cap: a positive integer, or None / 0 (no cap: exact).
_CAP = Option(None, choices=(None,), number=int, low=0)


def _cap(value: int | None) -> int | None:
    """A cap's value as ``reduce`` uses it: None for no cap (None or 0)."""
    return int(value) if value else None


class HPolytopeBackend(SetBackend[HPolytope]):
    """Exact H-polytopes (Section IV-C-1): the yardstick for the inner backends.

    Options: ``max_vertices``, ``max_facets`` (None or 0: exact, no cap). With a cap,
    ``reduce`` replaces a set that exceeds it by an inner polytope within the budget that
    contains the exact inscribed box (see ``hpolytope_ops.cap_polytope``), so its tag is inner;
    without one it only removes redundant rows, and an instance tags it exact. Each cap is
    recorded in ``cap_log`` (complexity and inscribed radius before and after).
    """

    name = "hpolytope"
    description = "H-polytopes {x : H x <= h}: exact eq. (13) via pycddlib, optional inner vertex cap"
    tags = {
        "from_box": Tag.EXACT,
        "difference": Tag.EXACT,
        "affine_map": Tag.EXACT,
        "minkowski_sum": Tag.EXACT,
        "intersect_box": Tag.EXACT,
        "reduce": Tag.INNER,  # exact on an instance without a cap (__init__)
        "candidate": Tag.INNER,  # the composition's set, except for candidates Algorithm 1 rejects
    }
    options = {"max_vertices": _CAP, "max_facets": _CAP}

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.max_vertices = _cap(self.params["max_vertices"])
        self.max_facets = _cap(self.params["max_facets"])
        if self.max_vertices is None and self.max_facets is None:
            self.tags = {**type(self).tags, "reduce": Tag.EXACT}  # type: ignore[misc]
        else:  # partial sums are capped too (minkowski_sum)
            self.tags = {**type(self).tags, "minkowski_sum": Tag.INNER}  # type: ignore[misc]
        self.cap_log: list[dict[str, float]] = []

    # -- recursion operators -------------------------------------------------------------------
    def from_box(self, box: Box) -> HPolytope:
        n = box.dim
        P = HPolytope(np.vstack([np.eye(n), -np.eye(n)]), np.r_[box.hi, -box.lo], box.center,
                      np.where(box.radius > 0, box.radius, 1.0))
        return P

    def difference(self, minuend: HPolytope) -> StepDifference[HPolytope]:
        """P(H, h - |H| w_bar) (exact); |H| and the centre's slacks once per step. The result
        is empty iff the centre violates a row (the sets are symmetric about it); without a
        declared centre an LP decides. The batched ``empty`` is the same test."""
        H, h = minuend.H, minuend.h
        absH = np.abs(H)
        c = minuend.c
        scale = minuend.hull_radius() if minuend.has_vertices() else minuend.scale
        slack0 = minuend.slack(minuend.center())

        def kolmanovsky_gilbert(w_bar: np.ndarray, final: bool = False) -> HPolytope | None:
            w = finite_array(w_bar, "w_bar", (minuend.dim,))
            h_new = pontryagin_box(H, h, absH, w)
            if c is not None:
                slack = slack0 - absH @ w
                if slack.min() <= THIN_REL * slack0.max():
                    return None
                return minuend.with_offsets(h_new, c, scale)
            try:
                out = HPolytope(H, h_new, None, scale)
                out.center()
            except InputError:
                return None
            return out

        def empty(w_bars: np.ndarray) -> np.ndarray:
            """Batched: True where the difference is empty (or flat) for that w_bar."""
            if c is None:
                return np.array([kolmanovsky_gilbert(w) is None for w in w_bars])
            return (slack0[None, :] - w_bars @ absH.T).min(axis=1) <= THIN_REL * slack0.max()

        return PolytopeStepDifference(kolmanovsky_gilbert, empty)

    def affine_map(self, s: HPolytope, M: np.ndarray, t: np.ndarray) -> HPolytope:
        return s.affine_map(M, t)

    def minkowski_sum(self, s: HPolytope, center: np.ndarray, generators: np.ndarray) -> HPolytope:
        """Exact without a cap; with one, in a sum of at least PARTIAL_MIN generators, every
        partial sum beyond PARTIAL_CAP times the budget is capped before its next segment
        (inner, docs/operators.md#hpolytope-cap)."""
        if not self._caps_partial_sums(generators):
            return minkowski_sum(s, center, generators)
        return minkowski_sum(s, center, generators, cap=self._cap_partial)

    def _caps_partial_sums(self, generators: np.ndarray) -> bool:
        """Whether ``minkowski_sum`` with these generators caps its partial sums (inner)."""
        capped = self.max_vertices is not None or self.max_facets is not None
        return capped and np.shape(generators)[-1] >= PARTIAL_MIN

    def _cap_partial(self, s: HPolytope) -> HPolytope:
        """A partial Minkowski sum, capped (``reduce``) if it exceeds PARTIAL_CAP times a budget."""
        vr = s.vrep
        if ((self.max_vertices is None or len(vr.vertices) <= PARTIAL_CAP * self.max_vertices)
                and (self.max_facets is None or vr.facets <= PARTIAL_CAP * self.max_facets)):
            return s
        return self.reduce(s)

    def intersect_box(self, s: HPolytope, box: Box, *, final: bool = False) -> HPolytope | None:
        return intersect_box(s, box)

    def candidate(self, difference: StepDifference[HPolytope], w_bar: np.ndarray, A_inv: np.ndarray,
                  t: np.ndarray, input_generators: np.ndarray, box: Box, *,
                  final: bool = False) -> tuple[HPolytope, HPolytope] | tuple[None, None]:
        """Eq. (13) for one candidate of Algorithm 1, sharing the step's state
        (``PolytopeStepDifference``; another StepDifference gets the default composition).

        Phi and the image A_k^{-1} Phi + t are the composition's. If ``outer_size``, the upper
        bound of the size of R_k = (image + <0, G>) intersect T_x, is below (1 - REJECT_MARGIN)
        times ``best`` (the largest size of a candidate returned so far, never above Algorithm
        1's running maximum m), Algorithm 1 rejects this candidate whatever R_k is: its size
        is at most the bound < m. Then the image intersected with T_x is returned, an inner set
        of R_k (0 is in <0, G>, so the image lies in the sum), of size below m too; the bound
        is taken about that set's centre, which is R_k's (the sum keeps the image's centre,
        and ``intersect_box`` chooses the centre from it and the box alone). Otherwise R_k is
        the composition's set."""
        if not isinstance(difference, PolytopeStepDifference):
            return super().candidate(difference, w_bar, A_inv, t, input_generators, box, final=final)
        phi = difference(w_bar, final=final)
        if phi is None:
            return None, None
        image = self.affine_map(phi, A_inv, t)
        inner = intersect_box(image, box)
        if (inner is not None and inner.c is not None
                and outer_size(image, input_generators, box, inner.c) < (1.0 - REJECT_MARGIN) * difference.best):
            return inner, phi
        pre = self.minkowski_sum(image, np.zeros(len(t)), input_generators)
        rset = self.intersect_box(pre, box, final=final)
        if rset is None:
            return None, None
        difference.best = max(difference.best, self.size(rset))
        return rset, phi

    def candidate_size(self, difference: StepDifference[HPolytope], w_bar: np.ndarray, A_inv: np.ndarray,
                       t: np.ndarray, input_generators: np.ndarray, box: Box) -> float | None:
        """size(R_k) of eq. (13) from the vertices of Phi mapped to the image A_k^{-1} Phi + t
        (``step.exact_size``), about the centre ``intersect_box`` would declare
        (``kept_centre``): one qhull call instead of a Minkowski sum and its certificates.
        None above EXACT_SIZE_MAX_DIM, where partial sums are capped (the set is inner, its
        size smaller), for a centre the intersection would compute, or if the enumeration
        fails (``candidate`` then decides, and raises)."""
        if (len(t) > EXACT_SIZE_MAX_DIM or self._caps_partial_sums(input_generators)
                or not isinstance(difference, PolytopeStepDifference)):
            return None
        phi = difference(w_bar)
        if phi is None:
            return 0.0
        x, _ = kept_centre(None if phi.c is None else A_inv @ phi.c + t, box)  # the image's centre
        if x is None:
            return None
        try:
            return exact_size(phi, A_inv, t, input_generators, box, x, difference.supports)
        except PolytopeComputationError:
            return None

    def reduce(self, s: HPolytope) -> HPolytope:
        """Redundancy removal (exact, certified), then the inner cap if one is set and exceeded."""
        from ..hpolytope_ops import cap_polytope, remove_redundancy

        out = remove_redundancy(s)
        if self.max_vertices is None and self.max_facets is None:
            return out
        vr = out.vrep
        if ((self.max_vertices is None or len(vr.vertices) <= self.max_vertices)
                and (self.max_facets is None or vr.facets <= self.max_facets)):
            return out
        capped, record = cap_polytope(out, self.max_vertices, self.max_facets)
        self.cap_log.append(record)
        return capped

    def size(self, s: HPolytope) -> float:
        """The exact inscribed max-norm ball radius about the centre (docs/operators.md#hpolytope)."""
        return s.inscribed_radius(s.center())

    # -- geometry ------------------------------------------------------------------------------
    def contains(self, s: HPolytope, x: np.ndarray, tol: float = 1e-9) -> bool:
        return s.gauge(x) <= 1.0 + tol

    def interval_hull(self, s: HPolytope) -> Box:
        V = s.vertices
        return Box(V.min(axis=0), V.max(axis=0))

    def inscribed_radius(self, s: HPolytope, x: np.ndarray) -> float:
        return s.inscribed_radius(np.asarray(x, float))

    def complexity(self, s: HPolytope) -> dict[str, int]:
        vr = s.vrep
        return {"facets": int(vr.facets), "vertices": int(len(vr.vertices))}

    def project(self, s: HPolytope, dims: tuple[int, int]) -> np.ndarray:
        return polygon_of_points(s.vertices[:, list(dims)])

    def sample(self, s: HPolytope, rng: np.random.Generator, count: int) -> np.ndarray:
        """Half vertices, half random convex combinations of n + 1 random vertices."""
        V = s.vertices
        k_ext = count // 2
        ext = V[rng.integers(0, len(V), size=k_ext)]
        idx = rng.integers(0, len(V), size=(count - k_ext, s.dim + 1))
        lam = rng.dirichlet(np.ones(s.dim + 1), size=count - k_ext)
        return np.vstack([ext, np.einsum("kj,kjn->kn", lam, V[idx])])

    def support(self, s: HPolytope, direction: np.ndarray) -> float:
        """max over the vertices of d^T v (exact: the vertices are certified)."""
        return float(np.max(s.vertices @ np.asarray(direction, float)))

    def volume(self, s: HPolytope) -> float | None:
        if s.dim > MAX_VOLUME_DIM or len(s.vertices) > MAX_VOLUME_VERTICES:
            return None
        try:
            return float(ConvexHull(s.vertices).volume)
        except QhullError:
            return None

    def center(self, s: HPolytope) -> np.ndarray:
        return s.center()

    def to_arrays(self, s: HPolytope) -> dict[str, np.ndarray]:
        out = {"H": s.H, "h": s.h}
        if s.c is not None:
            out["c"] = s.c
        return out

    def from_arrays(self, arrays: Mapping[str, np.ndarray]) -> HPolytope:
        try:
            return HPolytope(arrays["H"], arrays["h"], arrays.get("c"))
        except KeyError as exc:
            raise ShapeError(f"H-polytope arrays need 'H' and 'h', missing {exc}") from None

    def linear_encoding(self, s: HPolytope) -> LinearEncoding:
        """Px = H, p0 = H c0, p1 = h - H c0 about the centre c0; no lam (LinearEncoding)."""
        c0 = s.center()
        F, n = s.H.shape
        return LinearEncoding(Ex=np.zeros((0, n)), El=np.zeros((0, 0)), e=np.zeros(0), Px=s.H,
                              Pl=np.zeros((F, 0)), p0=s.H @ c0, p1=s.slack(c0))
