"""The conformance kit for set backends: ``check_backend(backend)``, and its checks one by one.

A plugin author runs it in their own tests, the way scikit-learn's ``check_estimator`` serves
third-party estimators::

    from setreps.testing import check_backend
    def test_my_backend():
        check_backend(MyBackend())

``check_backend`` runs every check and raises one AssertionError listing each check that
failed. ``backend_checks(backend)`` yields the checks as (name, run) pairs, and the pytest
decorator ``parametrize_with_checks([MyBackend()])`` makes one test per check (as
scikit-learn's ``parametrize_with_checks``), so that pytest reports each failing check on its
own::

    from setreps.testing import parametrize_with_checks
    @parametrize_with_checks([MyBackend()])
    def test_my_backend(check):
        check()

It checks the contract (declared tags, shapes), soundness of every inner operator and
exactness of every exact one on random cases (drawn by hypothesis with a fixed seed, so runs
are reproducible), the controller constraints and serialization round trips. Every built-in
backend passes it in the test suite. A failure names the check, the dimension and the case
seed.

Checks use only the public contract: ``sample`` (points of a set), ``contains`` and
``support`` (exact), so they hold the operators to their declared tags:

- inner ``op``: every sampled point of the result is in the exact result, and
  h_result(l) <= h_exact(l) for random directions l (a necessary condition of containment);
- exact ``op``: additionally the exact result's points (or support values) are reproduced.

``contains`` itself is held to the support function: a support point stepped outward by the
factor 1 + ``OUTSIDE_STEP`` about the centre is certified outside (its l^T x exceeds h(l)) and
must be refused, the point stepped inward by the same factor must be accepted, and where the
backend has a ``linear_encoding`` its answers agree with the exact membership LP
(``setreps.geometry.gauge``) away from the boundary. The claims ``exact_inscribed_radius``,
``volume`` and ``size`` and the batched ``empty(w_bars)`` of the ``StepDifference`` are checked
against the same oracles, and a fused ``candidate`` operator (where the backend overrides it)
against the composition of the backend's own operators, by its "candidate" tag.

``smoke_chain(backend)`` is a different test: the last steps of a real study (the built-in
Dubins car by default) through Algorithm 1, reporting per step how much each operator of
eq. (13) shrank the set, and failing with the step and the operator when the chain collapses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterator

import numpy as np

from .backend import (
    EXACT_INSCRIBED_MAX_DIM,
    LinearEncoding,
    SetBackend,
    Tag,
    as_step_difference,
    check_contract,
    overridden_operators,
)
from .boxes import Box
from .errors import ContractError, EmptyBackwardSetError

if TYPE_CHECKING:
    from .problem import TrackingProblem
    from .studyfile import Study

#: Relative tolerance of the membership and support comparisons: ``contains(s, x, tol=TOL)``,
#: and support values compared up to TOL (1 + |value|). Enlargements below it are invisible.
TOL = 1e-7
#: A boundary point stepped by this factor (relative to its distance from the centre) outward
#: must be refused by ``contains``, inward accepted.
OUTSIDE_STEP = 1e-5
#: Gauges within this of 1 are not compared between ``contains`` and the membership LP.
BOUNDARY_BAND = 1e-6
#: x + rho (1 + INSCRIBED_STEP) [-1, 1]^n must stick out of the set when rho is claimed exact.
INSCRIBED_STEP = 1e-4
#: Uniform points of the interval hull in the Monte Carlo check of ``volume``.
VOLUME_POINTS = 300
#: Allowed deviation of the Monte Carlo volume fraction, in standard deviations (plus 2 points).
VOLUME_SIGMAS = 5.0
#: The built-in study of ``smoke_chain`` (a name ``setreps.studyfile.load_study`` resolves).
SMOKE_STUDY = "dubins"


@dataclass
class CheckReport:
    backend: str
    checks: dict[str, int] = field(default_factory=dict)

    def count(self, name: str) -> None:
        self.checks[name] = self.checks.get(name, 0) + 1


class _Case:
    """One random case: a dimension, a generator and the backend under test."""

    def __init__(self, backend: SetBackend, n: int, seed: int, report: CheckReport) -> None:
        self.be = backend
        self.n = n
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.report = report

    def fail(self, check: str, what: str) -> AssertionError:
        return AssertionError(f"check_backend({self.be.name!r}): {check} failed in R^{self.n} "
                              f"(case seed {self.seed}): {what}")

    def directions(self, count: int = 24) -> np.ndarray:
        d = self.rng.normal(size=(count, self.n))
        return np.vstack([np.eye(self.n), -np.eye(self.n), d / np.linalg.norm(d, axis=1, keepdims=True)])

    def tol(self, scale: float) -> float:
        return TOL * (1.0 + abs(scale))

    # -- random inputs in the shape the recursion produces -------------------------------------
    def box(self, center: np.ndarray | None = None, scale: float = 1.0) -> Box:
        c = self.rng.normal(size=self.n) if center is None else center
        r = scale * self.rng.uniform(0.3, 1.5, size=self.n)
        return Box(c - r, c + r)

    def invertible(self) -> np.ndarray:
        while True:
            M = np.eye(self.n) + 0.5 * self.rng.normal(size=(self.n, self.n))
            if np.linalg.cond(M) < 50:
                return M

    def typical_set(self) -> Any:
        """A set built like Lambda_k: a box, mapped, plus an input zonotope, intersected with a
        co-centred box, reduced (one or two rounds)."""
        be = self.be
        s = be.from_box(self.box())
        for _ in range(int(self.rng.integers(1, 3))):
            s = be.affine_map(s, self.invertible(), self.rng.normal(size=self.n))
            s = be.minkowski_sum(s, np.zeros(self.n), 0.3 * self.rng.normal(size=(self.n, 2)))
            c = be.center(s)
            hull = be.interval_hull(s)
            r = np.maximum(hull.hi - c, c - hull.lo) * self.rng.uniform(0.6, 1.2, size=self.n)
            s2 = be.intersect_box(s, Box(c - r, c + r))
            if s2 is None:
                raise self.fail("intersect_box", "a co-centred box intersection came out empty")
            s = be.reduce(s2)
        return s

    # -- primitive comparisons -------------------------------------------------------------------
    def points_in(self, check: str, s: Any, pts: np.ndarray, label: str) -> None:
        for p in pts:
            if not self.be.contains(s, p, tol=TOL):
                raise self.fail(check, f"{label}: point {np.round(p, 6).tolist()} is not in the exact set")

    def support_le(self, check: str, inner: Callable[[np.ndarray], float],
                   outer: Callable[[np.ndarray], float], label: str, equal: bool = False) -> None:
        for d in self.directions():
            a, b = inner(d), outer(d)
            if a > b + self.tol(b):
                raise self.fail(check, f"{label}: support {a:.9g} > {b:.9g} in direction {np.round(d, 4).tolist()}")
            if equal and abs(a - b) > 1e-6 * (1 + abs(b)):
                raise self.fail(check, f"{label}: declared exact, but support {a:.9g} != {b:.9g}")
        self.report.count(check)


def _box_support(box: Box, d: np.ndarray) -> float:
    return float(d @ box.center + np.abs(d) @ box.radius)


def _check_from_box(case: _Case) -> None:
    be, box = case.be, case.box()
    s = be.from_box(box)
    case.points_in("from_box", s, box.vertices(), "vertex of the box")
    if not np.all(box.contains(be.sample(s, case.rng, 16), tol=1e-9)):
        raise case.fail("from_box", "a sampled point lies outside the box")
    hull = be.interval_hull(s)
    if not (np.allclose(hull.lo, box.lo, atol=1e-8) and np.allclose(hull.hi, box.hi, atol=1e-8)):
        raise case.fail("from_box", f"interval hull {hull} != {box}")
    case.support_le("from_box", lambda d: be.support(s, d), lambda d: _box_support(box, d), "box", equal=True)


def _check_difference(case: _Case) -> None:
    be = case.be
    s = case.typical_set()
    c = be.center(s)
    rho = be.inscribed_radius(s, c)
    w = case.rng.uniform(0.05, 0.6, size=case.n) * rho
    d = be.difference(s)(w)
    if d is None:
        raise case.fail("difference", f"empty for a box of radius {w} well inside an inscribed box of radius {rho}")
    verts = np.array(list(product(*[(-a, a) for a in w])))
    for z in be.sample(d, case.rng, 8):
        case.points_in("difference", s, z + verts, "z + v (v a vertex of W)")
    exact = Tag(be.tags["difference"]) is Tag.EXACT
    case.support_le("difference", lambda l: be.support(d, l) + np.abs(l) @ w,
                    lambda l: be.support(s, l), "h_D + h_W <= h_S")
    if exact:
        # exact: a point of S whose box translate fits is in D (test the centre shifted a bit)
        z = c + 0.2 * rho * case.rng.uniform(-1, 1, size=case.n)
        if all(be.contains(s, z + v, tol=0) for v in verts) and not be.contains(d, z, tol=TOL):
            raise case.fail("difference", "declared exact, but misses a point of the exact difference")


def _check_affine_map(case: _Case) -> None:
    be = case.be
    s = case.typical_set()
    M, t = case.invertible(), case.rng.normal(size=case.n)
    r = be.affine_map(s, M, t)
    case.points_in("affine_map", r, be.sample(s, case.rng, 10) @ M.T + t, "image of a point of S")
    back = np.linalg.solve(M, (be.sample(r, case.rng, 10) - t).T).T
    case.points_in("affine_map", s, back, "preimage of a point of the result")
    case.support_le("affine_map", lambda l: be.support(r, l), lambda l: be.support(s, M.T @ l) + l @ t,
                    "h_{MS+t}(l) = h_S(M^T l) + l^T t", equal=True)


def _check_minkowski_sum(case: _Case) -> None:
    be = case.be
    s = case.typical_set()
    c, G = 0.1 * case.rng.normal(size=case.n), 0.3 * case.rng.normal(size=(case.n, 2))
    r = be.minkowski_sum(s, c, G)
    exact = Tag(be.tags["minkowski_sum"]) is Tag.EXACT
    case.support_le("minkowski_sum", lambda l: be.support(r, l),
                    lambda l: be.support(s, l) + l @ c + np.abs(G.T @ l).sum(), "h_R <= h_S + h_Z", equal=exact)


def _check_intersect_box(case: _Case) -> None:
    be = case.be
    s = case.typical_set()
    c = be.center(s)
    hull = be.interval_hull(s)
    r = np.maximum(hull.hi - c, c - hull.lo) * case.rng.uniform(0.4, 1.1, size=case.n)
    box = Box(c - r, c + r)
    out = be.intersect_box(s, box)
    if out is None:
        raise case.fail("intersect_box", "empty intersection of co-centred sets")
    pts = be.sample(out, case.rng, 12)
    case.points_in("intersect_box", s, pts, "point of the result in S")
    if not np.all(box.contains(pts, tol=1e-8 * (1 + np.abs(c).max()))):
        raise case.fail("intersect_box", "a point of the result lies outside the box")
    case.support_le("intersect_box", lambda l: be.support(out, l),
                    lambda l: min(be.support(s, l), _box_support(box, l)), "h_R <= min(h_S, h_box)")
    if Tag(be.tags["intersect_box"]) is Tag.EXACT:
        inside = [p for p in be.sample(s, case.rng, 24) if box.contains(p)]
        case.points_in("intersect_box", out, np.array(inside).reshape(-1, case.n), "point of S in the box (exact)")


def _check_reduce(case: _Case) -> None:
    be = case.be
    s = case.typical_set()
    r = be.reduce(s)
    case.points_in("reduce", s, be.sample(r, case.rng, 12), "point of the reduced set")
    case.support_le("reduce", lambda l: be.support(r, l), lambda l: be.support(s, l), "h_reduced <= h_S",
                    equal=Tag(be.tags["reduce"]) is Tag.EXACT)


def _check_geometry(case: _Case) -> None:
    be = case.be
    s = case.typical_set()
    c = be.center(s)
    size = be.size(s)
    if not (np.isfinite(size) and size > 0):
        raise case.fail("size", f"size of a full-dimensional set is {size}")
    rho = be.inscribed_radius(s, c)
    if not rho > 0:
        raise case.fail("inscribed_radius", f"{rho} for a full-dimensional set")
    case.points_in("inscribed_radius", s, c + rho * np.array(list(product((-1.0, 1.0), repeat=case.n))),
                   "vertex of the certified inscribed box")
    hull = be.interval_hull(s)
    pts = be.sample(s, case.rng, 20)
    if not np.all(hull.contains(pts, tol=1e-8 * (1 + np.abs(c).max()))):
        raise case.fail("interval_hull", "a point of the set lies outside its interval hull")
    for i in range(case.n):
        e = np.eye(case.n)[i]
        if abs(be.support(s, e) - hull.hi[i]) > 1e-6 * (1 + abs(hull.hi[i])):
            raise case.fail("interval_hull", f"upper bound {hull.hi[i]} is not tight (support {be.support(s, e)})")
    case.points_in("contains", s, pts, "sampled point")
    far = c + 10.0 * (hull.hi - hull.lo + 1.0)
    if be.contains(s, far):
        raise case.fail("contains", "a point far outside is reported inside")
    comp = be.complexity(s)
    if not (isinstance(comp, dict) and comp and all(isinstance(k, str) and isinstance(v, (int, np.integer))
                                                   for k, v in comp.items())):
        raise case.fail("complexity", f"expected a dict of counts, got {comp!r}")
    poly = np.asarray(be.project(s, (0, 1)))
    if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
        raise case.fail("project", f"expected a polygon (k >= 3, 2), got shape {poly.shape}")
    for d2 in case.rng.normal(size=(12, 2)):
        lifted = np.zeros(case.n)
        lifted[:2] = d2
        top = float((poly @ d2).max())
        if top > be.support(s, lifted) + case.tol(top):
            raise case.fail("project", "the polygon sticks out of the set's projection")
    back = be.from_arrays(be.to_arrays(s))
    case.support_le("serialization", lambda l: be.support(back, l), lambda l: be.support(s, l),
                    "round trip", equal=True)
    case.report.count("geometry")


def _check_controller(case: _Case) -> None:
    be = case.be
    s = case.typical_set()
    c = be.center(s)
    m = 2
    U = Box(-np.ones(m), np.ones(m))
    M = case.rng.normal(size=(case.n, m))
    u0 = case.rng.uniform(-0.5, 0.5, size=m)
    y = c - M @ u0
    for objective in ("inf", "tracking", "interior"):
        solver = be.step_solver(s, U, objective, np.zeros(m))
        sol = solver.solve(y, M)
        if sol is None:
            raise case.fail("controller", f"{objective}: infeasible although u0 = {u0} reaches the centre")
        if not U.contains(sol.u, tol=1e-8) or not be.contains(s, y + M @ sol.u, tol=TOL):
            raise case.fail("controller", f"{objective}: the input does not keep the next state in the target")
        far = c + 100.0 * (be.interval_hull(s).radius.max() + 1.0)
        if solver.solve(far, np.zeros((case.n, m))) is not None:
            raise case.fail("controller", f"{objective}: a solution for an unreachable target")
        if not solver.gauge(far, np.zeros((case.n, m))) > 1:
            raise case.fail("controller", f"{objective}: gauge <= 1 for a point far outside")
    case.report.count("controller")


def _encoding(be: SetBackend, s: Any) -> LinearEncoding | None:
    """The backend's linear encoding of s, or None where it has none (non-polyhedral sets)."""
    try:
        return be.linear_encoding(s)
    except ContractError:
        return None


