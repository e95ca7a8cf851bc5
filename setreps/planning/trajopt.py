"""Trajectory optimization of the nominal trajectory (eq. (2)) with CasADi and IPOPT.

Section V of the paper plans x~_0..x~_N, u~_0..u~_{N-1} against deflated safe and target sets
and inflated unsafe sets, so that eq. (2) holds with margin. This planner does it for any
``System`` without a steering law: a direct transcription of the discrete-time dynamics
x_{k+1} = f(x_k, u_k) (the sympy expressions of ``System.f_exprs`` translated to CasADi) into
a sparse nonlinear program, solved by IPOPT (linear solver MUMPS):

    minimise   (1/N) sum_k ||eta_k - eta_ref||^2 + smoothness * N * sum_k ||eta_{k+1} - eta_k||^2
    subject to x_0 = centre of Xi,  x_{k+1} = f(x_k, u_k)            (k = 0..N-1)
               x_k in Xo deflated,  x_N in Xt deflated,  u_k in U deflated,
               x_k outside every unsafe box inflated                 (k = 1..N)

with eta_k = (u_k - centre of U) / radius of U and eta_ref the same scaling of ``u_ref``. The
margins are those of ``PlanningRegion.from_spec`` (``state_margin``, ``input_margin``; Xt may
be deflated by its own ``target_margin``, ``trajopt_region``); the program tightens every set
by a further ``BACKOFF`` of its margin, so the margins still hold after the replay below. An
unsafe box B (centre c, radius r, inflated) restricts the coordinates R_B where it is narrower
than the deflated Xo; "x outside B" is the smooth constraint

    log( sum_{i in R_B} ((x_i - c_i) / r_i)^P ) >= log |R_B| + P log(1 + BACKOFF),

which implies max_i |x_i - c_i| / r_i >= 1 + BACKOFF (a P-norm of the scaled box coordinates;
||s||_inf >= ||s||_P / |R_B|^(1/P)).

Initial guess: a shortest path on a grid over the (at most three) coordinates the unsafe boxes
restrict (Dijkstra, blocked cells = inflated boxes grown by half a cell), resampled by arc
length to N + 1 points; the other coordinates are interpolated from x~_0 to the centre of the
deflated target, inputs start at u_ref. Attempt 0 uses this guess; each restart perturbs the
grid path with normal noise from ``numpy.random.default_rng(seed)`` (the only use of the seed)
and, when the horizon comes from the rule below, lengthens the horizon by ``HORIZON_GROWTH``.

Horizon: ``steps`` if given; otherwise N = ceil(L / speed), where L is the grid path's length
in units of the largest one-step displacement of each path coordinate (max |f_i(x, u) - x_i|
over ``SPEED_SAMPLES`` fixed samples of the deflated Xo x U), i.e. the steps needed at full
speed, and ``speed`` the fraction of full speed to plan for.

After IPOPT the inputs are replayed through ``System.f`` from x~_0, so eq. (2) holds to machine
precision. If the open-loop replay leaves the margins (an unstable f amplifies IPOPT's residual),
the inputs are replayed in closed loop, u_k = clip(u*_k - K_k (x_k - x*_k)) into the deflated U,
with the time-varying LQR gains K_k of the linearization A_k = D_x f, B_k = D_u f along the
optimized plan. The replayed trajectory must keep every margin (checked with
``PlanningRegion``) and pass ``NominalTrajectory.validate``; otherwise ``PlanningError``.

One module of about 580 lines on purpose: the transcription, the initial guess, the retries and
the replays all index the same stacked decision vector of one nonlinear program, whose layout
would otherwise have to travel between modules.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import sympy as sp

from ..boxes import Box
from ..errors import PlanningError, StudyFileError
from ..spec import ReachAvoidSpec
from ..system import System
from .rrt import PlanningRegion, _deflate, _margin, _number, replay

#: Exponent P of the smooth box-avoidance constraint (even, so no absolute values are needed).
P = 8
#: Each set of the program is tightened by this fraction of its margin beyond the margin itself.
BACKOFF = 0.02
#: Fixed samples of the deflated Xo x U for the one-step displacement of the horizon rule.
SPEED_SAMPLES = 2000
#: Restarts with a horizon from the rule lengthen it by this factor.
HORIZON_GROWTH = 1.3
#: Restart noise on the grid path, as a fraction of the radius of Xo in each path coordinate.
RESTART_NOISE = 0.05
#: At most this many coordinates span the grid of the initial guess.
MAX_GRID_DIMS = 3
#: IPOPT return statuses accepted (the replay and the margin check decide afterwards).
ACCEPTED_STATUS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


@dataclass(frozen=True)
class TrajOptOptions:
    """Options of the ``"trajopt"`` planner (the names used in ``[nominal.planner_options]``).

    steps:
        the horizon N; None: the rule of the module docstring.
    speed:
        fraction of full speed the horizon rule plans for (0 < speed <= 1).
    state_margin, input_margin:
        deflation of Xo and Xt and inflation of Xu (per state coordinate), deflation of U (per
        input), as in ``RRTOptions`` (defaults in ``PlanningRegion.from_spec``).
    target_margin:
        deflation of Xt alone (a number or one per coordinate), None: ``state_margin``. A larger
        one ends x~_N deeper in Xt, which gives Lambda_N = H(x~_N, Xt) (Theorem 4) more room.
    u_ref:
        the input the objective pulls towards; None: the centre of U.
    smoothness:
        weight of the input-increment term of the objective.
    restarts:
        further attempts after a failed first one (perturbed guess, longer horizon).
    grid:
        cells per coordinate of the grid search of the initial guess.
    max_iter, tol, max_seconds:
        IPOPT's iteration limit, convergence tolerance and wall-time limit per attempt.
    """

    steps: int | None = None
    speed: float = 0.3
    state_margin: float | tuple[float, ...] | None = None
    input_margin: float | tuple[float, ...] | None = None
    target_margin: float | tuple[float, ...] | None = None
    u_ref: tuple[float, ...] | None = None
    smoothness: float = 1.0
    restarts: int = 3
    grid: int = 48
    max_iter: int = 3000
    tol: float = 1e-8
    max_seconds: float = 60.0

    def __post_init__(self) -> None:
        def integer(key: str, low: int, allow_none: bool = False) -> None:
            value = getattr(self, key)
            if value is None and allow_none:
                return
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise StudyFileError(f"planner option {key} must be an integer >= {low}, got {value!r}")

        def positive(key: str, upper: float = math.inf, allow_zero: bool = False) -> None:
            value = getattr(self, key)
            ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
            if not ok or not math.isfinite(value) or not ((value >= 0) if allow_zero else (value > 0)) \
                    or value > upper:
                raise StudyFileError(f"planner option {key} must be a number in "
                                     f"{'[0' if allow_zero else '(0'}, {upper}], got {value!r}")

        integer("steps", 1, allow_none=True)
        integer("restarts", 0)
        integer("grid", 4)
        integer("max_iter", 1)
        positive("speed", 1.0)
        positive("smoothness", allow_zero=True)
        positive("tol")
        positive("max_seconds")


def trajopt_region(spec: ReachAvoidSpec, options: TrajOptOptions) -> PlanningRegion:
    """The planning region of ``PlanningRegion.from_spec`` with Xt deflated by
    ``target_margin`` when it is given."""
    region = PlanningRegion.from_spec(spec, options.state_margin, options.input_margin)
    if options.target_margin is None:
        return region
    tm = _margin(options.target_margin, region.state_margin, "target_margin")
    return dataclasses.replace(region, target=_deflate(spec.target, tm, "Xt", "target_margin"))


# ---------------------------------------------------------------------------------------------
# sympy -> CasADi
# ---------------------------------------------------------------------------------------------


def _casadi_functions(ca: Any) -> dict[type, Callable[[Any], Any]]:
    return {sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan, sp.exp: ca.exp, sp.log: ca.log,
            sp.atan: ca.atan, sp.tanh: ca.tanh, sp.sinh: ca.sinh,
            sp.cosh: ca.cosh}


def to_casadi(exprs: tuple[sp.Expr, ...], symbols: tuple[sp.Symbol, ...], args: list[Any]) -> list[Any]:
    """Translate sympy expressions into CasADi expressions by a walk of the expression tree.

    ``args`` are the CasADi values (SX or MX scalars) of ``symbols``; shared subexpressions
    are translated once. Covers the whitelist of ``setreps.expressions`` (numbers, pi, e, +,
    *, powers, sqrt and the smooth elementary functions).
    """
    import casadi as ca

    funcs = _casadi_functions(ca)
    memo: dict[sp.Expr, Any] = dict(zip(symbols, args))

    def walk(e: sp.Expr) -> Any:
        if e in memo:
            return memo[e]
        if e.is_Number or e.is_NumberSymbol:
            out = float(e)
        elif e.is_Add:
            terms = [walk(a) for a in e.args]
            out = terms[0]
            for t in terms[1:]:
                out = out + t
        elif e.is_Mul:
            factors = [walk(a) for a in e.args]
            out = factors[0]
            for f in factors[1:]:
                out = out * f
        elif e.is_Pow:
            base, expo = e.args
            b = walk(base)
            if expo.is_Integer:
                k = int(expo)
                out = ca.constpow(b, k) if k >= 0 else 1.0 / ca.constpow(b, -k)
            elif expo == sp.Rational(1, 2):
                out = ca.sqrt(b)
            elif expo == sp.Rational(-1, 2):
                out = 1.0 / ca.sqrt(b)
            else:
                out = b ** walk(expo)
        elif e.func in funcs and len(e.args) == 1:
            out = funcs[e.func](walk(e.args[0]))
        else:
            raise PlanningError(f"trajopt: cannot translate {type(e).__name__} ({e}) to CasADi")
        memo[e] = out
        return out

    return [walk(e) for e in exprs]


# ---------------------------------------------------------------------------------------------
# Geometry of the program
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Obstacle:
    """An inflated unsafe box and the coordinates it restricts within the deflated Xo."""

    dims: np.ndarray
    center: np.ndarray
    radius: np.ndarray


def _obstacles(region: PlanningRegion) -> list[_Obstacle]:
    out = []
    xo = region.operating
    for i, box in enumerate(region.unsafe):
        if np.any(box.hi <= xo.lo) or np.any(box.lo >= xo.hi):
            continue  # disjoint from the deflated Xo: the bounds already keep x out of it
        dims = np.flatnonzero((box.lo > xo.lo) | (box.hi < xo.hi))
        if dims.size == 0:
            raise PlanningError(f"trajopt: the inflated unsafe box {i + 1} {box} covers the whole "
                                f"deflated Xo {xo}")
        out.append(_Obstacle(dims, box.center[dims], box.radius[dims]))
    return out


def _grid_dims(obstacles: list[_Obstacle], x0: np.ndarray, target: Box) -> np.ndarray:
    """The coordinates of the grid search: those the unsafe boxes restrict (the most often
    restricted ones if more than MAX_GRID_DIMS), else those in which x~_0 is off the target."""
    n = x0.size
    counts = np.zeros(n, dtype=int)
    for ob in obstacles:
        counts[ob.dims] += 1
    if not counts.any():
        counts = ((x0 < target.lo) | (x0 > target.hi)).astype(int)
    if not counts.any():
        counts[:] = 1
    order = np.argsort(-counts, kind="stable")
    chosen = [int(i) for i in order[:MAX_GRID_DIMS] if counts[i] > 0]
    return np.array(sorted(chosen))


def _step_scale(system: System, region: PlanningRegion, dims: np.ndarray) -> np.ndarray:
    """Largest one-step displacement |f_i(x, u) - x_i| of each coordinate in ``dims`` over
    fixed samples of the deflated Xo x U (the "full speed" of the horizon rule)."""
    rng = np.random.default_rng(0)
    xs = rng.uniform(region.operating.lo, region.operating.hi, (SPEED_SAMPLES, system.n))
    us = rng.uniform(region.inputs.lo, region.inputs.hi, (SPEED_SAMPLES, system.m))
    with np.errstate(all="ignore"):
        step = np.abs(system.f(xs, us) - xs)[:, dims]
    step = np.where(np.isfinite(step), step, 0.0).max(axis=0)
    floor = 1e-9 * np.maximum(region.operating.radius[dims], 1e-300)
    return np.maximum(step, floor)


def grid_path(region: PlanningRegion, dims: np.ndarray, start: np.ndarray, cells: int,
              metric: np.ndarray) -> np.ndarray | None:
    """A shortest path (Dijkstra, 3^d - 1 neighbours) over a grid of the deflated Xo in the
    coordinates ``dims`` from ``start`` to a free cell in the deflated target (the cells whose
    centres lie in it, or the cell of its centre if it is thinner than a cell).

    A cell is blocked if its centre lies in an inflated unsafe box (projected on ``dims``)
    grown by half a cell. Edge lengths are Euclidean after dividing each coordinate by
    ``metric``. Returns the path's points (L, d) from ``start`` to the goal cell's centre, or
    None if no free path exists on the grid.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    d = dims.size
    lo, hi = region.operating.lo[dims], region.operating.hi[dims]
    width = (hi - lo) / cells
    axes = [lo[i] + width[i] * (np.arange(cells) + 0.5) for i in range(d)]
    centers = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)
    blocked = np.zeros(centers.shape[0], dtype=bool)
    for box in region.unsafe:
        blo, bhi = box.lo[dims] - width / 2, box.hi[dims] + width / 2
        blocked |= np.all((centers >= blo) & (centers <= bhi), axis=1)
    shape = (cells,) * d
    idx = np.arange(centers.shape[0]).reshape(shape)

    def cell_of(point: np.ndarray) -> int:
        return int(np.ravel_multi_index(tuple(np.clip(((point - lo) / width).astype(int), 0, cells - 1)),
                                        shape))

    start_cell = cell_of(start)
    blocked[start_cell] = False
    rows, cols, lengths = [], [], []
    for offset in np.ndindex(*(3,) * d):
        step = np.array(offset) - 1
        if not step.any():
            continue
        src = idx[tuple(slice(max(0, -s), cells - max(0, s)) for s in step)].ravel()
        dst = idx[tuple(slice(max(0, s), cells - max(0, -s)) for s in step)].ravel()
        keep = ~blocked[src] & ~blocked[dst]
        rows.append(src[keep])
        cols.append(dst[keep])
        lengths.append(np.full(int(keep.sum()), float(np.linalg.norm(step * width / metric))))
    size = centers.shape[0]
    graph = coo_matrix((np.concatenate(lengths), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(size, size)).tocsr()
    dist, pred = dijkstra(graph, indices=start_cell, return_predecessors=True)
    tlo, thi = region.target.lo[dims], region.target.hi[dims]
    goal = np.all((centers >= tlo) & (centers <= thi), axis=1)
    if not goal.any():
        goal[cell_of(region.target.center[dims])] = True
    goal &= ~blocked & np.isfinite(dist)
    if not goal.any():
        return None
    node = int(np.flatnonzero(goal)[np.argmin(dist[goal])])
    chain = [node]
    while node != start_cell:
        node = int(pred[node])
        chain.append(node)
    return np.vstack([start, centers[chain[::-1][1:]]]) if len(chain) > 1 else np.vstack([start, centers[node]])


def _resample(points: np.ndarray, count: int, metric: np.ndarray) -> np.ndarray:
    """``count`` points evenly spaced by arc length (coordinates divided by ``metric``)."""
    seg = np.linalg.norm(np.diff(points, axis=0) / metric, axis=1)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    if s[-1] == 0:
        return np.repeat(points[:1], count, axis=0)
    t = np.linspace(0.0, s[-1], count)
    return np.stack([np.interp(t, s, points[:, i]) for i in range(points.shape[1])], axis=1)


def _path_length(points: np.ndarray, metric: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0) / metric, axis=1).sum())


