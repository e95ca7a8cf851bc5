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

- difference by [-w, w]: ellipsoid, inner: homothetic shrink in the loop; for the chosen
  candidate also the exact maximum-volume inscribed ellipsoid (SDP), the larger volume wins;
  parallelotope: Lemma 6 (exact for a box).
- affine map: exact for both.
- + zonotope <c, G_u>: ellipsoid, inner: closed-form best inner ellipsoid of a sum
  (docs/operators.md#ellipsoid-sum); parallelotope: the same, from its maximum-volume
  inscribed ellipsoid.
- intersect co-centred box: ellipsoid, inner: closed forms in the loop, the maximum-volume
  inscribed ellipsoid (SDP) for the chosen candidate; parallelotope: via its inscribed ellipsoid.
- reduce: exact (fixed size) for both.

size~ (Algorithm 1) is the radius of the largest max-norm ball about the centre inside the
set (closed form over sign patterns), the cross-backend common size. The controller problem
(eq. (15)) for an ellipsoidal target is an SOCP, solved exactly by ``EllipsoidStepSolver``.

Policy (measured on studies/dubins.toml, N = 259, one run each on a shared 2-core VM): closed
forms only, 3.6 s, inscribed radius of Lambda_0 0.0245; closed forms in the loop and the two
SDPs for the chosen candidate (the default), 4.9 s, 0.0311; the SDPs for every candidate,
67 s (under load), 0.0277 (larger sets at most k, but Algorithm 1's local maximum then picks
differently near k = 0). On the 6-D quadrotor the closed forms alone lose Lambda_k after 46
steps (the homothetic shrink is isotropic and the sets are thin), with the SDPs the chain
survives. CLARABEL solves the 3-D SDPs in ~5 ms; on the 6-D difference SDP it returns
"optimal_inaccurate" after 0.1-0.6 s where SCS takes ~50 ms, hence solver "auto".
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
    DifferenceSDP,
    EllipsoidStepSolver,
    IntersectionSDP,
    ball_image_radius,
    fit_scale,
    homothetic_scale,
    inner_zonotope_sum,
    intersection_closed_forms,
    lower_factor,
    resolved,
    support_signs,
)

from .ellipsoid_sets import Ellipsoid, EllipsoidSet, Parallelotope, shrunk

#: A Minkowski difference whose homothetic shrink leaves less than this is reported empty.
MIN_SHRINK = 1e-9
#: Box coordinates whose half-width moves a point of the normalized minuend by at most this
#: (w_i ||L^{-1} e_i|| <= NEGLIGIBLE_REACH, e.g. the one-ulp radii that stand for exact zeros)
#: leave the vertex enumeration; their total reach is subtracted from the shrink instead
#: (triangle inequality), which halves the vertex count per such coordinate.
NEGLIGIBLE_REACH = 1e-13
#: With solver "auto", the difference SDP goes to SCS from this dimension on (CLARABEL below).
AUTO_SCS_DIM = 4




#: The conic solvers of the SDPs ("auto": ``EllipsoidBackend._solver`` picks per problem).
SOLVERS = ("auto", "CLARABEL", "SCS")


def _solver_name(value: object) -> bool:
    """``value`` names one of SOLVERS, in any case."""
    return isinstance(value, str) and value.upper() in {s.upper() for s in SOLVERS}