def _support_point(be: SetBackend, s: Any, enc: LinearEncoding | None, l: np.ndarray) -> np.ndarray:
    """A point of s maximising l^T x: the support LP on the encoding, else the gradient of the
    support function by central differences (exact for a polytope at a generic l, O(h^2) for a
    smooth set)."""
    from .geometry import support_point

    if enc is not None:
        return support_point(enc, l)
    h = 1e-6 * np.linalg.norm(l)
    eye = np.eye(l.size)
    return np.array([(be.support(s, l + h * e) - be.support(s, l - h * e)) / (2 * h) for e in eye])


def _check_contains(case: _Case) -> None:
    """contains against the support function (points just outside and just inside the set, in
    many directions) and, with a linear encoding, against the exact membership LP."""
    from .geometry import gauge

    be = case.be
    s = case.typical_set()
    c = be.center(s)
    enc = _encoding(be, s)
    boundary = []
    for l in case.directions(8):
        h = be.support(s, l)
        p = _support_point(be, s, enc, l)
        reach = float(l @ (p - c))
        if not reach > 0:
            raise case.fail("contains", f"support point {np.round(p, 6).tolist()} is not beyond the centre "
                                        f"in direction {np.round(l, 4).tolist()}")
        out = c + (1.0 + OUTSIDE_STEP) * (p - c)
        if float(l @ out) - h < 0.5 * OUTSIDE_STEP * reach:
            continue  # the support point is not accurate enough to certify this one (smooth sets)
        if be.contains(s, out, tol=TOL):
            raise case.fail("contains", f"the point {np.round(out, 9).tolist()}, a support point in direction "
                                        f"{np.round(l, 4).tolist()} stepped outward by {OUTSIDE_STEP:g} about the "
                                        f"centre, is outside (l^T x > h(l)) but reported inside")
        inside = c + (1.0 - OUTSIDE_STEP) * (p - c)
        if not be.contains(s, inside, tol=TOL):
            raise case.fail("contains", f"the point {np.round(inside, 9).tolist()}, a support point stepped "
                                        f"inward by {OUTSIDE_STEP:g} about the centre, is reported outside")
        boundary.append(p)
    if enc is not None:
        for p in boundary:
            x = c + case.rng.uniform(0.5, 1.5) * (p - c) + 0.05 * case.rng.normal(size=case.n) * np.abs(p - c).max()
            g = gauge(enc, x)
            if abs(g - 1.0) > BOUNDARY_BAND and be.contains(s, x, tol=TOL) != (g < 1.0):
                raise case.fail("contains", f"contains says {not g < 1.0} at {np.round(x, 6).tolist()}, whose gauge "
                                            f"by the exact LP on linear_encoding is {g:.9g}")
    case.report.count("contains")