# ---------------------------------------------------------------------------------------------
# The nonlinear program
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Solution:
    x: np.ndarray
    u: np.ndarray
    status: str
    iterations: int


class _Program:
    """The direct transcription for a fixed N, built once per horizon and solved from guesses."""

    def __init__(self, system: System, region: PlanningRegion, obstacles: list[_Obstacle],
                 x0: np.ndarray, eta_ref: np.ndarray, N: int, options: TrajOptOptions,
                 target_margin: np.ndarray) -> None:
        import casadi as ca

        n, m = system.n, system.m
        self.n, self.m, self.N = n, m, N
        xo = region.operating
        self.xc, self.xr = xo.center, np.where(xo.radius > 0, xo.radius, 1.0)
        self.uc, self.ur = region.inputs.center, np.where(region.inputs.radius > 0, region.inputs.radius, 1.0)
        xs = ca.SX.sym("x", n)
        us = ca.SX.sym("u", m)
        fx = ca.vertcat(*to_casadi(system.f_exprs, system.states + system.inputs,
                                   [xs[i] for i in range(n)] + [us[j] for j in range(m)]))
        # scaled variables: x = xc + xr * xi, u = uc + ur * eta
        xi = ca.SX.sym("xi", n)
        eta = ca.SX.sym("eta", m)
        x_of = self.xc + self.xr * xi
        u_of = self.uc + self.ur * eta
        step = ca.Function("step", [xi, eta],
                           [(ca.substitute(fx, ca.vertcat(xs, us), ca.vertcat(x_of, u_of)) - x_of) / self.xr])
        Xi = ca.SX.sym("X", n, N + 1)
        Eta = ca.SX.sym("U", m, N)
        # x_{k+1} = f(x_k, u_k) in scaled form: (f(x_k, u_k) - x_k) / xr - (xi_{k+1} - xi_k) = 0
        dyn = step.map(N)(Xi[:, :N], Eta) - (Xi[:, 1:] - Xi[:, :N])
        g = [ca.vec(dyn)]
        lbg = [np.zeros(n * N)]
        ubg = [np.zeros(n * N)]
        for ob in obstacles:
            bound = math.log(ob.dims.size) + P * math.log1p(BACKOFF)
            coords = ((self.xc[ob.dims, None] + self.xr[ob.dims, None] * Xi[ob.dims.tolist(), 1:])
                      - ob.center[:, None]) / ob.radius[:, None]
            g.append(ca.vec(ca.log(ca.sum1(coords ** P) + 1e-300)))
            lbg.append(np.full(N, bound))
            ubg.append(np.full(N, np.inf))
        diff = Eta[:, 1:] - Eta[:, :-1]
        objective = ca.sumsqr(Eta - eta_ref[:, None]) / N + options.smoothness * N * ca.sumsqr(diff)
        self.nlp = {"x": ca.vertcat(ca.vec(Xi), ca.vec(Eta)), "f": objective, "g": ca.vertcat(*g)}
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        self.solver = ca.nlpsol("trajopt", "ipopt", self.nlp, {
            "print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
            "ipopt.linear_solver": "mumps", "ipopt.max_iter": int(options.max_iter),
            "ipopt.tol": float(options.tol), "ipopt.max_wall_time": float(options.max_seconds),
            "ipopt.mu_strategy": "adaptive"})
        # bounds: the program's sets, tightened by BACKOFF of each margin
        sm, um = region.state_margin, region.input_margin
        x_lo = (xo.lo + BACKOFF * sm - self.xc) / self.xr
        x_hi = (xo.hi - BACKOFF * sm - self.xc) / self.xr
        tm = target_margin
        t_lo = (np.maximum(region.target.lo + BACKOFF * tm, xo.lo + BACKOFF * sm) - self.xc) / self.xr
        t_hi = (np.minimum(region.target.hi - BACKOFF * tm, xo.hi - BACKOFF * sm) - self.xc) / self.xr
        u_lo = (region.inputs.lo + BACKOFF * um - self.uc) / self.ur
        u_hi = (region.inputs.hi - BACKOFF * um - self.uc) / self.ur
        lbx = np.tile(x_lo, (N + 1, 1))
        ubx = np.tile(x_hi, (N + 1, 1))
        lbx[0] = ubx[0] = (x0 - self.xc) / self.xr
        lbx[N], ubx[N] = t_lo, t_hi
        self.lbx = np.concatenate([lbx.ravel(), np.tile(u_lo, N)])
        self.ubx = np.concatenate([ubx.ravel(), np.tile(u_hi, N)])
        self.x_bounds = (x_lo, x_hi)

    def solve(self, x_guess: np.ndarray, u_guess: np.ndarray) -> _Solution:
        xi0 = np.clip((x_guess - self.xc) / self.xr, *self.x_bounds)
        eta0 = (u_guess - self.uc) / self.ur
        v0 = np.concatenate([xi0.ravel(), eta0.ravel()])
        v0 = np.clip(v0, self.lbx, self.ubx)
        sol = self.solver(x0=v0, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg)
        stats = self.solver.stats()
        v = np.asarray(sol["x"]).ravel()
        n, m, N = self.n, self.m, self.N
        x = self.xc + self.xr * v[: n * (N + 1)].reshape(N + 1, n)
        u = self.uc + self.ur * v[n * (N + 1):].reshape(N, m)
        return _Solution(x, u, str(stats.get("return_status", "unknown")), int(stats.get("iter_count", -1)))


