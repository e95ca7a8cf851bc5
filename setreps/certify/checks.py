"""The checks of the certificate (``setreps.certify``): properties (i) and (ii) and the
construction's invariants on the sets, property (iii) at sampled points of every Lambda_k,
and closed-loop rollouts; violations and margins are collected in ``Findings``."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Any, Callable

import numpy as np

from ..backend import SetBackend
from ..boxes import Box
from ..errors import ControllerError, SolverError
from ..geometry import support_point
from ..lp.highs import solve_lp
from ..tolerances import GAUGE_TOL
from .gauges import LinearGauge, box_vertices, robust_step
from .loading import LoadedRun

#: Relative slack of "interval hull inside a box" (the hull |G| 1 is rounded to nearest).
BOX_TOL = 1e-9
#: Violations listed in full in the report (all are counted).
MAX_LISTED = 50
#: Samples searched for a witness point of a non-polyhedral set (unsafe / outside checks).
WITNESS_SAMPLES = 512
#: Random directions (beyond the 2n axis directions) of the extreme points per step.
EXTREME_DIRECTIONS = 6

DISTURBANCES = ("uniform", "vertex", "adversarial")


@dataclass
class Findings:
    """Violations (all counted, the first MAX_LISTED listed) and margins, by section."""

    counts: dict[str, int] = field(default_factory=dict)
    listed: list[dict[str, Any]] = field(default_factory=list)
    margins: dict[str, float] = field(default_factory=dict)

    def violation(self, check: str, k: int, point: np.ndarray | None, detail: str, **extra: Any) -> None:
        self.counts[check] = self.counts.get(check, 0) + 1
        if len(self.listed) < MAX_LISTED:
            self.listed.append({"check": check, "k": int(k),
                                "point": None if point is None else [float(v) for v in np.ravel(point)],
                                "detail": detail, **extra})

    def margin(self, name: str, value: float) -> None:
        self.margins[name] = min(self.margins.get(name, np.inf), float(value))

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def _box_margin(hull: Box, box: Box) -> tuple[float, int, str]:
    """min over coordinates of the gap between hull and box, relative to the box's radius
    (negative: the hull sticks out), with the coordinate and side of the minimum."""
    scale = np.maximum(box.radius, np.finfo(float).tiny)
    gaps = np.r_[(box.hi - hull.hi) / scale, (hull.lo - box.lo) / scale]
    j = int(np.argmin(gaps))
    n = hull.dim
    return float(gaps[j]), j % n, "upper" if j < n else "lower"


def _witness(backend: SetBackend, s: Any, gauge, direction: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A point of s extreme in ``direction``: the support point (LP) of a polyhedral set, else
    the best of WITNESS_SAMPLES sampled points."""
    if isinstance(gauge, LinearGauge):
        return support_point(gauge.enc, direction)
    pts = backend.sample(s, rng, WITNESS_SAMPLES)
    return pts[int(np.argmax(pts @ direction))]


def _min_gauge_over_box(gauge: LinearGauge, box: Box) -> tuple[float, np.ndarray | None]:
    """min over x in the box of the gauge of x (an LP in the set's scaled coordinates): > 1
    certifies that the set misses the box; otherwise the minimiser is a common point."""
    se = gauge.se
    n, q, ne, npr = se.c.size, se.q, se.e.size, se.p0.size
    nv = n + q + 1
    A_eq = np.hstack([se.eqZ, se.eqL, np.zeros((ne, 1))])
    A_ub = np.hstack([se.ubZ, se.ubL, -se.p1[:, None]])
    lb = np.r_[se.z(box.lo), np.full(q, -np.inf), 0.0]
    ub = np.r_[se.z(box.hi), np.full(q + 1, np.inf)]
    cost = np.zeros(nv)
    cost[-1] = 1.0
    res = solve_lp(cost, A_ub if npr else None, se.p0 if npr else None, A_eq if ne else None,
                   se.e if ne else None, lb=lb, ub=ub, where="certificate unsafe-box LP")
    if res.status == "infeasible":
        return np.inf, None
    if not res.optimal:
        raise SolverError(f"certificate unsafe-box LP: {res.status}", status=res.status)
    assert res.x is not None  # an optimal LP has a solution
    return float(res.x[-1]), se.c + se.d * res.x[:n]


