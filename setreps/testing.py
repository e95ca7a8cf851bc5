"""The conformance kit for set backends: ``check_backend(backend)``.

A plugin author runs it in their own tests, the way scikit-learn's ``check_estimator`` serves
third-party estimators::

    from setreps.testing import check_backend
    def test_my_backend():
        check_backend(MyBackend())

It checks the contract (declared tags, shapes), soundness of every inner operator and
exactness of every exact one on random cases (drawn by hypothesis with a fixed seed, so runs
are reproducible), the controller constraints and serialization round trips. Every built-in
backend passes it in the test suite. A failure raises ``AssertionError`` naming the check,
the dimension and the case seed.

Checks use only the public contract: ``sample`` (points of a set), ``contains`` and
``support`` (exact), so they hold the operators to their declared tags:

- inner ``op``: every sampled point of the result is in the exact result, and
  h_result(l) <= h_exact(l) for random directions l (a necessary condition of containment);
- exact ``op``: additionally the exact result's points (or support values) are reproduced.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import product
from typing import Any, Callable

import numpy as np

from .backend import SetBackend, Tag, check_contract
from .boxes import Box

#: Relative tolerance of the membership and support comparisons.
TOL = 1e-7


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
        raise case.fail("pontryagin_difference", f"empty for a box of radius {w} well inside an inscribed box of radius {rho}")
    verts = np.array(list(product(*[(-a, a) for a in w])))
    for z in be.sample(d, case.rng, 8):
        case.points_in("pontryagin_difference", s, z + verts, "z + v (v a vertex of W)")
    exact = Tag(be.tags["pontryagin_difference"]) is Tag.EXACT
    case.support_le("pontryagin_difference", lambda l: be.support(d, l) + np.abs(l) @ w,
                    lambda l: be.support(s, l), "h_D + h_W <= h_S")
    if exact:
        # exact: a point of S whose box translate fits is in D (test the centre shifted a bit)
        z = c + 0.2 * rho * case.rng.uniform(-1, 1, size=case.n)
        if all(be.contains(s, z + v, tol=0) for v in verts) and not be.contains(d, z, tol=TOL):
            raise case.fail("pontryagin_difference", "declared exact, but misses a point of the exact difference")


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


CHECKS: dict[str, Callable[[_Case], None]] = {
    "from_box": _check_from_box,
    "pontryagin_difference": _check_difference,
    "affine_map": _check_affine_map,
    "minkowski_sum": _check_minkowski_sum,
    "intersect_box": _check_intersect_box,
    "reduce": _check_reduce,
    "geometry": _check_geometry,
    "controller": _check_controller,
}


def check_backend(backend: SetBackend, *, dims: tuple[int, ...] = (2, 3), cases: int = 12,
                  seed: int = 0, checks: tuple[str, ...] | None = None) -> CheckReport:
    """Run the conformance checks on ``backend``; raise AssertionError on the first failure.

    ``cases`` random cases per check and dimension, drawn by hypothesis with ``seed`` (the same
    cases on every run). Returns which checks ran how often.
    """
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st

    backend = check_contract(backend)
    report = CheckReport(backend.name)
    selected = {k: v for k, v in CHECKS.items() if checks is None or k in checks}
    for n in dims:
        @settings(max_examples=cases, derandomize=True, database=None, deadline=None,
                  suppress_health_check=list(HealthCheck), phases=(Phase.generate,))
        @given(st.integers(min_value=0, max_value=2**31 - 1))
        def run(case_seed: int) -> None:
            for check in selected.values():
                check(_Case(backend, n, (seed * 1_000_003 + case_seed) % 2**32, report))

        run()
    return report