def _check_difference_empty(case: _Case) -> None:
    """The batched ``empty(w_bars)`` of the difference's ``StepDifference`` says True only
    where the difference itself is None (Algorithm 1 skips those candidates unbuilt), on w_bars
    from small to wider than the set; a difference by a box wider than the set must be empty."""
    be = case.be
    s = case.typical_set()
    c = be.center(s)
    hull = be.interval_hull(s)
    a = np.maximum(hull.hi - c, c - hull.lo)
    base = case.rng.uniform(0.3, 1.0, size=case.n)
    base /= base.max()
    w_bars = np.geomspace(1e-3, 1.5, 12)[:, None] * base * a
    difference = as_step_difference(be.difference(s))
    truth = np.array([difference(w) is None for w in w_bars])
    if not truth[-1]:
        raise case.fail("difference_empty", f"the difference by a box of radius {np.round(w_bars[-1], 6).tolist()}, "
                                            f"wider than the set (hull radius {np.round(a, 6).tolist()}), is not empty")
    flags = np.asarray(difference.empty(w_bars))
    if flags.shape != (len(w_bars),) or flags.dtype != bool:
        raise case.fail("difference_empty", f"empty(w_bars) for w_bars of shape {w_bars.shape} must return a "
                                            f"({len(w_bars)},) bool array, got {flags.dtype} {flags.shape}")
    wrong = np.flatnonzero(flags & ~truth)
    if wrong.size:
        i = int(wrong[0])
        raise case.fail("difference_empty", f"empty(w_bars) says True for w_bar = {np.round(w_bars[i], 6).tolist()}, "
                                            "but the difference is a set there (Algorithm 1 would skip a non-empty "
                                            "candidate)")
    case.report.count("difference_empty")