# ---------------------------------------------------------------------------------------------
# Replay and margin check
# ---------------------------------------------------------------------------------------------


def tvlqr_replay(system: System, x0: np.ndarray, x_plan: np.ndarray, u_plan: np.ndarray,
                 inputs: Box) -> tuple[np.ndarray, np.ndarray]:
    """Closed-loop replay u_k = clip(u*_k - K_k (x_k - x*_k)) into ``inputs``, x_{k+1} = f(x_k, u_k),
    with the finite-horizon LQR gains of A_k = D_x f, B_k = D_u f along the plan (eq. (7)'s
    Jacobians) and weights scaled by the radii of ``inputs`` and the plan's spread."""
    a, b = system.jacobians(x_plan[:-1], u_plan)
    spread = np.maximum(np.ptp(x_plan, axis=0), 1e-9)
    q = np.diag(1.0 / spread ** 2)
    r = np.diag(1.0 / np.maximum(inputs.radius, 1e-12) ** 2)
    N = u_plan.shape[0]
    gains = np.empty((N, system.m, system.n))
    p = q
    for k in range(N - 1, -1, -1):
        bp = b[k].T @ p
        gains[k] = np.linalg.solve(r + bp @ b[k], bp @ a[k])
        p = q + a[k].T @ p @ (a[k] - b[k] @ gains[k])
        p = (p + p.T) / 2
    x = np.empty_like(x_plan)
    u = np.empty_like(u_plan)
    x[0] = x0
    for k in range(N):
        u[k] = np.clip(u_plan[k] - gains[k] @ (x[k] - x_plan[k]), inputs.lo, inputs.hi)
        x[k + 1] = system.f(x[k], u[k])
    return x, u


