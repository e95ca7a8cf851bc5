"""Gauges of points in the sets of a chain, for the certificate: LPs for a polyhedral set
(in the set's own scaled coordinates), bisection on ``backend.contains`` otherwise, and the
robust step LP of property (iii) (``setreps.certify``).

The encoding here is the certificate's own (``ScaledEncoding``, ``GaugeLP``), independent of
the controller's LPs (``setreps.controller_rows``, ``setreps.tracking_lp``) on purpose: a
mistake in those cannot hide in the check of what they computed. The LPs are ``HighsModel``s
solved with the one retry policy of ``setreps.lp.highs`` (``RETRIES``); each optimal point is
checked here against every row and bound before it is used (``_solve``).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product
from typing import Any, Callable

import numpy as np

from ..backend import LinearEncoding, SetBackend
from ..boxes import Box
from ..errors import ContractError, SolverError
from ..lp.highs import LPResult
from ..lp.model import HighsModel
# The LPs here run in coordinates scaled to each set (rows of unit max-norm, radii floored at
# MIN_SCALE), where HiGHS's feasibility tolerance is relative to the set's size.
from ..tolerances import FEASIBILITY_TOL, MIN_SCALE

#: Gauges below this are reported as this: the perspective LP bounds t = 1/s by its inverse,
#: which keeps it well scaled for points at (or within rounding of) the centre.
MIN_GAUGE = 1e-6
#: Bisection steps of the gauge of a non-polyhedral set on ``backend.contains`` (2^-40).
BISECTION_STEPS = 40


@dataclass(frozen=True)
class ScaledEncoding:
    """A ``LinearEncoding`` in the set's own coordinates z = (x - c) / d (c its centre, d its
    interval-hull radius), each row divided by its max-norm (the certificate's own encoding:
    see the module docstring):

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
        assert res.x is not None  # solve_with_retries checks optimal results only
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
    return res.x, not res.elsewhere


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
            assert input_box is not None  # m > 0 only with an input box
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


def box_vertices(w: np.ndarray) -> np.ndarray:
    """The distinct vertices of [[-w, w]] (a zero radius gives one value)."""
    return np.array(list(product(*[(-wi, wi) if wi > 0 else (0.0,) for wi in np.asarray(w, float)])))


def robust_step(gauge: LinearGauge, input_box: Box,
                vertices: np.ndarray) -> Callable[..., tuple[float, np.ndarray | None]]:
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