#: Scalings of the first candidate's w_bar, input generators and box in ``_check_candidate``
#: (the later candidates of Algorithm 1 are smaller boxes).
CANDIDATE_SCALES = (1.0, 0.7, 0.49)


def _check_candidate(case: _Case) -> None:
    """The fused ``candidate`` of a backend that overrides it, against the composition of its
    operators (the default ``SetBackend.candidate``), on candidates of one step as Algorithm 1
    makes them: one ``StepDifference`` for all, and w_bar, the input generators and the box
    shrinking from one to the next. Phi must be the difference's set; R_k must lie in the
    composition's R_k (sampled points, by ``contains`` and, with a ``linear_encoding``, by the
    exact membership LP; support functions), and equal it when the tag is exact."""
    be = case.be
    if "candidate" not in overridden_operators(be):
        return
    s = case.typical_set()
    rho = be.inscribed_radius(s, be.center(s))
    w0 = case.rng.uniform(0.05, 0.6, size=case.n) * rho
    A_inv, t = case.invertible(), case.rng.normal(size=case.n)
    G0 = 0.3 * case.rng.normal(size=(case.n, 2))
    exact = Tag(be.tags["candidate"]) is Tag.EXACT
    fused_difference = as_step_difference(be.difference(s))
    composed_difference = as_step_difference(be.difference(s))
    phi0 = composed_difference(w0)
    if phi0 is None:
        raise case.fail("candidate", f"the difference by a box of radius {w0} well inside an inscribed box of radius "
                                     f"{rho} is empty")
    pre0 = be.minkowski_sum(be.affine_map(phi0, A_inv, t), np.zeros(case.n), G0)
    c = be.center(pre0)
    hull = be.interval_hull(pre0)
    r0 = np.maximum(hull.hi - c, c - hull.lo) * case.rng.uniform(0.4, 1.1, size=case.n)
    for i, f in enumerate(CANDIDATE_SCALES):
        box = Box(c - f * r0, c + f * r0)
        args = (f * w0, A_inv, t, f * G0, box)
        fused = be.candidate(fused_difference, *args)
        composed = SetBackend.candidate(be, composed_difference, *args)
        _compare_candidates(case, i, fused, composed, exact)
    case.report.count("candidate")


