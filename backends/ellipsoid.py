"""Ellipsoid backend: the backward recursion of Theorem 8 over ellipsoids
(docs/operators.md#ellipsoid).

Set classes:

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
from dataclasses import dataclass, field
from functools import cached_property
from math import gamma, pi
from typing import Mapping, Union

import cvxpy as cp
import numpy as np

from setreps.arrays import finite_array
from setreps.backend import CallableDifference, LinearEncoding, SetBackend, StepDifference, StepSolver, Tag
from setreps.boxes import Box
from setreps.tolerances import CENTER_TOL, needs_recentering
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
    log_abs_det_lower,
    lower_factor,
    orthant_signs,
    resolved,
    support_signs,
    triangular_inverse,
)

#: Relative asymmetry |Q - Q^T| tolerated in a user-given shape matrix (it is symmetrized).
SYMMETRY_TOL = 1e-10
#: A Minkowski difference whose homothetic shrink leaves less than this is reported empty.
MIN_SHRINK = 1e-9
#: Box coordinates whose half-width moves a point of the normalized minuend by at most this
#: (w_i ||L^{-1} e_i|| <= NEGLIGIBLE_REACH, e.g. the one-ulp radii that stand for exact zeros)
#: leave the vertex enumeration; their total reach is subtracted from the shrink instead
#: (triangle inequality), which halves the vertex count per such coordinate.
NEGLIGIBLE_REACH = 1e-13
#: With solver "auto", the difference SDP goes to SCS from this dimension on (CLARABEL below).
AUTO_SCS_DIM = 4
#: Vertices of the polygon inscribed in a projected ellipse (inscribed: inside the set).
POLYGON_VERTICES = 128


def _shrunk(F: np.ndarray) -> np.ndarray:
    return (1.0 - ROUNDING_SHRINK) * F


@dataclass(frozen=True, eq=False)
class Ellipsoid:
    """E(q, Q) = {x : (x - q)^T Q^{-1} (x - q) <= 1} = q + L B2 with Q = L L^T
    (docs/operators.md#ellipsoid).

    ``Q`` must be symmetric positive definite. ``Ellipsoid.from_factor(q, G)`` builds
    q + G B2 from any invertible square factor G without forming G G^T (better for thin sets).
    """

    q: np.ndarray
    Q: np.ndarray
    L: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        q = finite_array(self.q, "ellipsoid center", (None,))
        n = q.size
        Q = finite_array(self.Q, "ellipsoid shape matrix", (n, n))
        if np.abs(Q - Q.T).max(initial=0.0) > SYMMETRY_TOL * max(np.abs(Q).max(initial=0.0), 1e-300):
            raise InputError("ellipsoid shape matrix is not symmetric")
        try:
            L = np.linalg.cholesky(0.5 * (Q + Q.T))
        except np.linalg.LinAlgError:
            raise InputError("ellipsoid shape matrix is not positive definite (the set must be "
                             "full-dimensional)") from None
        if lower_factor(L) is None:
            raise InputError("ellipsoid shape matrix is numerically singular")
        self._set(q, L)

    def _set(self, q: np.ndarray, L: np.ndarray) -> None:
        L = np.array(L, dtype=float)
        L.setflags(write=False)
        Q = L @ L.T
        Q.setflags(write=False)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "L", L)
        object.__setattr__(self, "Q", Q)

    @classmethod
    def from_factor(cls, q: np.ndarray, G: np.ndarray) -> "Ellipsoid":
        """q + G B2 = E(q, G G^T) for an invertible square G (its Cholesky factor by QR)."""
        q = finite_array(q, "ellipsoid center", (None,))
        G = finite_array(G, "ellipsoid factor", (q.size, q.size))
        L = lower_factor(G)
        if L is None:
            raise InputError("ellipsoid factor is rank deficient (the set must be full-dimensional)")
        self = object.__new__(cls)
        self._set(q, L)
        return self

    @property
    def dim(self) -> int:
        return self.q.size

    @cached_property
    def Linv(self) -> np.ndarray:
        return triangular_inverse(self.L)

    @property
    def log_det_factor(self) -> float:
        """log det L = log vol(E) - log vol(B2)."""
        return log_abs_det_lower(self.L)

    def affine_map(self, M: np.ndarray, t: np.ndarray) -> "Ellipsoid":
        """M E(q, Q) + t = E(M q + t, M Q M^T) (exact for invertible M)."""
        return Ellipsoid.from_factor(M @ self.q + t, M @ self.L)

    def recentered(self, x: np.ndarray) -> "Ellipsoid | None":
        """An inner ellipsoid of E centred at x: x + (1 - sigma) L B2 with
        sigma = ||L^{-1}(x - q)|| (rounded up), or None if sigma >= 1.

        For ||z|| <= 1 - sigma, x + L z = q + L (L^{-1}(x - q) + z) with the bracket in B2.
        ``intersect_box`` recentres each step at x~_k, so the rounding offset of the centre
        (amplified by A_k^{-1} at every step) never compounds along the chain."""
        x = np.asarray(x, float)
        d = x - self.q
        if not needs_recentering(d, self.q):
            return self
        sigma = float(self.gauge(x)) * (1.0 + ROUNDING_SHRINK) + np.finfo(float).eps
        if sigma >= 1.0:
            return None
        return Ellipsoid.from_factor(x.copy(), (1.0 - sigma) * self.L)

    def support(self, directions: np.ndarray) -> np.ndarray | float:
        """h_E(l) = l^T q + ||L^T l|| (batched over rows of ``directions``)."""
        d = np.asarray(directions, float)
        return d @ self.q + np.linalg.norm(d @ self.L, axis=-1)

    def gauge(self, x: np.ndarray) -> np.ndarray | float:
        """||L^{-1}(x - q)||: <= 1 exactly on E (batched over rows)."""
        z = (np.asarray(x, float) - self.q) @ self.Linv.T
        return np.linalg.norm(z, axis=-1)

    def hull_radius(self) -> np.ndarray:
        """Half-widths of the interval hull: sqrt(Q_ii) = ||L_i||."""
        return np.sqrt((self.L**2).sum(axis=1))

    def volume(self) -> float:
        n = self.dim
        return float(pi ** (n / 2) / gamma(n / 2 + 1) * np.exp(self.log_det_factor))

    def inscribed_radius(self, x: np.ndarray) -> float:
        """The largest rho with x + rho [-1, 1]^n inside E (exact).

        The box is inside E iff its vertices are; for the vertex direction b = L^{-1} sigma and
        a = L^{-1}(x - q), ||a + rho b|| <= 1 holds exactly for rho in [0, rho_sigma] with
        rho_sigma the positive root of ||b||^2 rho^2 + 2 (a.b) rho + ||a||^2 - 1 = 0. About
        the centre (a = 0) this is 1 / max over the 2^(n-1) sign patterns of ||L^{-1} sigma||."""
        a = self.Linv @ (np.asarray(x, float) - self.q)
        a2 = float(a @ a)
        if a2 >= 1.0:
            return 0.0
        B = orthant_signs(self.dim, half=not np.any(a)) @ self.Linv.T
        b2 = (B**2).sum(axis=1)
        ab = B @ a
        rho = (-ab + np.sqrt(ab**2 + b2 * (1.0 - a2))) / b2
        return float(rho.min())

    def polygon(self, dims: tuple[int, int]) -> np.ndarray:
        """A polygon inscribed in the projection of E on ``dims`` (counter-clockwise).

        The projection is the ellipse E(q_P, P Q P^T) (exact); its POLYGON_VERTICES boundary
        points are joined, so the polygon lies inside the projected set."""
        idx = list(dims)
        F = np.linalg.cholesky(self.Q[np.ix_(idx, idx)])
        theta = np.linspace(0.0, 2.0 * pi, POLYGON_VERTICES, endpoint=False)
        return self.q[idx] + np.column_stack([np.cos(theta), np.sin(theta)]) @ F.T

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Half boundary points q + L d/||d||, half uniform interior points."""
        n = self.dim
        d = rng.normal(size=(count, n))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        k_bd = count // 2
        radius = np.r_[np.ones(k_bd), rng.uniform(size=count - k_bd) ** (1.0 / n)]
        return self.q + (d * radius[:, None]) @ self.L.T


@dataclass(frozen=True, eq=False)
class Parallelotope:
    """P = c + G B_inf^n with G (n, n) invertible: a zonotope with n generators."""

    c: np.ndarray
    G: np.ndarray

    def __post_init__(self) -> None:
        c = finite_array(self.c, "parallelotope center", (None,))
        G = finite_array(self.G, "parallelotope generators", (c.size, c.size))
        if lower_factor(G) is None:
            raise InputError("parallelotope generators are rank deficient")
        object.__setattr__(self, "c", c)
        object.__setattr__(self, "G", G)

    @property
    def dim(self) -> int:
        return self.c.size

    @cached_property
    def Ginv(self) -> np.ndarray:
        return np.linalg.inv(self.G)

    def affine_map(self, M: np.ndarray, t: np.ndarray) -> "Parallelotope":
        return Parallelotope(M @ self.c + t, M @ self.G)

    def gauge(self, x: np.ndarray) -> np.ndarray | float:
        """||G^{-1}(x - c)||_inf (batched over rows)."""
        return np.abs((np.asarray(x, float) - self.c) @ self.Ginv.T).max(axis=-1)

    def inscribed_radius(self, x: np.ndarray) -> float:
        """The largest rho with x + rho [-1, 1]^n inside P (exact): row i of G^{-1} needs
        |a_i| + rho ||(G^{-1})_i||_1 <= 1, a = G^{-1}(x - c)."""
        a = np.abs(self.Ginv @ (np.asarray(x, float) - self.c))
        if a.max() >= 1.0:
            return 0.0
        return float(((1.0 - a) / np.abs(self.Ginv).sum(axis=1)).min())

    def volume(self) -> float:
        return float(2.0**self.dim * abs(np.linalg.det(self.G)))

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """Half vertices (random sign patterns), half uniform points."""
        k_ext = count // 2
        lam = np.vstack([rng.choice((-1.0, 1.0), size=(k_ext, self.dim)),
                         rng.uniform(-1.0, 1.0, size=(count - k_ext, self.dim))])
        return self.c + lam @ self.G.T

    def encoding(self) -> LinearEncoding:
        """{x : -s <= G^{-1}(x - c) <= s} (for the controller LP of setreps.tracking_lp)."""
        n = self.dim
        H = np.vstack([self.Ginv, -self.Ginv])
        return LinearEncoding(Ex=np.zeros((0, n)), El=np.zeros((0, 0)), e=np.zeros(0), Px=H,
                              Pl=np.zeros((2 * n, 0)), p0=H @ self.c, p1=np.ones(2 * n))


EllipsoidSet = Union[Ellipsoid, Parallelotope]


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
                return Parallelotope(minuend.c, _shrunk(minuend.G * scale))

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
            closed = Ellipsoid.from_factor(q, _shrunk(s * L))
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
        return Ellipsoid.from_factor(base + np.asarray(center, float), _shrunk(F))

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
        closed = Ellipsoid.from_factor(q, _shrunk(F))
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
