"""An independent certificate for a computed chain Lambda_0..Lambda_N: ``setreps certify RUN_DIR``.

Theorem 8's conclusion (every z_k in Xo \\ Xu and z_N in Xt, for any z_0 in Lambda_0 and any
disturbances w_k in W) follows by induction from three properties of the chain alone:

(i)   every Lambda_k lies in Xo \\ Xu;
(ii)  Lambda_N lies in Xt;
(iii) for every x in Lambda_k there is an input u in T_u,k (a subset of U) with
      f(x, u) + W inside Lambda_{k+1}, i.e. f(x, u) + v in Lambda_{k+1} for every vertex v
      of W = [[-w, w]] (Lambda_{k+1} is convex).

This package checks them from what a run wrote (``summary.json`` and ``sets.npz``), written
apart from the code that computed the chain: it does not call ``setreps.recursion``, reads
none of the run's verdicts, and never uses the backend's inner difference or the
linearization (eq. (7), Lemma 5) in its checks. It rebuilds the study (``load_study``) and the
backend (``setreps.registry``) and checks:

- sets: (i) exactly (the interval hull inside Xo; for each unsafe box, a separation
  certificate: disjoint hulls, else the LP "min gauge of Lambda_k over the box" > 1 on the
  backend's ``linear_encoding``, else, for a non-polyhedral set, a separating direction
  h_Lambda(l) < min_{x in box} l^T x found from the backend's exact ``support``), (ii)
  exactly, the construction's invariants Lambda_k inside T_x,k and T_u,k inside U, and
  x~_0 in Lambda_0 (Theorem 8: Xi meets Lambda_0);
- steps: (iii) at extreme points (support points in the axis and random directions) and
  random points (``backend.sample``) of every Lambda_k. For a system affine in control
  (f = f0(x) + f1(x) u) and a polyhedral Lambda_{k+1}, one LP of this package decides it
  exactly: min s over (u in T_u,k, lam_v) such that f0(x) + f1(x) u + v lies in Lambda_{k+1}
  scaled by s about its centre for EVERY vertex v of W; the margin is 1 - s. Otherwise the
  run's controller (eq. (15) or its relaxation) proposes u and f(x, u) + v is tested for every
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
``setreps.lp.highs`` (``RETRIES``), every optimal point checked here (``gauges``).

The modules, in the order of a certificate: ``loading`` (the run read back, its study and
backend rebuilt), ``gauges`` (the gauge of a point in a set: LPs, or bisection on
``contains``), ``checks`` (properties (i)-(iii) and the rollouts), ``report``
(``certify_run``, the report and its text).
"""

from .checks import BOX_TOL, DISTURBANCES, EXTREME_DIRECTIONS, MAX_LISTED, WITNESS_SAMPLES, Findings
from ..tolerances import GAUGE_TOL, MIN_SCALE
from .gauges import (BISECTION_STEPS, MIN_GAUGE, BisectionGauge, GaugeLP, LinearGauge,
                     ScaledEncoding, box_vertices, robust_step, set_gauge)
from .loading import MATCH_TOL, LoadedRun, load_run, run_controller
from .report import certify_run, format_margin, format_report

__all__ = ["BISECTION_STEPS", "BOX_TOL", "DISTURBANCES", "EXTREME_DIRECTIONS", "GAUGE_TOL", "MATCH_TOL",
           "MAX_LISTED", "MIN_GAUGE", "MIN_SCALE", "WITNESS_SAMPLES", "BisectionGauge", "Findings", "GaugeLP",
           "LinearGauge", "LoadedRun", "ScaledEncoding", "box_vertices", "certify_run", "format_margin",
           "format_report", "load_run", "robust_step", "run_controller", "set_gauge"]