def _compare_candidates(case: _Case, i: int, fused: Any, composed: tuple[Any, Any], exact: bool) -> None:
    """``_check_candidate`` for candidate i: (R_k, Phi) of the fused operator against the
    composition's."""
    from .geometry import gauge

    be = case.be
    if not (isinstance(fused, tuple) and len(fused) == 2) or (fused[0] is None) != (fused[1] is None):
        raise case.fail("candidate", f"candidate {i}: must return (R_k, Phi) or (None, None), got {fused!r}")
    (rset, phi), (rset_c, phi_c) = fused, composed
    if rset_c is None:
        if rset is not None:
            raise case.fail("candidate", f"candidate {i}: a set where the composition's R_k is empty")
        return
    if rset is None:
        if exact:
            raise case.fail("candidate", f"candidate {i}: declared exact, but empty where the composition's R_k "
                                         "is a set")
        return
    case.support_le("candidate", lambda l: be.support(phi, l), lambda l: be.support(phi_c, l),
                    f"candidate {i}: Phi is the difference's set", equal=True)
    pts = be.sample(rset, case.rng, 12)
    case.points_in("candidate", rset_c, pts, f"candidate {i}: point of R_k in the composition's R_k")
    enc = _encoding(be, rset_c)
    if enc is not None:
        worst = max(gauge(enc, p) for p in pts)
        if worst > 1.0 + BOUNDARY_BAND:
            raise case.fail("candidate", f"candidate {i}: a point of R_k has gauge {worst:.9g} > 1 in the "
                                         "composition's R_k by the exact LP on linear_encoding")
    case.support_le("candidate", lambda l: be.support(rset, l), lambda l: be.support(rset_c, l),
                    f"candidate {i}: h_R <= h_R(composition)", equal=exact)
    if exact:
        case.points_in("candidate", rset, be.sample(rset_c, case.rng, 12),
                       f"candidate {i}: point of the composition's R_k (declared exact)")


def _shrunk(case: _Case, s: Any, lam: float) -> Any:
    """A subset of s: c + lam (s - c), through the chain's own operators (exact affine map, a
    negligible input zonotope, the intersection with s's interval hull, reduction), so it is
    of the type ``size`` is applied to."""
    be = case.be
    c = be.center(s)
    hull = be.interval_hull(s)
    t = be.affine_map(s, lam * np.eye(case.n), (1.0 - lam) * c)
    t = be.minkowski_sum(t, np.zeros(case.n), 1e-6 * lam * np.diag(hull.radius))
    out = be.intersect_box(t, Box(c - hull.radius, c + hull.radius))
    if out is None:
        raise case.fail("size", f"the copy of a set shrunk by {lam} about its centre, intersected with the set's "
                                "interval hull, came out empty")
    return be.reduce(out)


def _check_exact_inscribed(case: _Case, s: Any, enc: LinearEncoding | None) -> None:
    """exact_inscribed_radius: the box fits, a box (1 + INSCRIBED_STEP) larger does not."""
    from .geometry import gauge

    be = case.be
    c = be.center(s)
    signs = np.array(list(product((-1.0, 1.0), repeat=case.n)))
    for x in (c, c + 0.3 * be.inscribed_radius(s, c) * case.rng.uniform(-1, 1, size=case.n)):
        rho = be.exact_inscribed_radius(s, x)
        if rho is None:
            return
        if not (np.isfinite(rho) and rho >= 0):
            raise case.fail("exact_inscribed_radius", f"{rho} about {np.round(x, 6).tolist()}")
        lower = be.inscribed_radius(s, x)
        if lower > rho + case.tol(rho):
            raise case.fail("exact_inscribed_radius", f"{rho:.9g} about {np.round(x, 6).tolist()}, below the "
                                                      f"certified inscribed_radius {lower:.9g}")
        case.points_in("exact_inscribed_radius", s, x + rho * signs, f"vertex of the claimed exact box (rho {rho:.9g})")
        if enc is not None:
            worst = max(gauge(enc, v) for v in x + rho * signs)
            if worst > 1.0 + BOUNDARY_BAND:
                raise case.fail("exact_inscribed_radius", f"a vertex of x + {rho:.9g} [-1, 1]^n has gauge {worst:.9g} "
                                                          "> 1 by the exact LP on linear_encoding")
        if case.n <= EXACT_INSCRIBED_MAX_DIM:
            bigger = x + rho * (1.0 + INSCRIBED_STEP) * signs
            if all(be.contains(s, v, tol=TOL) for v in bigger):
                raise case.fail("exact_inscribed_radius",
                                f"declared exact, but the box {1 + INSCRIBED_STEP:g} times larger "
                                f"(radius {rho * (1 + INSCRIBED_STEP):.9g}) still fits")
    case.report.count("exact_inscribed_radius")


