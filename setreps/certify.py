"""An independent certificate for a computed chain Lambda_0..Lambda_N: ``setreps certify RUN_DIR``.

Theorem 8's conclusion (every z_k in Xo \\ Xu and z_N in Xt, for any z_0 in Lambda_0 and any
disturbances w_k in W) follows by induction from three properties of the chain alone:

(i)   every Lambda_k lies in Xo \\ Xu;
(ii)  Lambda_N lies in Xt;
(iii) for every x in Lambda_k there is an input u in T_u,k (a subset of U) with
      f(x, u) + W inside Lambda_{k+1}, i.e. f(x, u) + v in Lambda_{k+1} for every vertex v
      of W = [[-w, w]] (Lambda_{k+1} is convex).

This module checks them from what a run wrote (``summary.json`` and ``sets.npz``), written
apart from the code that computed the chain: it does not call ``setreps.recursion``, reads
none of the run's verdicts, and never uses the backend's inner difference or the
linearization (eq. 7, Lemma 5) in its checks. It rebuilds the study (``load_study``) and the
backend (``setreps.registry``) and checks:

- sets: (i) exactly (the interval hull inside Xo; for each unsafe box, a separation
  certificate: disjoint hulls, else the LP "min gauge of Lambda_k over the box" > 1 on the
  backend's ``linear_encoding``, else, for a non-polyhedral set, a separating direction
  h_Lambda(l) < min_{x in box} l^T x found from the backend's exact ``support``), (ii)
  exactly, the construction's invariants Lambda_k inside T_x,k and T_u,k inside U, and
  x~_0 in Lambda_0 (Theorem 8: Xi meets Lambda_0);
- steps: (iii) at extreme points (support points in the axis and random directions) and
  random points (``backend.sample``) of every Lambda_k. For a system affine in control
  (f = f0(x) + f1(x) u) and a polyhedral Lambda_{k+1}, one LP of this module decides it
  exactly: min s over (u in T_u,k, lam_v) such that f0(x) + f1(x) u + v lies in Lambda_{k+1}
  scaled by s about its centre for EVERY vertex v of W; the margin is 1 - s. Otherwise the
  run's controller (eq. 15 or its relaxation) proposes u and f(x, u) + v is tested for every
  vertex v (gauge LP, or bisection on ``backend.contains`` for non-polyhedral sets);
- rollouts: Monte Carlo closed loops z_{k+1} = f(z_k, mu(z_k, k)) + w_k with the run's
  controller, from points of Lambda_0 (and x~_0), under uniform, random-vertex and
  adversarial disturbances, checking z_k in Xo \\ Xu, z_k in Lambda_k and z_N in Xt.
  The adversary picks, after seeing the undisturbed next state y = f(z_k, u_k), the vertex
  v = w * sign(a) of W, a the gradient of Lambda_{k+1}'s gauge at y (the dual of the gauge
  LP): v maximises the supporting linear lower bound gauge(y) + a^T v of the convex gauge,
  so it is the exact worst vertex whenever y + W stays in one cone of the gauge's linear
  pieces (W is small next to Lambda here), at the cost of one LP instead of 2^n. For a
  non-polyhedral Lambda_{k+1} (no gauge LP), a = y - centre (the sign pattern pushing every
  coordinate outward; exact for boxes and axis-aligned ellipsoids).

(i), (ii) are proved; (iii) is checked at the sampled points (f is nonlinear in x, so the
controllable set need not be convex and vertices do not suffice); the rollouts are evidence.
A violation is reported with its check, its k and the point, never raised; 0 are expected.
The report (``certify_run``'s dict) is also written to ``RUN_DIR/certificate.json``.

Its LPs have their own encoding on purpose (``ScaledEncoding``, ``GaugeLP``): the controller's
LPs (``setreps.controller_rows``, ``setreps.tracking_lp``) are not reused, so a mistake in
those cannot hide in the check of what they computed. Only HiGHS itself is shared: the
certificate's models are ``HighsModel``s solved with the one retry policy of
``setreps.lp.highs`` (``RETRIES``), every optimal point checked here (``_solve``).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .backend import LinearEncoding, SetBackend
from .boxes import Box
from .errors import ContractError, ControllerError, InputError, ShapeError, SolverError, StudyFileError
from .geometry import support_point
from .lp.highs import FEASIBILITY_TOL, LPResult, solve_lp
from .lp.model import HighsModel
from .studyfile import Study, load_study
from .trajectory import NominalTrajectory

#: A point whose gauge is at most 1 + GAUGE_TOL counts as inside: the LPs here run in
#: coordinates scaled to each set (rows of unit max-norm), where HiGHS's feasibility tolerance
#: (1e-7, ``setreps.lp.highs.FEASIBILITY_TOL``) is relative to the set's size.
GAUGE_TOL = 1e-7
#: Relative slack of "interval hull inside a box" (the hull |G| 1 is rounded to nearest).
BOX_TOL = 1e-9
#: The nominal trajectory stored in sets.npz must equal the study's to this relative precision.
MATCH_TOL = 1e-12
#: Hull radii below this (relative to the largest) are floored in the scaled coordinates.
MIN_SCALE = 1e-12
#: Gauges below this are reported as this: the perspective LP bounds t = 1/s by its inverse,
#: which keeps it well scaled for points at (or within rounding of) the centre.
MIN_GAUGE = 1e-6
#: Bisection steps of the gauge of a non-polyhedral set on ``backend.contains`` (2^-40).
BISECTION_STEPS = 40
#: Violations listed in full in the report (all are counted).
MAX_LISTED = 50
#: Samples searched for a witness point of a non-polyhedral set (unsafe / outside checks).
WITNESS_SAMPLES = 512
#: Random directions (beyond the 2n axis directions) of the extreme points per step.
EXTREME_DIRECTIONS = 6

DISTURBANCES = ("uniform", "vertex", "adversarial")


# ---------------------------------------------------------------------------------------------
# Loading a run
# ---------------------------------------------------------------------------------------------


@dataclass
class LoadedRun:
    """What ``setreps run`` wrote, with the study and backend rebuilt from it."""

    run_dir: Path
    summary: dict[str, Any]
    study: Study
    backend: SetBackend
    traj: NominalTrajectory
    sets: list[Any]
    rx: np.ndarray  # (N, n) radii of T_x,k chosen by Algorithm 1
    ru: np.ndarray  # (N, m) radii of T_u,k
    w_bar: np.ndarray  # (N, n) radii of W(T_x,k, T_u,k) (only the controller uses them)

    @property
    def N(self) -> int:
        return len(self.sets) - 1

    def state_box(self, k: int) -> Box:
        return Box.from_center_radius(self.traj.x[k], self.rx[k], name=f"T_x,{k}")

    def input_box(self, k: int) -> Box:
        return Box.from_center_radius(self.traj.u[k], self.ru[k], name=f"T_u,{k}")


def load_run(run_dir: str | Path) -> LoadedRun:
    """Read RUN_DIR/summary.json and RUN_DIR/sets.npz, rebuild study and backend, and check
    that they belong together. Bad input raises an ``InputError`` naming the cause."""
    from .registry import get_backend
    from .run import load_nominal, load_sets

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(f"certify: {run_dir} is not a folder written by `setreps run`")
    summary_path, sets_path = run_dir / "summary.json", run_dir / "sets.npz"
    if not summary_path.is_file():
        raise InputError(f"certify: {run_dir} has no summary.json (not a `setreps run` output folder)")
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"certify: cannot read {summary_path}: {exc}") from exc
    if not isinstance(summary, dict):
        raise InputError(f"certify: {summary_path} does not hold a JSON object")
    if summary.get("error"):
        raise InputError(f"certify: the run in {run_dir} stopped with an error ({summary['error']}); "
                         "there is no chain to certify")
    for key in ("study_path", "backend", "backend_params"):
        if summary.get(key) is None:
            raise InputError(f"certify: {summary_path} has no {key!r}")
    if not sets_path.is_file():
        raise InputError(f"certify: {run_dir} has no sets.npz (the run wrote no chain)")
    study = load_study(summary["study_path"])
    if "study" in summary and summary["study"] != study.name:
        raise StudyFileError(f"certify: {run_dir} is a run of study {summary['study']!r}, but "
                             f"{summary['study_path']} is study {study.name!r}")
    if not isinstance(summary["backend_params"], dict):
        raise InputError(f"certify: backend_params in {summary_path} is not a table")
    backend = get_backend(summary["backend"], **summary["backend_params"])
    try:
        with np.load(sets_path, allow_pickle=False) as data:
            arrays = {key: np.asarray(data[key]) for key in data.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"certify: cannot read {sets_path}: {exc}") from exc
    for key in ("backend", "N", "rx", "ru", "w_bar", "x_nominal", "u_nominal"):
        if key not in arrays:
            raise ShapeError(f"certify: {sets_path} has no array {key!r}")
    if str(arrays["backend"]) != backend.name:
        raise InputError(f"certify: {sets_path} holds sets of backend {str(arrays['backend'])!r}, "
                         f"summary.json names {backend.name!r}")
    traj = load_nominal(study)
    N, n, m = traj.N, traj.n, traj.m
    if int(arrays["N"]) != N:
        raise StudyFileError(f"certify: {sets_path} has N = {int(arrays['N'])} steps, the nominal "
                             f"trajectory of study {study.name!r} has N = {N}")
    for key, ref in (("x_nominal", traj.x), ("u_nominal", traj.u)):
        got = arrays[key]
        if got.shape != ref.shape or not np.allclose(got, ref, rtol=MATCH_TOL, atol=MATCH_TOL):
            raise StudyFileError(f"certify: {key} in {sets_path} is not the nominal trajectory of "
                                 f"study {study.name!r} ({summary['study_path']})")
    for key, width in (("rx", n), ("ru", m), ("w_bar", n)):
        a = arrays[key]
        if a.shape != (N, width):
            raise ShapeError(f"certify: {key} in {sets_path} has shape {a.shape}, expected {(N, width)}")
        if not np.all(np.isfinite(a)) or (a < 0).any():
            raise InputError(f"certify: {key} in {sets_path} holds negative or non-finite radii")
    try:
        sets = load_sets(backend, sets_path)
    except KeyError as exc:
        raise ShapeError(f"certify: {sets_path} lacks the arrays of a set: {exc}") from None
    return LoadedRun(run_dir, summary, study, backend, traj, sets,
                     arrays["rx"].astype(float), arrays["ru"].astype(float), arrays["w_bar"].astype(float))


def run_controller(run: LoadedRun):
    """The run's controller (eq. 15 or the relaxation of its study), rebuilt from the loaded
    sets: a ``BackwardResult`` with the saved boxes, whose targets phi_k = Lambda_{k+1} minus
    W(T_x,k, T_u,k) are re-derived on demand with the backend's difference, as the recursion's
    last evaluation did (``ControllerTargets``). Each is checked non-empty here first."""
    from .controller import TrackingController
    from .problem import prepare_problem
    from .recursion import BackwardResult, ControllerTargets, StepRecord

    study, be = run.study, run.backend
    problem = prepare_problem(study.system, study.spec, run.traj, float(study.backward["alpha"]))
    sets = list(run.sets)
    steps = [StepRecord(k=k, candidate=-1, candidates_evaluated=0, rx=run.rx[k], ru=run.ru[k],
                        w_bar=run.w_bar[k], size=float("nan"), complexity={}, complexity_unreduced={},
                        seconds=0.0, final=be.refines_final) for k in range(run.N)]
    for k, rec in enumerate(steps):
        if be.difference(sets[k + 1])(rec.w_bar, final=rec.final) is None:
            raise InputError(f"certify: Lambda_{k + 1} minus W(T_x,{k}, T_u,{k}) is empty; the saved "
                             "chain cannot come from Theorem 8")
    result = BackwardResult(be, problem, sets, ControllerTargets(be, sets, steps), steps, 0.0,
                            {"loaded_from": str(run.run_dir)})
    ctl = study.controller
    return TrackingController(result, ctl["relaxation"], ctl["objective"], ctl["input_set"])


# ---------------------------------------------------------------------------------------------
# Gauges of one set
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScaledEncoding:
    """A ``LinearEncoding`` in the set's own coordinates z = (x - c) / d (c its centre, d its
    interval-hull radius), each row divided by its max-norm (the certificate's own encoding,
    independent of the controller's ``setreps.controller_rows``; see the module docstring):

        eqZ z + eqL lam = e,   ubZ z + ubL lam - p1 s <= p0   (s: the gauge).
    """

    c: np.ndarray
    d: np.ndarray
    eqZ: np.ndarray
    eqL: np.ndarray
    e: np.ndarray
    ubZ: np.ndarray
    ubL: np.ndarray
    p0: np.ndarray
    p1: np.ndarray

    @classmethod
    def build(cls, enc: LinearEncoding, center: np.ndarray, radius: np.ndarray) -> "ScaledEncoding":
        n, q, ne, npr = enc.n, enc.q, enc.e.size, enc.p0.size
        c = np.asarray(center, float)
        d = np.maximum(np.asarray(radius, float), MIN_SCALE * max(float(np.max(radius)), MIN_SCALE))
        Ex, El = enc.Ex.reshape(ne, n) * d, enc.El.reshape(ne, q)
        Px, Pl = enc.Px.reshape(npr, n) * d, enc.Pl.reshape(npr, q)
        we = np.maximum(np.abs(Ex).max(axis=1, initial=0), np.abs(El).max(axis=1, initial=0))
        wp = np.maximum(np.maximum(np.abs(Px).max(axis=1, initial=0), np.abs(Pl).max(axis=1, initial=0)),
                        np.abs(enc.p1))
        we, wp = np.where(we > 0, we, 1.0), np.where(wp > 0, wp, 1.0)
        e = (enc.e - enc.Ex.reshape(ne, n) @ c) / we
        p0 = (enc.p0 - enc.Px.reshape(npr, n) @ c) / wp
        return cls(c, d, Ex / we[:, None], El / we[:, None], e, Px / wp[:, None], Pl / wp[:, None],
                   p0, enc.p1 / wp)

    @property
    def q(self) -> int:
        return self.eqL.shape[1]

    def z(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, float) - self.c) / self.d


def _residual(model: HighsModel, x: np.ndarray) -> float:
    """Largest violation of the model's rows and bounds by x (rows scaled by 1 + |bound|)."""
    ax = model.A @ x
    with np.errstate(invalid="ignore"):
        rows = np.r_[(model.rl - ax) / (1.0 + np.abs(model.rl)), (ax - model.ru) / (1.0 + np.abs(model.ru)),
                     model.lb - x, x - model.ub, 0.0]
    return float(np.nanmax(rows))


def _solve(model: HighsModel, where: str) -> tuple[np.ndarray | None, bool]:
    """(optimal point, True if it comes from ``model``'s own HiGHS instance so that its row
    duals are valid), or (None, True) if the LP is infeasible. Solved with the retries of
    ``setreps.lp.highs.RETRIES``, whose every optimal point is checked here against every row
    and bound (``_residual``), polished once (``HighsModel.polish``) if it misses by more than
    FEASIBILITY_TOL, and rejected (the next attempt follows) if that misses too. A failure of
    every attempt is a SolverError."""

    def check(res: LPResult) -> LPResult | None:
        if _residual(model, res.x) <= FEASIBILITY_TOL:
            return res
        polished = model.polish()
        if polished is not None and _residual(model, polished) <= FEASIBILITY_TOL:
            return res._replace(x=polished)
        return None

    res = model.solve(check)
    if res.status == "infeasible":
        return None, True
    if not res.optimal:
        raise SolverError(f"{where}: {res.status}", status=res.status)
    return res.x, not res.attempt.fresh


class GaugeLP:
    """The gauge of points of a polyhedral set, optionally steered by an input: for points
    z0_v (v = 1..V, in the set's scaled coordinates) and an input term Mz u with u in a box,

        s* = min over u of max_v gauge(z0_v + Mz u)          (V = 1 and no u: the gauge).

    Written in perspective form, t = 1/s, mu_v = t lam_v, u~ = t u (exact for s > 0):

        t (eqZ z0_v - e) + eqZ Mz u~ + eqL mu_v = 0,
        t (ubZ z0_v - p0) + ubZ Mz u~ + ubL mu_v <= p1,     t lo <= u~ <= t hi,   max t,

    so every row "a lam_j <= p1 s" of the encoding (a zonotope's |lam_j| <= s, no x part and
    p0 = 0) becomes a bound on mu_v,j, and only the n x-rows per point remain: a zonotope with
    90 generators gives 3 rows instead of 183 per vertex. A persistent HiGHS model; per call
    only the t and u~ columns change. t* = 0 means no finite s (e.g. outside the affine hull).
    """

    def __init__(self, se: ScaledEncoding, V: int, input_box: Box | None = None) -> None:
        n, q = se.c.size, se.q
        m = 0 if input_box is None else input_box.dim
        single = (np.abs(se.ubZ).max(axis=1, initial=0) == 0) & ((se.ubL != 0).sum(axis=1) == 1) & (se.p0 == 0)
        self.se, self.V, self.m, self.n, self.q = se, V, m, n, q
        self.R = np.vstack([se.eqZ, se.ubZ[~single]])  # the rows that stay, their z part
        self.const = np.r_[se.e, se.p0[~single]]
        L = np.vstack([se.eqL, se.ubL[~single]])
        ne, nk = se.e.size, int((~single).sum())
        rows_v = ne + nk
        mu_lo, mu_hi = np.full(q, -np.inf), np.full(q, np.inf)
        for i in np.flatnonzero(single):
            j = int(np.flatnonzero(se.ubL[i])[0])
            bound = se.p1[i] / se.ubL[i, j]
            if se.ubL[i, j] > 0:
                mu_hi[j] = min(mu_hi[j], bound)
            else:
                mu_lo[j] = max(mu_lo[j], bound)
        nv = 1 + m + V * q
        self.it, self.iu = 0, 1 + np.arange(m)
        A = np.zeros((V * rows_v + 2 * m, nv))
        lo, hi = np.zeros(A.shape[0]), np.zeros(A.shape[0])
        for v in range(V):
            r = slice(v * rows_v, (v + 1) * rows_v)
            A[r, 1 + m + v * q:1 + m + (v + 1) * q] = L
            lo[r] = np.r_[np.zeros(ne), np.full(nk, -np.inf)]
            hi[r] = np.r_[np.zeros(ne), se.p1[~single]]
        r0 = V * rows_v
        if m:
            A[r0:r0 + m, self.iu] = np.eye(m)  # u~ - t hi <= 0
            A[r0:r0 + m, self.it] = -input_box.hi
            A[r0 + m:, self.iu] = -np.eye(m)  # t lo - u~ <= 0
            A[r0 + m:, self.it] = input_box.lo
            lo[r0:], hi[r0:] = -np.inf, 0.0
        lb = np.r_[0.0, np.full(m, -np.inf), np.tile(mu_lo, V)]
        ub = np.r_[1.0 / MIN_GAUGE, np.full(m, np.inf), np.tile(mu_hi, V)]
        cost = np.zeros(nv)
        cost[self.it] = -1.0
        self.rows_v = rows_v
        self.model = HighsModel(cost, A, lo, hi, lb, ub, where="certificate gauge LP")
        self._t_rows = np.arange(V * rows_v)
        self._t_cols = np.zeros(V * rows_v, dtype=int)
        self._u_rows = np.repeat(self._t_rows, m)
        self._u_cols = np.tile(self.iu, V * rows_v)

    def solve(self, z0: np.ndarray, Mz: np.ndarray | None = None) -> tuple[float, np.ndarray | None, np.ndarray | None]:
        """(s*, u*, gradient of s* in z when V = 1 and HiGHS's duals are at hand, else None);
        (inf, None, None) if no s is finite."""
        z0 = np.atleast_2d(np.asarray(z0, float))
        tcol = (z0 @ self.R.T - self.const).ravel()
        self.model.set_coefficients(self._t_rows, self._t_cols, tcol)
        if self.m:
            RM = self.R @ np.asarray(Mz, float)
            self.model.set_coefficients(self._u_rows, self._u_cols, np.tile(RM.ravel(), self.V))
        sol, duals = _solve(self.model, "certificate gauge LP")
        if sol is None:
            raise SolverError("certificate gauge LP: infeasible although t = 0 is feasible", status="infeasible")
        t = float(sol[self.it])
        if t <= 0.0:
            return np.inf, None, None
        u = sol[self.iu] / t if self.m else None
        grad = None
        if self.V == 1 and duals:
            # envelope theorem: d(-t*)/d(coefficient of t in row i) = -dual_i t*, and that
            # coefficient is R_i z; with s = 1/t, ds/dz = -(1/t) sum_i dual_i R_i
            dual = np.asarray(self.model.h.getSolution().row_dual, float)[:self.rows_v]
            grad = -(dual @ self.R) / t
        return 1.0 / t, u, grad


class LinearGauge:
    """The gauge of a polyhedral set about its centre (``GaugeLP`` with one point), with its
    gradient for the adversary."""

    def __init__(self, enc: LinearEncoding, center: np.ndarray, radius: np.ndarray) -> None:
        self.enc = enc
        self.se = ScaledEncoding.build(enc, center, radius)
        self.lp = GaugeLP(self.se, 1)

    def exact(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """(gauge, its gradient in x); inf if no scaling of the set contains x. Where the LP
        gives no gradient, x - centre stands in (the adversary's sign pattern of BisectionGauge)."""
        s, _, grad = self.lp.solve(self.se.z(x))
        return s, (np.asarray(x, float) - self.se.c) if grad is None else grad / self.se.d

    def __call__(self, x: np.ndarray) -> float:
        return self.exact(x)[0]


class BisectionGauge:
    """The gauge of a non-polyhedral set about its centre, by bisection on the backend's exact
    ``contains`` (resolution 2^-BISECTION_STEPS relative; the returned value is an upper bound:
    the scaled point at that value was tested inside)."""

    def __init__(self, backend: SetBackend, s: Any) -> None:
        self.backend, self.s = backend, s
        self.c = np.asarray(backend.center(s), float)

    def _inside(self, x: np.ndarray, t: float) -> bool:
        return self.backend.contains(self.s, self.c + (x - self.c) / t, tol=0.0)

    def __call__(self, x: np.ndarray) -> float:
        x = np.asarray(x, float)
        if not np.any(x != self.c):
            return 0.0
        hi = 1.0
        for _ in range(64):
            if self._inside(x, hi):
                break
            hi *= 2.0
        else:
            return np.inf
        lo = 0.0 if hi == 1.0 else hi / 2.0
        for _ in range(BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            if mid > 0 and self._inside(x, mid):
                hi = mid
            else:
                lo = mid
        return hi

    def exact(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """(gauge, x - centre): the sign pattern the adversary uses without a gauge LP."""
        return self(x), np.asarray(x, float) - self.c


def set_gauge(backend: SetBackend, s: Any) -> LinearGauge | BisectionGauge:
    """The gauge oracle of one set: an LP where the backend gives a linear encoding."""
    try:
        enc = backend.linear_encoding(s)
    except ContractError:
        return BisectionGauge(backend, s)
    hull = backend.interval_hull(s)
    return LinearGauge(enc, backend.center(s), hull.radius)


def _vertices(w: np.ndarray) -> np.ndarray:
    """The distinct vertices of [[-w, w]] (a zero radius gives one value)."""
    return np.array(list(product(*[(-wi, wi) if wi > 0 else (0.0,) for wi in np.asarray(w, float)])))


def robust_step(gauge: LinearGauge, input_box: Box, vertices: np.ndarray) -> Callable[..., tuple[float, np.ndarray | None]]:
    """Property (iii) at one x, exactly, for f = f0(x) + f1(x) u: the map (f0, f1) -> (s*, u*)
    with s* = min over u in T_u,k of max over the vertices v of W of the gauge of
    f0 + f1 u + v in Lambda_{k+1} (one u for every disturbance): s* <= 1 iff some u in T_u,k
    keeps f(x, u) + W inside Lambda_{k+1}. One ``GaugeLP`` per k, re-solved per point."""
    se = gauge.se
    lp = GaugeLP(se, len(vertices), input_box)

    def solve(f0: np.ndarray, f1: np.ndarray) -> tuple[float, np.ndarray | None]:
        z0 = (np.asarray(f0, float)[None, :] + vertices - se.c) / se.d
        s, u, _ = lp.solve(z0, np.asarray(f1, float) / se.d[:, None])
        return s, u

    return solve


# ---------------------------------------------------------------------------------------------
# The report
# ---------------------------------------------------------------------------------------------


@dataclass
class _Findings:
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
    return float(res.x[-1]), se.c + se.d * res.x[:n]


def _separating_direction(backend: SetBackend, s: Any, box: Box) -> float:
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


def _check_sets(run: LoadedRun, gauges: list, findings: _Findings, rng: np.random.Generator) -> None:
    """(i), (ii) and the construction's invariants, exactly (module docstring)."""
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
            gap = _separating_direction(be, s, bad)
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


def _check_steps(run: LoadedRun, gauges: list, controller_fn: Callable[[], Any], findings: _Findings,
                 rng: np.random.Generator, samples: int, show: bool) -> dict[str, int]:
    """(iii) at sampled points of every Lambda_k (module docstring); returns the points checked
    by the exact LP and through the run's controller. A solver failure leaves the point
    undecided, which is reported as a violation of kind "undecided"."""
    vertices = _vertices(run.study.spec.w)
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


def _rollouts(run: LoadedRun, gauges: list, controller, findings: _Findings, rng: np.random.Generator,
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
        guarded(lambda: visit(r, 0, Z[r]), r, 0)
    steps: Any = range(N)
    if show:
        from tqdm import tqdm

        steps = tqdm(steps, desc=f"certify: {count} rollouts", unit="k", leave=False)
    for k in steps:
        for r in np.flatnonzero(live):
            guarded(lambda: advance(r, k), r, k)
    for r in np.flatnonzero(live):
        if not spec.target.contains(Z[r]):
            report(r, "rollout_target", N, Z[r], f"z_{N} is not in Xt")
    return int(bad.sum())


def certify_run(run_dir: str | Path, rollouts: int = 10000, seed: int = 0, progress: bool | None = None,
                *, samples_per_step: int = 8) -> dict[str, Any]:
    """Certify the chain of a ``setreps run`` output folder (module docstring); write
    RUN_DIR/certificate.json and return the same report.

    ``rollouts`` closed loops, split evenly over ``DISTURBANCES``; ``samples_per_step`` points
    of ``backend.sample`` per Lambda_k in the step check, besides its 2n + EXTREME_DIRECTIONS
    support points (polyhedral sets). ``progress``: tqdm bars (None: when stderr is a
    terminal). Bad input raises a typed ``InputError``; violations are reported, not raised.

    Margins (``report["margins"]``, negative = violated): ``operating``, ``state_box``,
    ``target``, ``input_box``: the smallest gap between a set's interval hull and the box, as
    a fraction of the box's radius; ``unsafe``: the smallest relative growth of a Lambda_k
    that would reach an unsafe box; ``initial``, ``steps``, ``rollouts``: 1 - gauge (x~_0 in
    Lambda_0; the robust next state f(x, u) + W in Lambda_{k+1}; rollout states z_k, k >= 1, in
    Lambda_k, also by disturbance kind as ``rollouts_uniform`` etc.). ``worst_margin`` is the
    smaller of ``steps`` and ``rollouts``.
    """
    if int(rollouts) < 0 or int(samples_per_step) < 0:
        raise InputError(f"certify: rollouts and samples_per_step must be >= 0, got {rollouts}, {samples_per_step}")
    t_start = time.perf_counter()
    run = load_run(run_dir)
    show = progress if progress is not None else sys.stderr.isatty()
    rng = np.random.default_rng(seed)
    seconds: dict[str, float] = {"load": time.perf_counter() - t_start}
    findings = _Findings()

    t0 = time.perf_counter()
    gauges = [set_gauge(run.backend, s) for s in run.sets]
    _check_sets(run, gauges, findings, rng)
    seconds["sets"] = time.perf_counter() - t0

    cache: dict[str, Any] = {}

    def controller():
        if "ctl" not in cache:
            t = time.perf_counter()
            cache["ctl"] = run_controller(run)
            seconds["controller_build"] = time.perf_counter() - t
        return cache["ctl"]

    t0 = time.perf_counter()
    points = _check_steps(run, gauges, controller, findings, rng, int(samples_per_step), show)
    seconds["steps"] = time.perf_counter() - t0 - seconds.get("controller_build", 0.0)
    count = int(rollouts)
    ctl = controller() if count else None
    t0 = time.perf_counter()
    bad_rollouts = _rollouts(run, gauges, ctl, findings, rng, count, show)
    seconds["rollouts"] = time.perf_counter() - t0
    seconds["total"] = time.perf_counter() - t_start

    system = run.study.system
    margins = findings.margins
    gauge_margins = [margins[key] for key in ("steps", "rollouts") if key in margins]
    report: dict[str, Any] = {
        "run_dir": str(run.run_dir), "study": run.study.name, "study_path": run.summary["study_path"],
        "backend": run.backend.name, "backend_params": run.backend.params,
        "N": run.N, "n": system.n, "m": system.m, "seed": int(seed),
        "certified": findings.total == 0,
        "points_checked": points["exact_lp"] + points["controller"],
        "points_by_method": points,
        "rollouts": count,
        "rollouts_by_disturbance": {kind: sum(1 for r in range(count) if DISTURBANCES[r % len(DISTURBANCES)] == kind)
                                    for kind in DISTURBANCES},
        "adversary": "the vertex w * sign(grad gauge_{k+1}(y)) of W at the undisturbed next state y",
        "violating_rollouts": bad_rollouts,
        "violations": findings.total,
        "violations_by_check": dict(sorted(findings.counts.items())),
        "violation_list": findings.listed,
        "worst_margin": min(gauge_margins) if gauge_margins else None,
        "margins": {key: float(value) for key, value in sorted(margins.items())},
        "seconds": seconds,
    }
    text = json.dumps(_plain(report), indent=2, allow_nan=False)
    (run.run_dir / "certificate.json").write_text(text + "\n")
    return report


def format_margin(margin: float | None) -> str:
    """A worst margin 1 - gauge as printed, with how the verdict reads a negative one: down to
    -GAUGE_TOL it is rounding (the point counts as inside), below that a violation."""
    if margin is None:
        return "n/a"
    if margin >= 0.0:
        return f"{margin:.3g}"
    if margin >= -GAUGE_TOL:
        return f"{margin:.3g} (within the rounding tolerance {GAUGE_TOL:g}: counts as inside)"
    return f"{margin:.3g} (beyond the rounding tolerance {GAUGE_TOL:g}: a violation)"


def format_report(report: dict[str, Any]) -> str:
    """The certificate as lines for the terminal."""
    verdict = "CERTIFIED" if report["certified"] else f"{report['violations']} VIOLATION(S)"
    by = ", ".join(f"{v} {k}" for k, v in report["rollouts_by_disturbance"].items())
    lines = [
        f"certificate of {report['run_dir']}: {verdict}",
        f"  study {report['study']} (N = {report['N']}), backend {report['backend']} {report['backend_params']}",
        f"  points checked: {report['points_checked']} ({report['points_by_method']['exact_lp']} by the "
        f"exact robust LP, {report['points_by_method']['controller']} through the run's controller)",
        f"  rollouts: {report['rollouts']} ({by}); violating: {report['violating_rollouts']}",
        f"  worst margin (1 - gauge): {format_margin(report['worst_margin'])}",
        "  margins: " + ", ".join(f"{k} {v:.3g}" for k, v in report["margins"].items()),
        "  seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in report["seconds"].items()),
    ]
    if report["violations"]:
        lines.append("  violations by check: " + ", ".join(f"{k} {v}" for k, v in report["violations_by_check"].items()))
        for v in report["violation_list"][:10]:
            where = f" (rollout {v['rollout']}, {v['disturbance']})" if "rollout" in v else ""
            lines.append(f"    k={v['k']} {v['check']}{where}: {v['detail']}")
        if report["violations"] > 10:
            lines.append(f"    ... {report['violations'] - 10} more in certificate.json")
    return "\n".join(lines)


def _plain(obj: Any) -> Any:
    """JSON-ready copy: numpy scalars and arrays as numbers and lists, infinities as strings."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, (np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else str(float(obj))
    if obj is None or isinstance(obj, (str, int, bool)):
        return obj
    return str(obj)