def separating_direction(backend: SetBackend, s: Any, box: Box) -> float:
    """max over unit l of (min_{x in box} l^T x - h_s(l)) / (h_s(l) - l^T c): > 0 is a separating
    hyperplane (the relative growth of s about its centre c that would reach the box). Searched
    from the direction towards the box's point nearest c (Nelder-Mead on the sphere); every value
    is an exact support evaluation, so a positive result is a certificate."""
    from scipy.optimize import minimize

    c = np.asarray(backend.center(s), float)
    p = np.clip(c, box.lo, box.hi)

    def gap(v: np.ndarray) -> float:
        norm = float(np.linalg.norm(v))
        if norm == 0:
            return -np.inf
        l = v / norm
        h = backend.support(s, l)
        extent = max(h - float(l @ c), np.finfo(float).tiny)
        return float(l @ box.center - np.abs(l) @ box.radius - h) / extent

    start = p - c if np.any(p != c) else np.ones_like(c)
    res = minimize(lambda v: -gap(v), start, method="Nelder-Mead",
                   options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 400 * c.size})
    return max(gap(start), -float(res.fun))


def check_sets(run: LoadedRun, gauges: list, findings: Findings, rng: np.random.Generator) -> None:
    """(i), (ii) and the construction's invariants, exactly (``setreps.certify``)."""
    be, spec, N, n = run.backend, run.study.spec, run.N, run.traj.n
    eye = np.eye(n)
    for k, s in enumerate(run.sets):
        hull = be.interval_hull(s)
        boxes = [("operating", "Xo", spec.operating)]
        boxes.append(("target", "Xt", spec.target) if k == N else ("state_box", f"T_x,{k}", run.state_box(k)))
        for check, label, box in boxes:
            margin, i, side = _box_margin(hull, box)
            findings.margin(check, margin)
            if margin < -BOX_TOL:
                d = eye[i] if side == "upper" else -eye[i]
                findings.violation(check, k, _witness(be, s, gauges[k], d, rng),
                                   f"Lambda_{k} leaves {label} on the {side} side of x{i + 1}, by "
                                   f"{-margin:.3g} times the radius of {label}")
        for j, bad in enumerate(spec.unsafe):
            # separation, as the relative growth of Lambda_k that would reach the box: the
            # interval hulls first, then an exact LP or a separating hyperplane
            gaps = np.r_[bad.lo - hull.hi, hull.lo - bad.hi] / np.maximum(np.r_[hull.radius, hull.radius],
                                                                          np.finfo(float).tiny)
            if gaps.max() > 0:
                findings.margin("unsafe", gaps.max())
                continue
            g = gauges[k]
            if isinstance(g, LinearGauge):
                value, point = _min_gauge_over_box(g, bad)
                findings.margin("unsafe", value - 1.0)
                if value <= 1.0 + GAUGE_TOL:
                    findings.violation("unsafe", k, point, f"Lambda_{k} meets unsafe box {j + 1} "
                                       f"(min gauge over the box {value:.6g} <= 1)")
                continue
            gap = separating_direction(be, s, bad)
            findings.margin("unsafe", gap)
            if gap <= 0:
                pts = be.sample(s, rng, WITNESS_SAMPLES)
                inside = pts[bad.contains(pts)]
                findings.violation("unsafe", k, inside[0] if len(inside) else None,
                                   f"Lambda_{k} meets unsafe box {j + 1}" if len(inside) else
                                   f"no separating hyperplane found between Lambda_{k} and unsafe box {j + 1}")
    for k in range(N):
        margin, i, side = _box_margin(run.input_box(k), spec.inputs)
        findings.margin("input_box", margin)
        if margin < -BOX_TOL:
            findings.violation("input_box", k, run.input_box(k).center,
                               f"T_u,{k} leaves U in u{i + 1} ({side} side)")
    g0 = gauges[0](run.traj.x[0])
    findings.margin("initial", 1.0 - g0)
    if g0 > 1.0 + GAUGE_TOL:
        findings.violation("initial", 0, run.traj.x[0], f"x~_0 is not in Lambda_0 (gauge {g0:.6g})")