def _check_volume(case: _Case, s: Any) -> None:
    """volume against the fraction of VOLUME_POINTS uniform points of the interval hull inside."""
    be = case.be
    v = be.volume(s)
    if v is None:
        return
    hull = be.interval_hull(s)
    hull_volume = float(np.prod(2.0 * hull.radius))
    p = v / hull_volume
    if not (np.isfinite(v) and 0 < p <= 1 + TOL):
        raise case.fail("volume", f"{v} for a full-dimensional set whose interval hull has volume {hull_volume:.9g}")
    pts = hull.sample(case.rng, VOLUME_POINTS)
    p_hat = float(np.mean([be.contains(s, x, tol=TOL) for x in pts]))
    allowed = VOLUME_SIGMAS * np.sqrt(p * (1 - p) / VOLUME_POINTS) + 2.0 / VOLUME_POINTS
    if abs(p_hat - p) > allowed:
        raise case.fail("volume", f"{v:.9g} is {p:.4f} of the interval hull, but {p_hat:.4f} of {VOLUME_POINTS} "
                                  f"uniform points of the hull are inside (allowed deviation {allowed:.4f})")
    case.report.count("volume")


def _check_size(case: _Case, s: Any) -> None:
    """size >= 0, monotone under inclusion (s and two shrunk copies), and vanishing as the set
    shrinks to a point (Algorithm 1 scores an empty candidate 0)."""
    be = case.be
    sizes = [be.size(s), be.size(_shrunk(case, s, 0.5)), be.size(_shrunk(case, s, 0.01))]
    if not all(np.isfinite(z) and z >= 0 for z in sizes):
        raise case.fail("size", f"sizes {sizes} of a set and its copies shrunk by 0.5 and 0.01: a size must be "
                                "finite and >= 0 (an empty candidate scores 0)")
    if not (sizes[2] <= sizes[1] + case.tol(sizes[1]) and sizes[1] <= sizes[0] + case.tol(sizes[0])):
        raise case.fail("size", f"not monotone under inclusion: {sizes} for a set and its copies shrunk by 0.5 "
                                "and 0.01 (larger must be bigger)")
    if not sizes[2] <= 0.1 * sizes[0]:
        raise case.fail("size", f"the copy shrunk by 0.01 has size {sizes[2]:.6g}, the set {sizes[0]:.6g}: size must "
                                "vanish as the set shrinks to a point (an empty candidate scores 0)")
    case.report.count("size")


def _check_claims(case: _Case) -> None:
    """exact_inscribed_radius, volume and size, on one typical set."""
    s = case.typical_set()
    _check_exact_inscribed(case, s, _encoding(case.be, s))
    _check_volume(case, s)
    _check_size(case, s)


CHECKS: dict[str, Callable[[_Case], None]] = {
    "from_box": _check_from_box,
    "difference": _check_difference,
    "affine_map": _check_affine_map,
    "minkowski_sum": _check_minkowski_sum,
    "intersect_box": _check_intersect_box,
    "reduce": _check_reduce,
    "geometry": _check_geometry,
    "controller": _check_controller,
    "contains": _check_contains,
    "difference_empty": _check_difference_empty,
    "claims": _check_claims,
    "candidate": _check_candidate,
}

#: A backend for the kit: an instance (shared by every check), or a factory of no arguments (a
#: ``SetBackend`` class, a function) that builds a fresh instance for each check.
BackendSpec = SetBackend | Callable[[], SetBackend]


def _instance(backend: BackendSpec) -> SetBackend:
    """The instance ``backend`` stands for, refused with ContractError if its tags are not allowed."""
    return check_contract(backend if isinstance(backend, SetBackend) else backend())


def _run_cases(selected: dict[str, Callable[[_Case], None]], backend: SetBackend, dims: tuple[int, ...],
               cases: int, seed: int, report: CheckReport) -> None:
    """The ``selected`` checks on ``cases`` random cases per dimension of ``dims``, drawn by
    hypothesis with ``seed`` (the same cases on every run: hypothesis derives its derandomized
    draws from the source of ``run``, so editing ``run`` changes every case)."""
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st

    def cases_in(n: int) -> Callable[[], None]:
        @settings(max_examples=cases, derandomize=True, database=None, deadline=None,
                  suppress_health_check=list(HealthCheck), phases=(Phase.generate,))
        @given(st.integers(min_value=0, max_value=2**31 - 1))
        def run(case_seed: int) -> None:
            for check in selected.values():
                check(_Case(backend, n, (seed * 1_000_003 + case_seed) % 2**32, report))

        return run

    for n in dims:
        cases_in(n)()


