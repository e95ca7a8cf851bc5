"""The per-operator soundness (and, where declared exact, exactness) checks of the kit: the
inner operators of eq. (13), the geometry queries, the controller, ``contains`` against the
support function and the exact membership LP, and the batched ``empty(w_bars)``."""

from __future__ import annotations

from itertools import product

import numpy as np

from ..backend import Tag, as_step_difference
from ..boxes import Box
from .harness import BOUNDARY_BAND, OUTSIDE_STEP, TOL, _box_support, _Case, _encoding, _support_point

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


def _check_contains(case: _Case) -> None:
    """contains against the support function (points just outside and just inside the set, in
    many directions) and, with a linear encoding, against the exact membership LP."""
    from ..geometry import gauge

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