def _points(run: LoadedRun, k: int, gauge, count: int, rng: np.random.Generator) -> np.ndarray:
    """Extreme points (support points in the 2n axis and EXTREME_DIRECTIONS random directions)
    of a polyhedral Lambda_k and ``count`` points from ``backend.sample``; for a non-polyhedral
    set, as many points from ``backend.sample`` (whose sets sample their boundary too)."""
    be, s, n = run.backend, run.sets[k], run.traj.n
    extreme = 2 * n + EXTREME_DIRECTIONS
    if not isinstance(gauge, LinearGauge):
        return be.sample(s, rng, count + extreme)
    dirs = np.vstack([np.eye(n), -np.eye(n), rng.normal(size=(EXTREME_DIRECTIONS, n))])
    return np.vstack([np.array([support_point(gauge.enc, d) for d in dirs]), be.sample(s, rng, count)])


def _step_margin(run: LoadedRun, k: int, x: np.ndarray, target, lp, vertices: np.ndarray,
                 controller_fn: Callable[[], Any]) -> tuple[float, str]:
    """1 - the gauge of the robust next state f(x, u) + W in Lambda_{k+1}, and how u was found
    (``lp``: the exact robust LP over T_u,k; else the run's controller, whose input must lie
    in U). -inf if the controller fails."""
    system, spec = run.study.system, run.study.spec
    if lp is not None:
        f0, f1 = system.f0_f1_point(x)
        s_star, _ = lp(f0, f1)
        return 1.0 - s_star, f"no u in T_u,{k} keeps f(x, u) + W inside Lambda_{k + 1}"
    try:
        u = controller_fn().solve(x, k).u
    except ControllerError as exc:
        return -np.inf, f"the run's controller fails: {type(exc).__name__}: {exc}"
    if not spec.inputs.contains(u, tol=BOX_TOL * (1 + float(np.abs(spec.inputs.hi).max()))):
        return -np.inf, f"the controller's input {u.tolist()} is outside U"
    y = system.f_point(x, u)
    return 1.0 - max(target(y + v) for v in vertices), f"f(x, mu(x)) + W leaves Lambda_{k + 1}"


def check_steps(run: LoadedRun, gauges: list, controller_fn: Callable[[], Any], findings: Findings,
                 rng: np.random.Generator, samples: int, show: bool) -> dict[str, int]:
    """(iii) at sampled points of every Lambda_k (``setreps.certify``); returns the points checked
    by the exact LP and through the run's controller. A solver failure leaves the point
    undecided, which is reported as a violation of kind "undecided"."""
    vertices = box_vertices(run.study.spec.w)
    affine = run.study.system.is_affine_in_control
    checked = {"exact_lp": 0, "controller": 0}
    steps: Any = range(run.N)
    if show:
        from tqdm import tqdm

        steps = tqdm(steps, desc="certify: steps", unit="k", leave=False)
    for k in steps:
        target = gauges[k + 1]
        lp = robust_step(target, run.input_box(k), vertices) if affine and isinstance(target, LinearGauge) else None
        for x in _points(run, k, gauges[k], samples, rng):
            checked["exact_lp" if lp is not None else "controller"] += 1
            try:
                margin, what = _step_margin(run, k, x, target, lp, vertices, controller_fn)
            except SolverError as exc:
                findings.violation("undecided", k, x, f"step check: {exc}")
                continue
            findings.margin("steps", margin)
            if margin < -GAUGE_TOL:
                findings.violation("step", k, x, f"{what} (margin {margin:.6g})")
    return checked