def backend_checks(backend: BackendSpec, *, dims: tuple[int, ...] = (2, 3), cases: int = 12, seed: int = 0,
                   checks: tuple[str, ...] | None = None,
                   report: CheckReport | None = None) -> Iterator[tuple[str, Callable[[], None]]]:
    """The checks of ``check_backend``, one at a time: (name, run) for each name of ``CHECKS``
    (those in ``checks`` only, if given), where ``run()`` runs that check on ``cases`` random
    cases per dimension and raises AssertionError naming the check, the dimension and the case
    seed at its first failure (ContractError if the backend's tags are not allowed). Nothing
    runs until ``run`` is called. ``report`` (if given) counts what ran."""
    if checks is not None and set(checks) - set(CHECKS):
        raise ValueError(f"unknown check(s) {sorted(set(checks) - set(CHECKS))}; known: {list(CHECKS)}")
    for name, check in CHECKS.items():
        if checks is None or name in checks:
            yield name, _bound_check(name, check, backend, dims, cases, seed, report)


def _bound_check(name: str, check: Callable[[_Case], None], backend: BackendSpec, dims: tuple[int, ...],
                 cases: int, seed: int, report: CheckReport | None) -> Callable[[], None]:
    """The check ``name`` on the instance ``backend`` stands for, as a function of no arguments."""
    def run() -> None:
        be = _instance(backend)
        _run_cases({name: check}, be, dims, cases, seed, report if report is not None else CheckReport(be.name))

    run.__name__ = run.__qualname__ = f"check_{name}"
    return run


def _describe(exc: BaseException) -> str:
    """An exception as report lines: an AssertionError of the kit by its message, anything else
    with its type; an exception group by its members."""
    if isinstance(exc, BaseExceptionGroup):
        return "\n".join(_describe(e) for e in exc.exceptions)
    return str(exc) if isinstance(exc, AssertionError) else f"{type(exc).__name__}: {exc}"


def check_backend(backend: BackendSpec, *, dims: tuple[int, ...] = (2, 3), cases: int = 12,
                  seed: int = 0, checks: tuple[str, ...] | None = None) -> CheckReport:
    """Run every conformance check on ``backend`` (``backend_checks``) and return which checks
    ran how often; if any failed, raise one AssertionError listing every failed check (each
    with its first failure: the check, the dimension and the case seed), chained to the first.

    ``cases`` random cases per check and dimension, drawn by hypothesis with ``seed`` (the same
    cases on every run). A backend whose tags are not allowed is refused with ContractError
    before any check runs.
    """
    be = _instance(backend)
    report = CheckReport(be.name)
    failures: list[tuple[str, Exception]] = []
    ran = 0
    for name, run in backend_checks(backend, dims=dims, cases=cases, seed=seed, checks=checks, report=report):
        ran += 1
        try:
            run()
        except Exception as exc:  # every failing check is reported, not only the first
            failures.append((name, exc))
    if failures:
        lines = [f"check_backend({be.name!r}): {len(failures)} of {ran} checks failed "
                 f"({', '.join(name for name, _ in failures)}):"]
        lines += [f"- {name}: " + _describe(exc).replace("\n", "\n  ") for name, exc in failures]
        raise AssertionError("\n".join(lines)) from failures[0][1]
    return report


def parametrize_with_checks(backends: "list[BackendSpec] | tuple[BackendSpec, ...]", **options: Any) -> Any:
    """A pytest decorator (as scikit-learn's ``parametrize_with_checks``): the decorated test,
    whose one argument is ``check``, runs once per backend and check of ``backend_checks``
    (``options``: its keywords), with ids ``BACKEND-CHECK``, so that pytest reports each failing
    check on its own::

        @parametrize_with_checks([MyBackend()])
        def test_my_backend(check):
            check()
    """
    import pytest

    params = []
    for backend in backends:
        name = (backend if isinstance(backend, SetBackend) else backend()).name
        params += [pytest.param(run, id=f"{name}-{check}") for check, run in backend_checks(backend, **options)]
    return pytest.mark.parametrize("check", params)


#: The stages of eq. (13) in ``smoke_chain``'s ratios. ``affine_map`` is exact and its value
#: need not be of the type ``size`` takes (the box backend's is an ``AffineBox``), so its stretch
#: by A_k^{-1} is counted in the ``minkowski_sum`` stage that follows it.
SMOKE_STAGES = ("difference", "minkowski_sum", "intersect_box", "reduce")


@dataclass
class SmokeStep:
    """One step k of ``smoke_chain``: Algorithm 1's candidate (-1 if none was non-empty), the
    size of Lambda_{k+1} and, per stage of eq. (13), size after / size before (0 where the
    stage came out empty; missing after it)."""

    k: int
    candidate: int
    size_before: float
    ratios: dict[str, float]