def margin_violation(region: PlanningRegion, x: np.ndarray, u: np.ndarray) -> str | None:
    """None if x~_1..x~_N are free (deflated Xo, outside every inflated Xu box), x~_N is in the
    deflated target and every u~_k in the deflated U; else what fails first."""
    free = region.is_free(x[1:])
    if not free.all():
        return f"x~_{int(np.argmin(free)) + 1} leaves the deflated Xo or enters an inflated unsafe box"
    if not region.in_target(x[-1]):
        return f"x~_N = {np.round(x[-1], 6).tolist()} is not in the deflated target {region.target}"
    ok = np.asarray(region.inputs.contains(u))
    if not ok.all():
        return f"u~_{int(np.argmin(ok))} leaves the deflated U"
    return None


# ---------------------------------------------------------------------------------------------
# The planner
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrajOptResult:
    """The replayed trajectory (states (N+1, n), inputs (N, m)) and how it was obtained."""

    x: np.ndarray
    u: np.ndarray
    info: dict[str, Any]


def _u_ref(options: TrajOptOptions, spec: ReachAvoidSpec, region: PlanningRegion) -> np.ndarray:
    """The input the objective pulls towards: ``u_ref``, or the centre of the deflated U."""
    if options.u_ref is None:
        return region.inputs.center
    raw = options.u_ref if isinstance(options.u_ref, (list, tuple)) else [options.u_ref]
    ref = np.array([_number(v, "u_ref") for v in raw], dtype=float)
    if ref.shape != (spec.m,):
        raise StudyFileError(f"planner option u_ref: expected {spec.m} numbers, got {options.u_ref!r}")
    return ref