def check_rollouts(run: LoadedRun, gauges: list, controller, findings: Findings, rng: np.random.Generator,
              count: int, show: bool) -> int:
    """``count`` closed loops z_{k+1} = f(z_k, mu(z_k, k)) + w_k with the run's controller,
    cycling through DISTURBANCES, from points of Lambda_0 (the first of each kind from x~_0),
    advanced in lockstep over k (the controller keeps the step solvers of the current k).
    Checks z_k in Xo \\ Xu and in Lambda_k for every k, the input in U, and z_N in Xt; a
    controller failure ends that rollout. Returns how many rollouts had a violation."""
    system, spec, N = run.study.system, run.study.spec, run.N
    w = np.asarray(spec.w, float)
    u_tol = BOX_TOL * (1 + float(np.abs(spec.inputs.hi).max()))
    kinds = [DISTURBANCES[r % len(DISTURBANCES)] for r in range(count)]
    Z = run.backend.sample(run.sets[0], rng, count) if count else np.zeros((0, run.traj.n))
    Z = np.array(Z, float)
    Z[:len(DISTURBANCES)] = run.traj.x[0]
    live = np.ones(count, bool)
    bad = np.zeros(count, bool)

    def report(r: int, check: str, k: int, z: np.ndarray | None, detail: str) -> None:
        findings.violation(check, k, z, detail, rollout=r, disturbance=kinds[r])
        bad[r] = True

    def visit(r: int, k: int, z: np.ndarray) -> None:
        if not spec.is_safe(z):
            report(r, "rollout_unsafe", k, z, f"z_{k} is not in Xo \\ Xu")
        value = gauges[k](z)
        if k > 0:  # z_0 is a sampled point of Lambda_0, often on its boundary by construction
            findings.margin("rollouts", 1.0 - value)
            findings.margin(f"rollouts_{kinds[r]}", 1.0 - value)
        if value > 1.0 + GAUGE_TOL:
            report(r, "rollout_outside", k, z, f"z_{k} is not in Lambda_{k} (gauge {value:.6g})")

    def advance(r: int, k: int) -> None:
        z = Z[r]
        try:
            u = controller.solve(z, k).u
        except (ControllerError, SolverError) as exc:
            report(r, "rollout_controller", k, z, f"{type(exc).__name__}: {exc}")
            live[r] = False
            return
        if not spec.inputs.contains(u, tol=u_tol):
            report(r, "rollout_input", k, z, f"input {u.tolist()} outside U")
        y = system.f_point(z, u)
        if kinds[r] == "uniform":
            v = rng.uniform(-w, w)
        elif kinds[r] == "vertex":
            v = w * rng.choice((-1.0, 1.0), size=w.size)
        else:
            _, grad = gauges[k + 1].exact(y)
            v = w * np.where(grad < 0, -1.0, 1.0)
        Z[r] = y + v
        visit(r, k + 1, Z[r])

    def guarded(step: Callable[[], None], r: int, k: int) -> None:
        try:
            step()
        except SolverError as exc:  # the certifier's own LP failed: the state is undecided
            report(r, "undecided", k, Z[r], f"rollout check: {exc}")
            live[r] = False

    for r in range(count):
        guarded(partial(visit, r, 0, Z[r]), r, 0)
    steps: Any = range(N)
    if show:
        from tqdm import tqdm

        steps = tqdm(steps, desc=f"certify: {count} rollouts", unit="k", leave=False)
    for k in steps:
        for r in np.flatnonzero(live).tolist():
            guarded(partial(advance, r, k), r, k)
    for r in np.flatnonzero(live).tolist():
        if not spec.target.contains(Z[r]):
            report(r, "rollout_target", N, Z[r], f"z_{N} is not in Xt")
    return int(bad.sum())
