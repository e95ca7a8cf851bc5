"""Ellipsoid backend: the backward recursion of Theorem 8 over ellipsoids
(docs/operators.md#ellipsoid).

Set classes (``setreps_backends.ellipsoid_sets``):

- ``Ellipsoid(q, Q)`` = {x : (x - q)^T Q^{-1} (x - q) <= 1} = q + L B2, stored with the
  Cholesky factor L of Q. Exact: affine map, support function, membership, volume, interval
  hull, 2-D projection, sampling.
- ``Parallelotope(c, G)`` = c + G B_inf^n with G square and invertible. It exists so that
  ``from_box`` is exact (Lambda_N = T_x,N of eq. (14) is a box, which no ellipsoid is): the first
  backward step is exact up to the Minkowski sum, where the set becomes an ellipsoid.

The operators of eq. (13), each exact or inner (a subset of the exact result):

- difference by [-w, w] (the Minkowski difference of eq. (13)/(14)): ellipsoid, inner:
  homothetic shrink in the loop; for the chosen candidate also the Cauchy-Schwarz family (a
  closed-form inner family, its weights by Newton's method;
  docs/operators.md#ellipsoid-difference), verified, the larger volume wins; parallelotope:
  Lemma 6 (exact for a box).
- affine map: exact for both.
- + zonotope <c, G_u>: ellipsoid, inner: closed-form best inner ellipsoid of a sum
  (docs/operators.md#ellipsoid-sum); parallelotope: the same, from its maximum-volume
  inscribed ellipsoid.
- intersect co-centred box: ellipsoid, inner: closed forms; for the chosen candidate in
  n >= INTERSECTION_MVIE_DIM also the maximum-volume inscribed ellipsoid by a barrier method
  (``intersection_mvie``), checked exactly; parallelotope: via its inscribed ellipsoid.
- reduce: exact (fixed size) for both.
- the fused ``candidate``: the composition of the above without a Cholesky factor between
  the sum and the intersection (exact: the same sets).

Option ``sdp``: the chosen candidate's difference and intersection by the maximum-volume
SDPs (cvxpy, ``DifferenceSDP``, ``IntersectionSDP``) instead, as before the closed forms.

size~ (Algorithm 1) is the radius of the largest max-norm ball about the centre inside the
set (closed form over sign patterns), the cross-backend common size. The controller problem
(eq. (15)) for an ellipsoidal target is an SOCP, solved exactly by ``EllipsoidStepSolver``.

Dimension: the maxima over the 2^(n-1) vertex sign patterns of a box (the homothetic shrink,
the check of the refined difference, the inscribed radius) are enumerated up to
VERTEX_MAX_DIM (12) and replaced above it by certified O(n^3) bounds, every operator still
inner (docs/operators.md#ellipsoid-dimension): the cost is polynomial in n.

Policy: docs/results/benchmarks.md has the times and Lambda_0 sizes of the default and of
``sdp``. On the 6-D quadrotor the homothetic shrink alone loses Lambda_k after 46 steps (it
is isotropic and the sets are thin), and the family without the intersection refinement after
44; with both refinements the chain survives. CLARABEL solves the 3-D SDPs in ~5 ms; on the
6-D difference SDP it returns "optimal_inaccurate" after 0.1-0.6 s where SCS takes ~50 ms,
hence solver "auto".
"""

from __future__ import annotations

from collections import Counter
from typing import Mapping

import cvxpy as cp
import numpy as np

from setreps.backend import CallableDifference, LinearEncoding, SetBackend, StepDifference, StepSolver, Tag
from setreps.boxes import Box
from setreps.tolerances import CENTER_TOL
from setreps.errors import ContractError, InputError, ShapeError, StudyFileError
from setreps.geometry import zonotope_polygon
from setreps.options import Option

from .ellipsoid_ops import (
    CONTAINMENT_MARGIN,
    RESOLUTION,
    ROUNDING_SHRINK,
    VERTEX_MAX_DIM,
    DifferenceSDP,
    EllipsoidStepSolver,
    IntersectionSDP,
    cauchy_schwarz_difference,
    certified_family_scale,
    fit_scale,
    homothetic_scales,
    inner_zonotope_sum,
    intersection_closed_forms,
    intersection_mvie,
    lower_factor,
    resolved,
    support_signs,
)