def trajopt(system: System, spec: ReachAvoidSpec, region: PlanningRegion, options: TrajOptOptions,
            seed: int) -> TrajOptResult:
    """Plan x~, u~ satisfying eq. (2) with the margins of ``region`` (``trajopt_region``; module
    docstring).

    Raises ``PlanningError`` with the reason of the last attempt when no attempt gives a
    replayed trajectory that keeps the margins; never returns a partial trajectory.
    """
    t_start = time.perf_counter()
    x0 = spec.initial.center
    obstacles = _obstacles(region)
    u_ref = _u_ref(options, spec, region)
    uc = region.inputs.center
    ur = np.where(region.inputs.radius > 0, region.inputs.radius, 1.0)
    eta_ref = (u_ref - uc) / ur
    dims = _grid_dims(obstacles, x0, region.target)
    metric = _step_scale(system, region, dims)
    path = grid_path(region, dims, x0[dims], options.grid, metric)
    grid_found = path is not None
    if path is None:
        path = np.vstack([x0[dims], region.target.center[dims]])
    rule_steps = max(1, math.ceil(_path_length(path, metric) / options.speed))
    rng = np.random.default_rng(int(seed))
    reasons: list[str] = []
    iterations = 0
    programs: dict[int, _Program] = {}
    for attempt in range(options.restarts + 1):
        if options.steps is not None:
            N = int(options.steps)
        else:
            N = max(1, math.ceil(rule_steps * HORIZON_GROWTH ** attempt))
        guess_path = path.copy()
        if attempt > 0 and guess_path.shape[0] > 2:
            noise = rng.normal(0.0, RESTART_NOISE, guess_path[1:-1].shape) * region.operating.radius[dims]
            guess_path[1:-1] += noise
        x_guess = np.empty((N + 1, system.n))
        s = np.linspace(0.0, 1.0, N + 1)[:, None]
        x_guess[:] = (1 - s) * x0 + s * region.target.center
        x_guess[:, dims] = _resample(guess_path, N + 1, metric)
        u_guess = np.tile(u_ref, (N, 1))
        if N not in programs:
            programs[N] = _Program(system, region, obstacles, x0, eta_ref, N, options,
                                   region.target.lo - spec.target.lo)
        sol = programs[N].solve(x_guess, u_guess)
        iterations += sol.iterations
        if sol.status not in ACCEPTED_STATUS:
            reasons.append(f"attempt {attempt} (N = {N}): IPOPT {sol.status} after {sol.iterations} iterations")
            continue
        u = np.clip(sol.u, region.inputs.lo, region.inputs.hi)
        x = replay(system, x0, u)
        replay_kind = "open_loop"
        problem = margin_violation(region, x, u)
        if problem is not None:
            x, u = tvlqr_replay(system, x0, sol.x, u, region.inputs)
            replay_kind = "tvlqr"
            problem = margin_violation(region, x, u)
        if problem is not None:
            reasons.append(f"attempt {attempt} (N = {N}): IPOPT {sol.status}, but after the "
                           f"open-loop and the LQR replay {problem}")
            continue
        info = {"N": N, "solver_status": sol.status, "ipopt_iterations": sol.iterations,
                "ipopt_iterations_total": iterations, "attempt": attempt, "replay": replay_kind,
                "replay_deviation": float(np.abs(x - sol.x).max()),
                "grid_dims": (dims + 1).tolist(), "grid_path_found": grid_found,
                "rule_steps": rule_steps, "seconds": time.perf_counter() - t_start}
        return TrajOptResult(x, u, info)
    hint = "" if grid_found else (f"; the grid search over coordinates {(dims + 1).tolist()} found no "
                                  "free path into the deflated target either")
    raise PlanningError(f"trajopt: no trajectory into the deflated target {region.target} after "
                        f"{options.restarts + 1} attempts ({'; '.join(reasons)}){hint}")


def trajopt_option_names() -> list[str]:
    """The option names of the ``"trajopt"`` planner."""
    return [f.name for f in dataclasses.fields(TrajOptOptions)]