class EllipsoidBackend(SetBackend[EllipsoidSet]):
    """Ellipsoids with guaranteed inner operators (module docstring; docs/operators.md#ellipsoid).

    Options: ``solver`` ("auto", or one cvxpy conic solver with PSD and exponential cones for
    every SDP: "CLARABEL" or "SCS") and ``refine`` (solve the maximum-volume SDPs for the candidate chosen by
    Algorithm 1; False keeps the closed forms only). ``stats`` counts how the refinements went.
    """

    name = "ellipsoid"
    description = ("ellipsoids q + L B2: homothetic / max-volume SDP difference, closed-form inner "
                   "sum, closed-form / max-volume SDP intersection, exact SOCP controller")
    exact_inscribed = True
    tags = {
        "from_box": Tag.EXACT,
        "difference": Tag.INNER,
        "affine_map": Tag.EXACT,
        "minkowski_sum": Tag.INNER,
        "intersect_box": Tag.INNER,
        "reduce": Tag.EXACT,
    }
    options = {"solver": Option("auto", accepts=_solver_name, accepts_text=f"one of {list(SOLVERS)} (any case)"),
               "refine": Option(True, choices=(True, False))}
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

        Ellipsoid: the homothetic shrink (``homothetic_scale``) over the distinct box vertices
        (``support_signs``), coordinates of negligible reach bounded separately (see
        NEGLIGIBLE_REACH); None if nothing (resolvable) is left. With ``final`` and ``refine``
        also the maximum-volume inscribed ellipsoid (``DifferenceSDP``), checked by
        ``ball_image_radius`` and shrunk until it passes; the larger volume is returned.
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
        Linv, L, q = minuend.Linv, minuend.L, minuend.q
        col_norms = np.sqrt((Linv**2).sum(axis=0))
        # resolved(s L, q) of ellipsoid_ops, for every s at once: s sigma_min(L) >= this
        least = RESOLUTION * (1.0 + np.abs(q).max()) / np.linalg.svd(L, compute_uv=False)[-1]

        def homothet(w_bar: np.ndarray) -> tuple[float, np.ndarray, float]:
            """(s, the distinct vertex images, the slack of the negligible coordinates)."""
            w_bar = np.asarray(w_bar, float)
            reach = w_bar * col_norms  # ||L^{-1} w_i e_i||: what coordinate i can move a point
            small = reach <= NEGLIGIBLE_REACH
            slack = float(reach[small].sum())  # triangle inequality bound of the small part
            images = (Linv * np.where(small, 0.0, w_bar)) @ support_signs(tuple(~small))
            return homothetic_scale(images) - slack, images, slack

        def empty(s: float) -> bool:
            return s <= MIN_SHRINK or s < least

        def shrink(w_bar: np.ndarray, final: bool = False) -> Ellipsoid | None:
            s, images, slack = homothet(w_bar)
            if empty(s):
                return None
            closed = Ellipsoid.from_factor(q, shrunk(s * L))
            if not (final and self.params["refine"]) or not images.any():
                return closed  # (a negligible box: the homothet is the maximum-volume set)
            return self._refine_difference(minuend, images, 1.0 - CONTAINMENT_MARGIN - slack, closed)

        return CallableDifference(shrink, lambda w_bars: np.array([empty(homothet(w)[0]) for w in w_bars],
                                                                  dtype=bool))

    def _refine_difference(self, minuend: Ellipsoid, images: np.ndarray, limit: float,
                           closed: Ellipsoid) -> Ellipsoid:
        n, V = images.shape
        key = (n, V)
        sdp = self._difference_sdp.get(key)
        if sdp is None:
            sdp = self._difference_sdp[key] = DifferenceSDP(n, V, self._solver("difference", n))
        C, status = sdp.solve(images)
        self.stats[f"difference_sdp_{status}"] += 1
        if C is None:
            self.stats["difference_sdp_failed"] += 1
            return closed
        L_new = lower_factor(minuend.L @ C)
        if L_new is None:
            self.stats["difference_sdp_failed"] += 1
            return closed
        # verify on the factor actually stored: E' + v inside E for every vertex v
        K = minuend.Linv @ L_new
        t = fit_scale(images, K, limit)
        if t < 1.0:
            self.stats["difference_sdp_shrunk"] += 1
        if t <= 0.0 or ball_image_radius(images, t * K).max() > limit:
            self.stats["difference_sdp_failed"] += 1
            return closed
        refined = Ellipsoid.from_factor(minuend.q, t * L_new)
        if refined.log_det_factor <= closed.log_det_factor or not resolved(refined.L, minuend.q):
            self.stats["difference_closed_form_kept"] += 1
            return closed
        self.stats["difference_sdp_used"] += 1
        return refined

    def affine_map(self, s: EllipsoidSet, M: np.ndarray, t: np.ndarray) -> EllipsoidSet:
        return s.affine_map(np.asarray(M, float), np.asarray(t, float))

    def minkowski_sum(self, s: EllipsoidSet, center: np.ndarray, generators: np.ndarray) -> Ellipsoid:
        """Inner ellipsoid of s + <center, generators> (``inner_zonotope_sum``). A
        parallelotope enters through its maximum-volume inscribed ellipsoid c + G B2 (the
        affine image of the cube's inscribed ball)."""
        G1 = s.L if isinstance(s, Ellipsoid) else s.G
        base = s.q if isinstance(s, Ellipsoid) else s.c
        F = inner_zonotope_sum(G1, np.asarray(generators, float))
        return Ellipsoid.from_factor(base + np.asarray(center, float), shrunk(F))

    def intersect_box(self, s: EllipsoidSet, box: Box, *, final: bool = False) -> Ellipsoid | None:
        """Inner ellipsoid of s intersected with a co-centred box
        (docs/operators.md#ellipsoid-box-intersection), recentred at the box's centre x~_k
        (``Ellipsoid.recentered``, inner).

        In the loop: the best of the closed forms (``intersection_closed_forms``); with
        ``final`` and ``refine``: also the maximum-volume inscribed ellipsoid
        (``IntersectionSDP``), rescaled to pass the exact containment check, larger volume wins.
        A parallelotope is replaced by its inscribed ellipsoid first."""
        out = self._intersect_about_center(s, box, final)
        return None if out is None else out.recentered(box.center)

    def _intersect_about_center(self, s: EllipsoidSet, box: Box, final: bool) -> Ellipsoid | None:
        """``intersect_box`` about the centre q of s, with the box about q inside ``box``."""
        if isinstance(s, Parallelotope):
            s = Ellipsoid.from_factor(s.c, s.G)
        q = s.q
        offset = np.abs(q - box.center)
        if offset.max() > CENTER_TOL * (1.0 + np.abs(q).max()):
            raise ContractError(f"intersect_box needs co-centred sets; the centres differ by {offset.max():.3g}")
        # Lemma 2: the box about q with radius r = radius - |center - q| is inside `box`;
        # min(hi - q, q - lo) is the same number with one rounding (relative) per entry
        r = np.minimum(box.hi - q, q - box.lo)
        if (r <= 0).any():
            return None
        if np.all(s.hull_radius() <= r * (1.0 - ROUNDING_SHRINK)):
            return s  # E inside the box: exact
        F = intersection_closed_forms(s.L, s.Linv, r)
        if not resolved(F, q):
            return None
        closed = Ellipsoid.from_factor(q, shrunk(F))
        if not (final and self.params["refine"]):
            return closed
        n = s.dim
        sdp = self._intersection_sdp.get(n)
        if sdp is None:
            sdp = self._intersection_sdp[n] = IntersectionSDP(n, self._solver("intersection", n))
        C, status = sdp.solve(s.L / r[:, None])
        self.stats[f"intersection_sdp_{status}"] += 1
        L_new = lower_factor(s.L @ C) if C is not None else None
        if L_new is None:
            self.stats["intersection_sdp_failed"] += 1
            return closed
        # exact containment of q + L_new B2: in E iff ||L^{-1} L_new||_2 <= 1, in the box iff
        # every row norm ||L_new_i|| <= r_i; rescale so both hold with the margin
        worst = max(float(np.linalg.norm(s.Linv @ L_new, 2)), float((np.sqrt((L_new**2).sum(axis=1)) / r).max()))
        t = min(1.0, (1.0 - CONTAINMENT_MARGIN) / worst)
        if t < 1.0:
            self.stats["intersection_sdp_rescaled"] += 1
        refined = Ellipsoid.from_factor(q, t * L_new)
        if refined.log_det_factor <= closed.log_det_factor or not resolved(refined.L, q):
            self.stats["intersection_closed_form_kept"] += 1
            return closed
        self.stats["intersection_sdp_used"] += 1
        return refined

    def reduce(self, s: EllipsoidSet) -> EllipsoidSet:
        """Fixed size: nothing to reduce (exact)."""
        return s

    def size(self, s: EllipsoidSet) -> float:
        """Radius of the largest max-norm ball about the centre inside s (exact)."""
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