from .ellipsoid_kernels import EMPTY_CUT, INSIDE, NOT_COCENTRED, box_cut
from .ellipsoid_sets import Ellipsoid, EllipsoidSet, Parallelotope, shrunk

#: A Minkowski difference whose homothetic shrink leaves less than this is reported empty.
MIN_SHRINK = 1e-9
#: Box coordinates whose half-width moves a point of the normalized minuend by at most this
#: (w_i ||L^{-1} e_i|| <= NEGLIGIBLE_REACH, e.g. the one-ulp radii that stand for exact zeros)
#: leave the vertex enumeration; their total reach is subtracted from the shrink instead
#: (triangle inequality), which halves the vertex count per such coordinate.
NEGLIGIBLE_REACH = 1e-13
#: Without ``sdp``, the chosen candidate's intersection is refined by ``intersection_mvie``
#: from this dimension on (measured: on the 3-D Dubins study the closed forms give the larger
#: Lambda_0, inscribed radius 0.0382 against 0.0310, at half the CPU time; on the 6-D quadrotor the chain
#: needs the maximum-volume set, with the closed forms alone it is lost 44 steps from the end).
INTERSECTION_MVIE_DIM = 4
#: ``intersection_mvie`` starts at the closed form's normalized factor times this (strictly
#: feasible: the closed form meets every constraint with equality at most).
MVIE_START = 0.9
#: With solver "auto", the difference SDP goes to SCS from this dimension on (CLARABEL below).
AUTO_SCS_DIM = 4




#: The conic solvers of the SDPs ("auto": ``EllipsoidBackend._solver`` picks per problem).
SOLVERS = ("auto", "CLARABEL", "SCS")


def _solver_name(value: object) -> bool:
    """``value`` names one of SOLVERS, in any case."""
    return isinstance(value, str) and value.upper() in {s.upper() for s in SOLVERS}


class EllipsoidDifference(StepDifference[Ellipsoid]):
    """Phi = E minus [-w_bar, w_bar] for one minuend E = q + L B2 (docs/operators.md#ellipsoid-difference),
    the ``StepDifference`` of ``EllipsoidBackend.difference``: L^{-1}, its column norms and
    the resolution bound once per step, and A_k = (A_k^{-1})^{-1} for the fused candidate
    (``forward``).

    The call: the homothet q + s L B2 (``homothetic_scales``, the same function as the
    batched ``empty``), coordinates of negligible reach bounded separately (see
    NEGLIGIBLE_REACH); None if nothing (resolvable) is left. With ``final`` and ``refine``
    also the refinement of ``EllipsoidBackend._refine_difference``, checked on the 2^(k-1)
    vertex images up to VERTEX_MAX_DIM, or above it the Cauchy-Schwarz family checked by its
    own certificate (``EllipsoidBackend._certified_family``); the larger volume wins.
    """

    def __init__(self, backend: "EllipsoidBackend", minuend: Ellipsoid) -> None:
        self.backend, self.minuend = backend, minuend
        self.Linv = minuend.Linv
        self.col_norms = np.sqrt((self.Linv**2).sum(axis=0))
        # resolved(s L, q) of ellipsoid_ops, for every s at once: s sigma_min(L) >= this
        self.least = (RESOLUTION * (1.0 + np.abs(minuend.q).max())
                      / np.linalg.svd(minuend.L, compute_uv=False)[-1])
        self._A_inv: np.ndarray | None = None
        self._A = np.zeros((0, 0))

    def scales(self, w_bars: np.ndarray) -> np.ndarray:
        """(K, n) -> (K,): the homothetic scale of each w_bar, less the slack of its
        negligible coordinates (triangle inequality bound)."""
        W = np.asarray(w_bars, float)
        reach = W * self.col_norms  # ||L^{-1} w_i e_i||: what coordinate i can move a point
        small = reach <= NEGLIGIBLE_REACH
        slack = np.where(small, reach, 0.0).sum(axis=1)
        return homothetic_scales(self.Linv, np.where(small, 0.0, W)) - slack

    def _empty(self, s: np.ndarray) -> np.ndarray:
        return (s <= MIN_SHRINK) | (s < self.least)

    def empty(self, w_bars: np.ndarray) -> np.ndarray:
        return self._empty(self.scales(np.asarray(w_bars, float).reshape(len(w_bars), -1)))

    def __call__(self, w_bar: np.ndarray, *, final: bool = False) -> Ellipsoid | None:
        w_bar = np.asarray(w_bar, float)
        s = self.scales(w_bar[None, :])
        if self._empty(s)[0]:
            return None
        E = self.minuend
        closed = Ellipsoid.from_lower(E.q, shrunk(float(s[0]) * E.L))
        if not (final and self.backend.params["refine"]):
            return closed
        reach = w_bar * self.col_norms
        small = reach <= NEGLIGIBLE_REACH
        if small.all():
            return closed  # a negligible box: the homothet is the maximum-volume set
        generators = (self.Linv * w_bar)[:, ~small]
        limit = 1.0 - CONTAINMENT_MARGIN - float(reach[small].sum())
        if E.dim > VERTEX_MAX_DIM:
            return self.backend._certified_family(E, generators, limit, closed)
        images = (self.Linv * np.where(small, 0.0, w_bar)) @ support_signs(tuple(~small))
        return self.backend._refine_difference(E, generators, images, limit, closed)

    def forward(self, A_inv: np.ndarray) -> np.ndarray:
        """A_k = (A_k^{-1})^{-1}, computed once per distinct A_inv (the candidates of a step share it)."""
        if self._A_inv is None or not np.array_equal(self._A_inv, A_inv):
            self._A_inv = np.array(A_inv, float)
            self._A = np.linalg.inv(self._A_inv)
        return self._A