@dataclass
class SmokeReport:
    """What ``smoke_chain`` saw: one ``SmokeStep`` per step, from k = N-1 down."""

    backend: str
    study: str
    steps: list[SmokeStep]

    def worst(self) -> tuple[int, str, float]:
        """(k, stage, ratio) of the stage that shrank the set most over the chain (of the stages
        that did not come out empty; (-1, "", 1.0) if there are none)."""
        shrunk = [(st.k, op, r) for st in self.steps for op, r in st.ratios.items() if r > 0]
        return min(shrunk, key=lambda t: t[2]) if shrunk else (-1, "", 1.0)

    def message(self) -> str:
        """A line per step (the ratio of every stage) and the stage that shrank the set most."""
        lines = [f"smoke_chain({self.backend!r}) on {self.study}: size ratio after/before each operator of eq. (13)"]
        for st in self.steps:
            ratios = ", ".join(f"{op} {r:.3g}" for op, r in st.ratios.items())
            lines.append(f"  k={st.k}: size(Lambda_k+1) {st.size_before:.4g}; candidate {st.candidate}; {ratios}")
        k, op, r = self.worst()
        if op:
            lines.append(f"  the set shrank most at k={k}, in {op} (x{r:.3g})")
        return "\n".join(lines)


def _stage_ratios(be: SetBackend, problem: "TrackingProblem", k: int, lambda_next: Any, w_bar: np.ndarray,
                  rx: np.ndarray, ru: np.ndarray, final: bool) -> tuple[dict[str, float], Any]:
    """The stages of eq. (13) (the composition that is ``SetBackend.candidate``'s default,
    then the reduction), with size after / size before of each; stops at the first empty stage (ratio 0). Returns the
    ratios and Lambda_k (None if a stage was empty)."""
    ratios: dict[str, float] = {}
    before = be.size(lambda_next)

    def record(op: str, value: Any) -> bool:
        nonlocal before
        after = 0.0 if value is None else be.size(value)
        ratios[op] = after / before if before > 0 else 0.0
        before = after
        return value is not None

    phi = be.difference(lambda_next)(w_bar, final=final)
    if not record("difference", phi):
        return ratios, None
    A_inv, t, a_inv_b = problem.lin.preimage(k)
    pre = be.minkowski_sum(be.affine_map(phi, A_inv, t), np.zeros(problem.system.n), a_inv_b * ru)
    record("minkowski_sum", pre)
    x = problem.traj.x[k]
    out = be.intersect_box(pre, Box(x - rx, x + rx), final=final)
    if not record("intersect_box", out):
        return ratios, None
    reduced = be.reduce(out)
    record("reduce", reduced)
    return ratios, reduced


def smoke_chain(backend: SetBackend | str, study: "str | Path | Study" = SMOKE_STUDY,
                steps: int = 12) -> SmokeReport:
    """The last ``steps`` steps of a real study's backward recursion (Theorem 8 with
    Algorithm 1 and the study's N_sc,max and delta_sc), one step at a time. ``backend`` is an
    instance (used as it is) or a registered name (built with the study's options for it).

    A backend can pass ``check_backend`` (every operator sound) and still collapse to an empty
    set on a real problem, when an inner operator gives away too much. This reports, per step,
    the ratio size after / size before of each stage of eq. (13) (``SMOKE_STAGES``); if a step
    has no non-empty candidate it raises AssertionError naming the step, the stage that came
    out empty (tried with Algorithm 1's first candidate, the full tubes) and the stage that
    shrank the set most before that.
    """
    from .recursion import CandidateErrorBoxes, optimized_boxes
    from .run import backward_options, build_problem, make_backend
    from .studyfile import Study, load_study

    study = study if isinstance(study, Study) else load_study(study)
    be = make_backend(study, backend) if isinstance(backend, str) else check_contract(backend)
    problem = build_problem(study)
    n, N = problem.system.n, problem.N
    factors = backward_options(study, progress=False).factors(n + problem.system.m)
    errors = CandidateErrorBoxes(problem, factors, steps=steps)
    report = SmokeReport(be.name, study.name, [])
    lam = be.from_box(problem.tubes.state_box(N))
    for k in range(N - 1, max(N - 1 - steps, -1), -1):
        try:
            i, _, _, w_bar, radii, _, _, final = optimized_boxes(be, problem, k, lam, factors, errors)
        except EmptyBackwardSetError:
            radii = errors.radii(k, 0, 1)[0]
            ratios, _ = _stage_ratios(be, problem, k, lam, errors.rows(k, 1)[0], radii[:n], radii[n:], False)
            report.steps.append(SmokeStep(k, -1, be.size(lam), ratios))
            emptied = next((op for op, r in ratios.items() if r == 0.0), None)
            what = f"{emptied} came out empty" if emptied else "every stage is non-empty, but of size 0"
            raise AssertionError(
                f"smoke_chain({be.name!r}): the backward set collapsed at step k={k} of {study.name} "
                f"({N - k} steps from the end): no candidate of Algorithm 1 is non-empty; with the full tubes "
                f"(candidate 0), {what}.\n{report.message()}") from None
        ratios, reduced = _stage_ratios(be, problem, k, lam, w_bar, radii[:n], radii[n:], final)
        if reduced is None:
            raise ContractError(f"{be.name}: step k={k} re-evaluated with Algorithm 1's choice is empty "
                                "(the operators are not deterministic)")
        report.steps.append(SmokeStep(k, i, be.size(lam), ratios))
        lam = reduced
    return report
