"""The checks of a backend's claims: the fused ``candidate`` operator against the composition of
the backend's own operators (by its "candidate" tag), and ``exact_inscribed_radius``,
``volume`` and ``size`` against the oracles of the harness."""

from __future__ import annotations

from itertools import product
from typing import Any

import numpy as np

from ..backend import EXACT_INSCRIBED_MAX_DIM, LinearEncoding, SetBackend, Tag, as_step_difference, overridden_operators
from ..boxes import Box
from .harness import BOUNDARY_BAND, INSCRIBED_STEP, TOL, VOLUME_POINTS, VOLUME_SIGMAS, _Case, _encoding

CANDIDATE_SCALES = (1.0, 0.7, 0.49)
#: ``candidate_size`` and size(candidate) agree to this relative tolerance.
CANDIDATE_SIZE_TOL = 1e-6


def _candidate_steps(case: _Case, what: str) -> tuple[Any, list[tuple[Any, ...]]]:
    """The minuend and the arguments (w_bar, A_inv, t, G, box) of candidates of one step as
    Algorithm 1 makes them: w_bar, the input generators and the box shrinking by
    CANDIDATE_SCALES from one to the next, the box about the sum's centre."""
    be = case.be
    s = case.typical_set()
    rho = be.inscribed_radius(s, be.center(s))
    w0 = case.rng.uniform(0.05, 0.6, size=case.n) * rho
    A_inv, t = case.invertible(), case.rng.normal(size=case.n)
    G0 = 0.3 * case.rng.normal(size=(case.n, 2))
    phi0 = as_step_difference(be.difference(s))(w0)
    if phi0 is None:
        raise case.fail(what, f"the difference by a box of radius {w0} well inside an inscribed box of radius "
                              f"{rho} is empty")
    pre0 = be.minkowski_sum(be.affine_map(phi0, A_inv, t), np.zeros(case.n), G0)
    c = be.center(pre0)
    hull = be.interval_hull(pre0)
    r0 = np.maximum(hull.hi - c, c - hull.lo) * case.rng.uniform(0.4, 1.1, size=case.n)
    return s, [(f * w0, A_inv, t, f * G0, Box(c - f * r0, c + f * r0)) for f in CANDIDATE_SCALES]


def _check_candidate(case: _Case) -> None:
    """The fused ``candidate`` of a backend that overrides it, against the composition of its
    operators (the default ``SetBackend.candidate``), on candidates of one step as Algorithm 1
    makes them (``_candidate_steps``): one ``StepDifference`` for all. Phi must be the
    difference's set; R_k must lie in the composition's R_k (sampled points, by ``contains``
    and, with a ``linear_encoding``, by the exact membership LP; support functions), and
    equal it when the tag is exact."""
    be = case.be
    if "candidate" not in overridden_operators(be):
        return
    s, steps = _candidate_steps(case, "candidate")
    exact = Tag(be.tags["candidate"]) is Tag.EXACT
    fused_difference = as_step_difference(be.difference(s))
    composed_difference = as_step_difference(be.difference(s))
    for i, args in enumerate(steps):
        fused = be.candidate(fused_difference, *args)
        composed = SetBackend.candidate(be, composed_difference, *args)
        _compare_candidates(case, i, fused, composed, exact)
    case.report.count("candidate")


def _check_candidate_size(case: _Case) -> None:
    """``candidate_size`` of a backend that gives one, against size(R_k) of its ``candidate``
    (0 where that is empty) on the candidates of ``_candidate_steps``, each with a fresh
    ``StepDifference`` (so the fused operator builds R_k): equal within CANDIDATE_SIZE_TOL
    (relative), the rounding and certificates of the built set."""
    be = case.be
    if type(be).candidate_size is SetBackend.candidate_size:
        return
    s, steps = _candidate_steps(case, "candidate_size")
    for i, args in enumerate(steps):
        got = be.candidate_size(as_step_difference(be.difference(s)), *args)
        if got is None:
            continue
        rset, _ = be.candidate(as_step_difference(be.difference(s)), *args)
        want = be.size(rset) if rset is not None else 0.0
        if abs(got - want) > CANDIDATE_SIZE_TOL * (abs(want) + case.tol(want)):
            raise case.fail("candidate_size", f"candidate {i}: candidate_size {got:.12g} but the size of the "
                                              f"candidate's R_k is {want:.12g}")
    case.report.count("candidate_size")


def _compare_candidates(case: _Case, i: int, fused: Any, composed: tuple[Any, Any], exact: bool) -> None:
    """``_check_candidate`` for candidate i: (R_k, Phi) of the fused operator against the
    composition's."""
    from ..geometry import gauge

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
    from ..geometry import gauge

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