class EllipsoidBackend(SetBackend[EllipsoidSet]):
    """Ellipsoids with guaranteed inner operators (module docstring; docs/operators.md#ellipsoid).

    Options: ``refine`` (refine the difference of the candidate chosen by Algorithm 1; False
    keeps the homothetic shrink only), ``sdp`` (refine by the maximum-volume SDPs of the
    difference and the intersection instead of the Cauchy-Schwarz family) and ``solver``
    (the SDPs' cvxpy conic solver, with PSD and exponential cones: "auto", "CLARABEL" or
    "SCS"). ``stats`` counts how the refinements went. Above VERTEX_MAX_DIM the box operators
    use certified O(n^3) bounds instead of the 2^(n-1) vertex sign patterns, and the difference
    is refined by the certified family whatever ``sdp`` says (docs/operators.md#ellipsoid-dimension).
    """

    name = "ellipsoid"
    description = ("ellipsoids q + L B2: homothetic / Cauchy-Schwarz family difference, closed-form inner "
                   "sum and intersection (max-volume SDPs as an option), exact SOCP controller")
    #: exact up to VERTEX_MAX_DIM; above it ``exact_inscribed_radius`` (overridden) says None
    exact_inscribed = True
    tags = {
        "from_box": Tag.EXACT,
        "difference": Tag.INNER,
        "affine_map": Tag.EXACT,
        "minkowski_sum": Tag.INNER,
        "intersect_box": Tag.INNER,
        "reduce": Tag.EXACT,
        "candidate": Tag.EXACT,
    }
    options = {"solver": Option("auto", accepts=_solver_name, accepts_text=f"one of {list(SOLVERS)} (any case)"),
               "refine": Option(True, choices=(True, False)),
               "sdp": Option(False, choices=(True, False))}
    refines_final = True

    def __init__(self, **options) -> None:
        super().__init__(**options)
        solver = self.params["solver"].upper()
        for name in (("CLARABEL", "SCS") if solver == "AUTO" else (solver,)):
            if name not in cp.installed_solvers():
                raise StudyFileError(f"ellipsoid solver {name} is not installed")
        self.params["solver"] = solver.lower() if solver == "AUTO" else solver
        self._difference_sdp: dict[tuple[int, int], DifferenceSDP] = {}
        self._intersection_sdp: dict[int, IntersectionSDP] = {}
        self.stats: Counter[str] = Counter()

    # -- recursion operators -------------------------------------------------------------------
    def from_box(self, box: Box) -> Parallelotope:
        if (box.radius <= 0).any():
            raise InputError(f"the ellipsoid backend needs a full-dimensional box, got {box}")
        return Parallelotope(box.center, np.diag(box.radius))

    def difference(self, minuend: EllipsoidSet) -> StepDifference[EllipsoidSet]:
        """The map w_bar -> inner(minuend minus [-w_bar, w_bar]); L^{-1} once per step.

        Ellipsoid: ``EllipsoidDifference`` (the homothetic shrink, with ``final`` and
        ``refine`` also the Cauchy-Schwarz family or, with ``sdp``, the maximum-volume SDP).
        Parallelotope: Lemma 6, <c, G diag(1 - |G^{-1}| w_bar)> (exact for a box). Its batched
        ``empty`` is the same test as the call's."""
        if isinstance(minuend, Parallelotope):
            abs_ginv = np.abs(minuend.Ginv)

            def lemma6(w_bar: np.ndarray, final: bool = False) -> Parallelotope | None:
                scale = 1.0 - abs_ginv @ np.asarray(w_bar, float)
                if scale.min() <= MIN_SHRINK:
                    return None
                return Parallelotope(minuend.c, shrunk(minuend.G * scale))

            return CallableDifference(
                lemma6, lambda w_bars: (1.0 - np.asarray(w_bars, float) @ abs_ginv.T).min(axis=1) <= MIN_SHRINK)
        self._check_ellipsoid(minuend)
        return EllipsoidDifference(self, minuend)

    def _refine_difference(self, minuend: Ellipsoid, generators: np.ndarray, images: np.ndarray, limit: float,
                           closed: Ellipsoid) -> Ellipsoid:
        """The larger of ``closed`` and the refined difference: the Cauchy-Schwarz family
        (``cauchy_schwarz_difference``) or, with ``sdp``, the SDP (``DifferenceSDP``), either
        verified on the factor actually stored (``ball_image_radius``, ``fit_scale``)."""
        n, V = images.shape
        if self.params["sdp"]:
            sdp = self._difference_sdp.get((n, V))
            if sdp is None:
                sdp = self._difference_sdp[(n, V)] = DifferenceSDP(n, V, self._solver("difference", n))
            C, status = sdp.solve(images)
            self.stats[f"difference_sdp_{status}"] += 1
            kind = "difference_sdp"
        else:
            member = cauchy_schwarz_difference(generators)
            C = None if member is None else member.factor
            kind = "difference_family"
        if C is None:
            self.stats[f"{kind}_failed"] += 1
            return closed
        L_new = lower_factor(minuend.L @ C)
        if L_new is None:
            self.stats[f"{kind}_failed"] += 1
            return closed
        # verify on the factor actually stored: E' + v inside E for every vertex v
        t = fit_scale(images, minuend.Linv @ L_new, limit)
        return self._kept(kind, minuend, L_new, t, closed)

    def _certified_family(self, minuend: Ellipsoid, generators: np.ndarray, limit: float,
                          closed: Ellipsoid) -> Ellipsoid:
        """The refinement above VERTEX_MAX_DIM (docs/operators.md#ellipsoid-dimension), with or
        without ``sdp`` (the SDP has a constraint per vertex pair): the larger of ``closed``
        and the Cauchy-Schwarz family, its stored factor checked by the family's own
        certificate (``certified_family_scale``, O(n^3)) instead of the vertex images. Stats
        under "difference_family_certificate"."""
        kind = "difference_family_certificate"
        member = cauchy_schwarz_difference(generators)
        L_new = None if member is None else lower_factor(minuend.L @ member.factor)
        if member is None or L_new is None:
            self.stats[f"{kind}_failed"] += 1
            return closed
        t = certified_family_scale(minuend.Linv @ L_new, generators, member, limit)
        return self._kept(kind, minuend, L_new, t, closed)

    def _kept(self, kind: str, minuend: Ellipsoid, L_new: np.ndarray, t: float, closed: Ellipsoid) -> Ellipsoid:
        """q + t L_new B2 (t from a containment check of the refinement ``kind``, 0 if it
        failed) if it is resolved and larger than ``closed``, else ``closed``; counted in stats."""
        if t < 1.0:
            self.stats[f"{kind}_shrunk"] += 1
        if t <= 0.0:  # (the check has certified t * L_new against the limit)
            self.stats[f"{kind}_failed"] += 1
            return closed
        refined = Ellipsoid.from_lower(minuend.q, t * L_new)
        if refined.log_det_factor <= closed.log_det_factor or not resolved(refined.L, minuend.q):
            self.stats["difference_closed_form_kept"] += 1
            return closed
        self.stats[f"{kind}_used"] += 1
        return refined

    def affine_map(self, s: EllipsoidSet, M: np.ndarray, t: np.ndarray) -> EllipsoidSet:
        return s.affine_map(np.asarray(M, float), np.asarray(t, float))

    def minkowski_sum(self, s: EllipsoidSet, center: np.ndarray, generators: np.ndarray) -> Ellipsoid:
        """Inner ellipsoid of s + <center, generators> (``inner_zonotope_sum``). A
        parallelotope enters through its maximum-volume inscribed ellipsoid c + G B2 (the
        affine image of the cube's inscribed ball)."""
        if isinstance(s, Ellipsoid):
            G1, G1inv, base = s.L, s.Linv, s.q
        else:
            G1, G1inv, base = s.G, s.Ginv, s.c
        F, _ = inner_zonotope_sum(G1, G1inv, np.asarray(generators, float))
        return Ellipsoid.from_factor(base + np.asarray(center, float), shrunk(F))

    def candidate(self, difference: StepDifference[EllipsoidSet], w_bar: np.ndarray, A_inv: np.ndarray,
                  t: np.ndarray, input_generators: np.ndarray, box: Box, *,
                  final: bool = False) -> tuple[EllipsoidSet, EllipsoidSet] | tuple[None, None]:
        """eq. (13) for one candidate, fused (the same sets as the composition of the
        operators, tag "candidate" exact): for an ellipsoidal Phi = q + L_phi B2, the affine
        image q' + A_k^{-1} L_phi B2 enters the sum as the factor F1 = A_k^{-1} L_phi with
        F1^{-1} = L_phi^{-1} A_k (A_k = (A_k^{-1})^{-1} once per step, ``EllipsoidDifference``),
        the sum returns its factor F and F^{-1} (``inner_zonotope_sum``), and the intersection
        takes them as they are: no Cholesky factor in between. A parallelotope Phi (the first
        step) and the SDP path (``sdp``, ``final``) take the composition."""
        if not isinstance(difference, EllipsoidDifference) or (final and self.params["sdp"]):
            return super().candidate(difference, w_bar, A_inv, t, input_generators, box, final=final)
        phi = difference(w_bar, final=final)
        if phi is None:
            return None, None
        A = difference.forward(A_inv)
        center = A_inv @ phi.q + t
        F1 = A_inv @ phi.L
        F, Finv = inner_zonotope_sum(F1, phi.Linv @ A, np.asarray(input_generators, float))
        F = shrunk(F)
        out = self._intersect_factor(center, F, Finv / (1.0 - ROUNDING_SHRINK), box, final)
        if out is None:
            return None, None
        rset = out.recentered(box.center)
        return (None, None) if rset is None else (rset, phi)

    def intersect_box(self, s: EllipsoidSet, box: Box, *, final: bool = False) -> Ellipsoid | None:
        """Inner ellipsoid of s intersected with a co-centred box
        (docs/operators.md#ellipsoid-box-intersection), recentred at the box's centre x~_k
        (``Ellipsoid.recentered``, inner).

        The best of the closed forms (``intersection_closed_forms``); with ``final``,
        ``refine`` and ``sdp`` also the maximum-volume inscribed ellipsoid
        (``IntersectionSDP``), rescaled to pass the exact containment check, larger volume wins.
        A parallelotope is replaced by its inscribed ellipsoid first."""
        if isinstance(s, Parallelotope):
            s = Ellipsoid.from_factor(s.c, s.G)
        out = self._intersect_factor(s.q, s.L, s.Linv, box, final, whole=s)
        return None if out is None else out.recentered(box.center)

    def _intersect_factor(self, q: np.ndarray, F: np.ndarray, Finv: np.ndarray, box: Box,
                          final: bool, whole: Ellipsoid | None = None) -> Ellipsoid | None:
        """``intersect_box`` of E = q + F B2 (F any invertible factor, Finv its inverse) about
        its centre q, with the box about q inside ``box``; ``whole``: E as a set, if made."""
        # Lemma 2: the box about q with radius r = radius - |center - q| is inside `box`;
        # min(hi - q, q - lo) is the same number with one rounding (relative) per entry
        outcome, r = box_cut(q, box.lo, box.hi, F, CENTER_TOL, ROUNDING_SHRINK)
        if outcome == NOT_COCENTRED:
            offset = float(np.abs(q - box.center).max())
            raise ContractError(f"intersect_box needs co-centred sets; the centres differ by {offset:.3g}")
        if outcome == EMPTY_CUT:
            return None
        if outcome == INSIDE:
            return whole if whole is not None else Ellipsoid.from_factor(q, F)  # E inside the box: exact
        G = intersection_closed_forms(F, Finv, r)
        if not resolved(G, q):
            return None
        closed = Ellipsoid.from_factor(q, shrunk(G))
        if not (final and self.params["refine"] and (self.params["sdp"] or q.size >= INTERSECTION_MVIE_DIM)):
            return closed
        return self._refine_intersection(closed, q, F, Finv, r, G)

    def _refine_intersection(self, closed: Ellipsoid, q: np.ndarray, F: np.ndarray, Finv: np.ndarray,
                             r: np.ndarray, G: np.ndarray) -> Ellipsoid:
        """The larger of ``closed`` (factor G) and the maximum-volume ellipsoid of q + F B2
        intersected with q + [-r, r]: in z = F^{-1}(x - q) the slabs |p_i^T z| <= 1 with
        P = diag(r)^{-1} F, by ``IntersectionSDP`` (``sdp``) or ``intersection_mvie`` (started
        at the closed form scaled by MVIE_START), rescaled to pass the exact containment check."""
        n = q.size
        P = F / r[:, None]
        if self.params["sdp"]:
            sdp = self._intersection_sdp.get(n)
            if sdp is None:
                sdp = self._intersection_sdp[n] = IntersectionSDP(n, self._solver("intersection", n))
            C, status = sdp.solve(P)
            self.stats[f"intersection_sdp_{status}"] += 1
            kind = "intersection_sdp"
        else:
            C0 = MVIE_START * (Finv @ G)
            C = intersection_mvie(P, C0 @ C0.T)
            kind = "intersection_mvie"
        L_new = lower_factor(F @ C) if C is not None else None
        if L_new is None:
            self.stats[f"{kind}_failed"] += 1
            return closed
        # exact containment of q + L_new B2: in E iff ||F^{-1} L_new||_2 <= 1, in the box iff
        # every row norm ||L_new_i|| <= r_i; rescale so both hold with the margin
        worst = max(float(np.linalg.norm(Finv @ L_new, 2)), float((np.sqrt((L_new**2).sum(axis=1)) / r).max()))
        t = min(1.0, (1.0 - CONTAINMENT_MARGIN) / worst)
        if t < 1.0:
            self.stats[f"{kind}_rescaled"] += 1
        refined = Ellipsoid.from_lower(q, t * L_new)
        if refined.log_det_factor <= closed.log_det_factor or not resolved(refined.L, q):
            self.stats["intersection_closed_form_kept"] += 1
            return closed
        self.stats[f"{kind}_used"] += 1
        return refined

    def reduce(self, s: EllipsoidSet) -> EllipsoidSet:
        """Fixed size: nothing to reduce (exact)."""
        return s

    def size(self, s: EllipsoidSet) -> float:
        """Radius of the largest max-norm ball about the centre inside s (exact; for an
        ellipsoid above VERTEX_MAX_DIM the certified lower bound of ``inscribed_radius``)."""
        return s.inscribed_radius(self.center(s))

    # -- geometry ------------------------------------------------------------------------------
    def contains(self, s: EllipsoidSet, x: np.ndarray, tol: float = 1e-9) -> bool:
        return bool(s.gauge(np.asarray(x, float)) <= 1.0 + tol)

    def interval_hull(self, s: EllipsoidSet) -> Box:
        if isinstance(s, Ellipsoid):
            r = s.hull_radius()
            return Box(s.q - r, s.q + r)
        r = np.abs(s.G).sum(axis=1)
        return Box(s.c - r, s.c + r)

    def inscribed_radius(self, s: EllipsoidSet, x: np.ndarray) -> float:
        return s.inscribed_radius(x)

    def exact_inscribed_radius(self, s: EllipsoidSet, x: np.ndarray) -> float | None:
        """``inscribed_radius`` where it is exact: for a parallelotope, and for an ellipsoid up
        to VERTEX_MAX_DIM (``exact_inscribed``). Above it an ellipsoid's ``inscribed_radius`` is
        a lower bound, and the answer is that of ``SetBackend.exact_inscribed_radius`` for a
        backend without an exact one: None, its LP being limited to EXACT_INSCRIBED_MAX_DIM
        (< VERTEX_MAX_DIM) dimensions."""
        if isinstance(s, Parallelotope) or s.dim <= VERTEX_MAX_DIM:
            return s.inscribed_radius(x)
        return None

    def complexity(self, s: EllipsoidSet) -> dict[str, int]:
        """Stored numbers: centre plus the triangle of L (ellipsoid) or all of G (parallelotope)."""
        n = s.dim
        return {"parameters": n + (n * (n + 1) // 2 if isinstance(s, Ellipsoid) else n * n)}

    def project(self, s: EllipsoidSet, dims: tuple[int, int]) -> np.ndarray:
        if isinstance(s, Ellipsoid):
            return s.polygon(dims)
        idx = list(dims)
        return zonotope_polygon(s.c[idx], s.G[idx])

    def sample(self, s: EllipsoidSet, rng: np.random.Generator, count: int) -> np.ndarray:
        return s.sample(rng, count)

    def volume(self, s: EllipsoidSet) -> float:
        return s.volume()

    def support(self, s: EllipsoidSet, direction: np.ndarray) -> float:
        """h(l) = l^T q + ||L^T l|| (ellipsoid), l^T c + ||G^T l||_1 (parallelotope): exact."""
        d = np.asarray(direction, float)
        if isinstance(s, Ellipsoid):
            return float(s.support(d))
        return float(d @ s.c + np.abs(s.G.T @ d).sum())

    def center(self, s: EllipsoidSet) -> np.ndarray:
        return s.q if isinstance(s, Ellipsoid) else s.c

    def to_arrays(self, s: EllipsoidSet) -> dict[str, np.ndarray]:
        if isinstance(s, Ellipsoid):
            return {"q": s.q, "L": s.L}
        return {"c": s.c, "G": s.G}

    def from_arrays(self, arrays: Mapping[str, np.ndarray]) -> EllipsoidSet:
        """{"q", "L"} (or {"q", "Q"}) -> Ellipsoid; {"c", "G"} -> Parallelotope."""
        if "q" in arrays and "L" in arrays:
            return Ellipsoid.from_factor(arrays["q"], arrays["L"])
        if "q" in arrays and "Q" in arrays:
            return Ellipsoid(arrays["q"], arrays["Q"])
        if "c" in arrays and "G" in arrays:
            return Parallelotope(arrays["c"], arrays["G"])
        raise ShapeError(f"ellipsoid backend arrays need ('q', 'L'), ('q', 'Q') or ('c', 'G'); "
                         f"got {sorted(arrays)}")

    # -- the controller (eq. (15)) -------------------------------------------------------------
    def linear_encoding(self, s: EllipsoidSet) -> LinearEncoding:
        if isinstance(s, Parallelotope):
            return s.encoding()
        return super().linear_encoding(s)

    def step_solver(self, target: EllipsoidSet, input_box: Box, objective: str,
                    u_nominal: np.ndarray) -> StepSolver:
        """The exact SOCP solver for an ellipsoidal target; the HiGHS LP for a parallelotope."""
        if isinstance(target, Parallelotope):
            return super().step_solver(target, input_box, objective, u_nominal)
        return EllipsoidStepSolver(target.q, target.Linv, input_box.lo, input_box.hi, objective, u_nominal)

    def _solver(self, problem: str, n: int) -> str:
        """The conic solver for an SDP. "auto" (measured on the Dubins and quadrotor runs, see
        the module docstring): CLARABEL, except SCS for the difference SDP in n >= 4, where
        CLARABEL's answers come back "optimal_inaccurate" at several times SCS's cost."""
        if self.params["solver"] != "auto":
            return self.params["solver"]
        return "SCS" if problem == "difference" and n >= AUTO_SCS_DIM else "CLARABEL"

    @staticmethod
    def _check_ellipsoid(s: object) -> None:
        if not isinstance(s, (Ellipsoid, Parallelotope)):
            raise ContractError(f"the ellipsoid backend got a {type(s).__name__}, not one of its sets")
