"""``setreps bench`` next to ZonoOpt (issue 9): constrained-zonotope backward steps and point
membership on the same sets, with the answers compared.

The workload is the tail of Theorem 8 on the Dubins study of Section V-A: the last ``steps``
backward steps (k = N-1 down to N-steps, from Lambda_N = T_x,N), each with the data Algorithm 1
chose (A_k, B_k, c_k of eq. (7), T_x,k, T_u,k, w_bar = the radius of W(T_x,k, T_u,k)), replayed
with fixed data by three chains of the one-step operator R_k of eq. (13):

- ``setreps_chain``: the constrained-zonotope backend's operators, in the recursion's order
  (``setreps.recursion.one_step`` then ``backend.reduce``): the Vinod difference, the exact
  affine map and sum (Scott et al. 2016, eqs. (11)-(12)), the box intersection of eq. (13) on the
  faces the set reaches (n hull LPs per step decide which; the other faces are redundant and
  left out, exactly), and exact redundancy removal (no reduction budgets: the paper's variant).
- ``setreps_algebra_chain``: the same formulas with no LP, and the box intersected on every
  coordinate as ZonoOpt does; it must give ZonoOpt's sets to rounding.
- ``zonoopt_chain``: ZonoOpt's ``pontry_diff(S, W, exact=False)``, ``affine_map``,
  ``minkowski_sum`` and ``intersection`` with the box as a ``Zono``.

What ZonoOpt's operators are (its docstrings in the 2.5.0 wheel, and src/SetOperations.cpp of
psu-PAC-Lab/ZonoOpt): ``pontry_diff(..., exact=False)`` is the inner difference of Vinod, Weiss
and Di Cairano (the one setreps uses: D = diag(1 - |[G; A]^+ [G_W; 0]| 1), G D, A D), exact only
when [G; A] is square and invertible; ``exact=True`` (the default) intersects the translates S + g and S - g
per generator of W, which is exact but multiplies the generators by 2^(columns of W) per step
(8 per step here), so it cannot run 15 steps; ``affine_map``, ``minkowski_sum`` and
``intersection`` are exact (eqs. (11)-(13)). Its optimization (``support``, ``contains_point``) is
ADMM at the default tolerances (``eps_prim`` 1e-3, ``eps_dual`` 1e-2): approximate. The
answers here are therefore compared by exact LPs (HiGHS) on both chains' sets, and ZonoOpt's
own ADMM answers are measured against those.

ZonoOpt is an optional dependency (``pip install setreps[bench]``). The constrained-zonotope
backend is loaded through the registry (``setreps.registry.load_class``): the core imports no
backend module, and the sets here are that backend's values, used through their own methods.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from .backend import SetBackend
from .bench import Measurement, _timed_side_by_side
from .boxes import Box
from .errors import EmptyBackwardSetError, InputError, ShapeError
from .geometry import gauge
from .problem import TrackingProblem
from .recursion import one_step, optimized_boxes
from .registry import load_class
from .run import backward_options, build_problem, make_backend
from .studyfile import load_study

#: The backend whose sets are compared with ZonoOpt's (by its registered name).
BACKEND = "constrained_zonotope"
#: A set of that backend: a constrained zonotope <c, G, A, b> (its ``ConstrainedZonotope``).
ConstrainedZonotope = Any

#: How to get ZonoOpt (the optional extra declared in pyproject.toml).
ZONOOPT_HINT = "pip install setreps[bench]"
#: Backward steps replayed by the benchmark (issue 9).
STEPS = 15
#: Rounds of the chains' timing (each round runs the three chains once, in turn; medians):
#: a chain takes milliseconds, and the host's speed drifts over seconds.
CHAIN_ROUNDS = 25
#: Random directions of the support-function comparison of two sets.
DIRECTIONS = 200
#: Sample points of each set whose gauge in the other is computed (exact LPs).
SAMPLES = 100
#: Directions whose support is also asked of ZonoOpt's ADMM (one ADMM solve each).
ADMM_DIRECTIONS = 50
#: Rays of the membership workload: the points are c + (1 + delta)(p - c) for a support
#: point p in a random direction, so that the gauge of each point is exactly 1 + delta.
RAYS = 20
#: Relative offsets from the boundary along each ray (negative: inside, positive: outside).
#: They are >= 1e-4 so that the LP tolerances (1e-9 on the factors, ~1e-9 on the support
#: point's position) cannot decide them.
DELTAS = (-0.5, -0.1, -0.03, -0.01, -0.003, -0.001, -1e-4, 1e-4, 0.001, 0.003, 0.01, 0.03, 0.1, 0.5)
#: A set computed on the backend's arrays counts as the same as another when their arrays
#: agree to this (relative to the largest entry): the rounding of identical formulas.
SAME_ARRAYS = 1e-12


@lru_cache(maxsize=1)
def cz_backend() -> SetBackend:
    """The constrained-zonotope backend at its default options (Gamma0 = [G; A]^+ [I_n; 0] in
    its difference, as ZonoOpt's), from the registry."""
    return load_class(BACKEND)()


def zonoopt_available() -> bool:
    """True if ``zonoopt`` can be imported."""
    try:
        _zonoopt()
    except InputError:
        return False
    return True


def _zonoopt():
    try:
        import zonoopt
    except ImportError as exc:
        raise InputError(f"the ZonoOpt comparison needs the optional package zonoopt ({ZONOOPT_HINT})") from exc
    return zonoopt


def to_zonoopt(s: ConstrainedZonotope):
    """<c, G, A, b> as a ``zonoopt.ConZono`` (the same set, the same arrays)."""
    import scipy.sparse as sp

    zo = _zonoopt()
    return zo.ConZono(sp.csc_matrix(s.G), s.c, sp.csc_matrix(s.A), s.b)


def from_zonoopt(z) -> ConstrainedZonotope:
    """A ``zonoopt`` zonotope / constrained zonotope as a ``ConstrainedZonotope`` (in [-1, 1]
    form; ZonoOpt's 0-1 form is converted on a copy)."""
    if z.is_empty_set() or z.is_hybzono():
        raise ShapeError(f"expected a zonoopt ConZono or Zono, got {z!r}")
    if z.is_0_1_form():
        z = z.copy()
        z.to_canonical_form()
    return cz_backend().from_arrays({"c": np.asarray(z.c, float).ravel(), "G": z.G.toarray(), "A": z.A.toarray(),
                                     "b": np.asarray(z.b, float).ravel()})


@dataclass(frozen=True)
class ReplayStep:
    """The fixed data of backward step k: the chosen T_x,k = x_k + [[-rx, rx]], T_u,k =
    u_k + [[-ru, ru]], and w_bar (radius of W(T_x,k, T_u,k), eq. (13))."""

    k: int
    rx: np.ndarray
    ru: np.ndarray
    w_bar: np.ndarray


@dataclass
class Replay:
    """The last steps of Theorem 8 on one study: the problem, the CZ backend, the steps
    (k = N-1 first) and the sets the recursion computed, ``sets[0]`` = Lambda_N,
    ``sets[i + 1]`` = Lambda_{steps[i].k}."""

    problem: TrackingProblem
    backend: SetBackend
    steps: list[ReplayStep]
    sets: list[ConstrainedZonotope]

    def affine(self, step: ReplayStep) -> tuple[np.ndarray, np.ndarray, np.ndarray, Box]:
        """(A_k^{-1}, t, G_u, T_x,k) of eq. (13): the preimage is A_k^{-1} Phi + t + <0, G_u>
        with t = -A_k^{-1}(c_k + B_k u_k) and G_u = A_k^{-1} B_k diag(ru), as in
        ``setreps.recursion.one_step``."""
        lin, traj = self.problem.lin, self.problem.traj
        A_inv, t, a_inv_b = lin.preimage(step.k)
        box = Box._of(traj.x[step.k] - step.rx, traj.x[step.k] + step.rx)
        return A_inv, t, a_inv_b * step.ru, box


def replay_data(steps: int = STEPS, study: str = "dubins") -> Replay:
    """Algorithm 1 and OrderReduction for k = N-1, ..., N-steps, exactly as
    ``backward_recursion`` runs them (``optimized_boxes`` then ``backend.reduce`` with the
    study's options): the choice at k depends only on Lambda_{k+1}, so these steps are those of
    the full recursion, without paying for the other N - steps."""
    st = load_study(study)
    problem = build_problem(st)
    backend = make_backend(st, "constrained_zonotope")
    if not isinstance(backend, load_class(BACKEND)):
        raise InputError(f"the ZonoOpt comparison needs the constrained_zonotope backend, got {backend.name!r}")
    if not 1 <= int(steps) <= problem.N:
        raise InputError(f"steps must lie in 1..N = {problem.N}, got {steps!r}")
    n = problem.system.n
    factors = backward_options(st, progress=False).factors(n + problem.system.m)
    sets = [backend.from_box(problem.tubes.state_box(problem.N))]
    records = []
    for k in range(problem.N - 1, problem.N - 1 - int(steps), -1):
        _, rset, _, wb, radii, *_ = optimized_boxes(backend, problem, k, sets[-1], factors)
        sets.append(backend.reduce(rset))
        records.append(ReplayStep(k, radii[:n], radii[n:], np.asarray(wb, float)))
    return Replay(problem, backend, records, sets)


def setreps_chain(replay: Replay) -> list[ConstrainedZonotope]:
    """Lambda_N, then R_k of eq. (13) by the backend's operators and ``reduce``, per step
    (the recursion's operator sequence on the fixed data)."""
    be, problem = replay.backend, replay.problem
    out = [replay.sets[0]]
    for step in replay.steps:
        rset, _ = one_step(be, problem, step.k, be.difference(out[-1]), step.rx, step.ru, step.w_bar,
                           final=be.refines_final)
        if rset is None:
            raise EmptyBackwardSetError(f"ZonoOpt comparison, step k={step.k}: the setreps chain is empty",
                                        step=step.k)
        out.append(be.reduce(rset))
    return out


def setreps_algebra_chain(replay: Replay) -> ConstrainedZonotope:
    """The final set of eq. (13) by ZonoOpt's formulas on setreps' arrays, without any LP: the
    Vinod difference, eqs. (11)-(12), and eq. (13) with the box <x_k, diag(rx)> on every coordinate
    (the representation ZonoOpt builds, with its redundant faces)."""
    be = cz_backend()
    s = replay.sets[0]
    for step in replay.steps:
        phi = be.difference(s)(step.w_bar)
        if phi is None:
            raise EmptyBackwardSetError(f"ZonoOpt comparison, step k={step.k}: the algebra chain is empty",
                                        step=step.k)
        A_inv, t, Gu, box = replay.affine(step)
        pre = phi.affine_map(A_inv, t).minkowski_sum(np.zeros(s.dim), Gu)
        s = pre.intersection(be.from_box(box))
    return s


def zonoopt_chain(replay: Replay, exact: bool = False):
    """The final set of eq. (13) by ZonoOpt's operators (a ``zonoopt.ConZono``).

    ``exact``: ZonoOpt's exact Pontryagin difference (translates intersected per generator of
    W: 2^n times the generators per step); False: its inner Vinod difference."""
    import scipy.sparse as sp

    zo = _zonoopt()
    s0 = replay.sets[0]
    z = zo.ConZono(sp.csc_matrix(s0.G), s0.c, sp.csc_matrix(s0.A), s0.b)
    n = s0.dim
    for step in replay.steps:
        phi = zo.pontry_diff(z, zo.Zono(sp.csc_matrix(np.diag(step.w_bar)), np.zeros(n)), exact)
        if phi.is_empty_set():
            raise EmptyBackwardSetError(f"ZonoOpt comparison, step k={step.k}: ZonoOpt's difference is empty",
                                        step=step.k)
        A_inv, t, Gu, box = replay.affine(step)
        pre = zo.minkowski_sum(zo.affine_map(phi, sp.csc_matrix(A_inv), t), zo.Zono(sp.csc_matrix(Gu), np.zeros(n)))
        z = zo.intersection(pre, zo.Zono(sp.csc_matrix(np.diag(box.radius)), box.center))
    return z


def same_arrays(a: ConstrainedZonotope, b: ConstrainedZonotope) -> bool:
    """a and b have the same shapes and arrays to SAME_ARRAYS (relative)."""
    if a.G.shape != b.G.shape or a.A.shape != b.A.shape:
        return False
    scale = max(1.0, float(np.abs(a.G).max()), float(np.abs(a.A).max(initial=0.0)), float(np.abs(a.c).max()))
    gap = max(float(np.abs(a.c - b.c).max()), float(np.abs(a.G - b.G).max()),
              float(np.abs(a.A - b.A).max(initial=0.0)), float(np.abs(a.b - b.b).max(initial=0.0)))
    return gap <= SAME_ARRAYS * scale


@dataclass
class SetComparison:
    """Two sets a, b about a common centre c, by exact LPs: support values h(l) - l^T c in
    ``directions`` random unit directions, the gauge in each set of sample points of the other
    (extreme points and convex combinations), and the exact inscribed-box radii about c."""

    directions: int
    max_rel_gap: float  # max_l |h_a(l) - h_b(l)| / (h_b(l) - l^T c)
    mean_rel_gap: float  # mean_l (h_a(l) - h_b(l)) / (h_b(l) - l^T c): > 0 where a is larger
    a_in_b: float  # max gauge in b of a's sample points (<= 1: all of them lie in b)
    b_in_a: float
    radius_a: float | None = None  # exact inscribed-box radius about c (None: not computed)
    radius_b: float | None = None

    def text(self, a: str, b: str) -> str:
        radii = "" if self.radius_a is None else \
            f"; inscribed box radius {self.radius_a:.4g} vs {self.radius_b:.4g}"
        return (f"support gap {a} vs {b}: max {self.max_rel_gap:.2%}, mean {self.mean_rel_gap:+.2%} "
                f"({self.directions} directions); max gauge of {a}'s points in {b} {self.a_in_b:.5f}, "
                f"of {b}'s in {a} {self.b_in_a:.5f}{radii}")


def _support_points(s: ConstrainedZonotope, directions: np.ndarray) -> np.ndarray:
    """A maximiser of l^T x over s per row l of ``directions``: one persistent support LP
    (``FactorLP``) for all of them, the closed form sign(G^T l) for a zonotope."""
    lp = s.factor_lp() if s.num_constraints else None
    xi = [np.sign(s.G.T @ d) if lp is None else lp.maximize(s.G.T @ d) for d in directions]
    return s.c + np.array(xi) @ s.G.T


def support_values(s: ConstrainedZonotope, directions: np.ndarray) -> np.ndarray:
    """h_s(l) per row l of ``directions`` (exact LPs)."""
    return np.einsum("ij,ij->i", directions, _support_points(s, directions))


def unit_directions(rng: np.random.Generator, count: int, n: int) -> np.ndarray:
    """``count`` directions uniform on the unit sphere of R^n (ADMM's tolerances are absolute,
    so the directions' length matters to ZonoOpt's answers)."""
    d = rng.normal(size=(count, n))
    return d / np.linalg.norm(d, axis=1)[:, None]


def compare_sets(a: ConstrainedZonotope, b: ConstrainedZonotope, backend: SetBackend,
                 rng: np.random.Generator, directions: int = DIRECTIONS, samples: int = SAMPLES,
                 radii: bool = True) -> SetComparison:
    """``SetComparison`` of a and b about a's centre (support LPs on one persistent model per
    set; gauges by the generic LP of ``setreps.geometry.gauge``; the exact inscribed-box radii
    only with ``radii``: that LP has 2^(n-1) copies of the factors, ~100 MB for 344 of them)."""
    c = a.c
    dirs = unit_directions(rng, directions, a.dim)
    ha = support_values(a, dirs) - dirs @ c
    hb = support_values(b, dirs) - dirs @ c
    rel = (ha - hb) / hb
    enc_a, enc_b = a.encoding(), b.encoding()
    out = SetComparison(directions, float(np.abs(rel).max()), float(rel.mean()),
                        max(gauge(enc_b, x) for x in backend.sample(a, rng, samples)),
                        max(gauge(enc_a, x) for x in backend.sample(b, rng, samples)))
    if radii:
        ra, rb = backend.exact_inscribed_radius(a, c), backend.exact_inscribed_radius(b, c)
        # None (above EXACT_INSCRIBED_MAX_DIM, or no linear encoding) stays "not computed"
        out.radius_a = None if ra is None else float(ra)
        out.radius_b = None if rb is None else float(rb)
    return out


def admm_support_error(z, exact: ConstrainedZonotope, directions: np.ndarray) -> tuple[float, float, bool]:
    """ZonoOpt's ADMM support of z (default settings) against the exact LP support of the same
    set: (max, median) of |h_admm - h| / (h - l^T c), and whether ADMM reported convergence in
    every direction."""
    zo = _zonoopt()
    c = exact.c
    h = support_values(exact, directions) - directions @ c
    rel, converged = [], True
    for d, hd in zip(directions, h):
        sol = zo.OptSolution()
        value = float(z.support(d, solution=sol)) - float(d @ c)
        converged &= bool(sol.converged)
        rel.append(abs(value - hd) / hd)
    return float(np.max(rel)), float(np.median(rel)), converged


def membership_points(s: ConstrainedZonotope, rng: np.random.Generator, rays: int = RAYS,
                      deltas: Sequence[float] = DELTAS) -> tuple[np.ndarray, np.ndarray]:
    """(points, delta): c + (1 + delta)(p - c) for support points p of s in ``rays`` random
    directions. s is centred (b = 0: c is an interior point), p is on its boundary, so the gauge
    of each point about c is 1 + delta: it is in s iff delta <= 0 (the answer is known without
    a membership LP)."""
    if not s.is_centered:
        raise InputError("membership_points needs a centred constrained zonotope (b = 0)")
    p = _support_points(s, rng.normal(size=(rays, s.dim)))
    dl = np.tile(np.asarray(deltas, float), rays)
    return s.c + (1.0 + dl)[:, None] * np.repeat(p - s.c, len(deltas), axis=0), dl


@dataclass
class MembershipComparison:
    """Answers of setreps' exact LP and ZonoOpt's ADMM on the points of ``membership_points``."""

    points: int
    setreps_wrong: int
    zonoopt_wrong: int
    zonoopt_false_inside: int  # outside points ZonoOpt calls inside
    zonoopt_false_outside: int
    worst_delta: float  # largest |delta| ZonoOpt got wrong (0 if none)
    wrong_by_delta: dict[float, int]

    def text(self) -> str:
        wrong = ", ".join(f"{d:+g}: {c}" for d, c in self.wrong_by_delta.items() if c)
        return (f"{self.points} points c + (1 + d)(p - c), |d| in [1e-4, 0.5]; exact LP wrong {self.setreps_wrong}; "
                f"ZonoOpt ADMM wrong {self.zonoopt_wrong} ({self.zonoopt_false_inside} outside called inside, "
                f"{self.zonoopt_false_outside} inside called outside; worst |d| {self.worst_delta:g}"
                + (f"; by d: {wrong}" if wrong else "") + ")")


def compare_membership(inside_sr: np.ndarray, inside_zo: np.ndarray, delta: np.ndarray) -> MembershipComparison:
    truth = delta <= 0
    wrong = inside_zo != truth
    by = {float(d): int(np.sum(wrong[delta == d])) for d in np.unique(delta)}
    return MembershipComparison(int(delta.size), int(np.sum(inside_sr != truth)), int(wrong.sum()),
                                int(np.sum(wrong & ~truth)), int(np.sum(wrong & truth)),
                                float(np.abs(delta[wrong]).max()) if wrong.any() else 0.0, by)


def exact_difference_gap(replay: Replay, index: int, rng: np.random.Generator, directions: int = DIRECTIONS,
                         samples: int = SAMPLES) -> SetComparison:
    """The Vinod difference of setreps at step ``index`` against ZonoOpt's exact difference
    (translates intersected) of the same minuend Lambda_{k+1} by [[-w_bar, w_bar]]: how much the
    inner difference loses in one step (a = setreps, b = exact)."""
    import scipy.sparse as sp

    zo = _zonoopt()
    step = replay.steps[index]
    minuend = replay.sets[index]
    be = replay.backend
    phi = be.difference(minuend)(step.w_bar)
    if phi is None:
        raise EmptyBackwardSetError(f"ZonoOpt comparison, step k={step.k}: the Vinod difference is empty",
                                    step=step.k)
    w = zo.Zono(sp.csc_matrix(np.diag(step.w_bar)), np.zeros(minuend.dim))
    exact = from_zonoopt(zo.pontry_diff(to_zonoopt(minuend), w, True))
    return compare_sets(phi, exact, be, rng, directions, samples, radii=False)


def bench_zonoopt(repeats: int, steps: int = STEPS, seed: int = 0) -> list[Measurement]:
    """The rows of issue 9, ZonoOpt as the baseline (speedup = ZonoOpt seconds / setreps seconds):

    1. "CZ {steps} backward steps: setreps vs ZonoOpt": the backend's chain vs ZonoOpt's,
       with their final sets compared by exact LPs and ZonoOpt's ADMM support error;
    2. the same with setreps on ZonoOpt's formulas (no LP): the same sets, to rounding;
    3. "CZ point membership: setreps vs ZonoOpt [ms/point]" on the setreps chain's final set:
       HiGHS LP vs ADMM ``contains_point``, with the wrong answers counted.

    Medians of ``max(repeats, CHAIN_ROUNDS)`` rounds of the three chains, and of
    ``max(repeats, 5)`` rounds of the two membership workloads, each round running the
    workloads in turn (``bench._timed_side_by_side``). Raises InputError without zonoopt."""
    _zonoopt()
    rng = np.random.default_rng(seed)
    replay = replay_data(steps)
    be = replay.backend
    reps = max(int(repeats), 5)
    (wall, cpu, chain), (base, _, z), (wall2, cpu2, alg) = _timed_side_by_side(
        [lambda: setreps_chain(replay), lambda: zonoopt_chain(replay), lambda: setreps_algebra_chain(replay)],
        max(reps, CHAIN_ROUNDS))
    ours, theirs = chain[-1], from_zonoopt(z)
    cmp = compare_sets(ours, theirs, be, rng)
    admm_max, admm_median, converged = admm_support_error(z, theirs, unit_directions(rng, ADMM_DIRECTIONS, ours.dim))
    k0 = replay.steps[-1].k
    vinod = exact_difference_gap(replay, len(replay.steps) - 1, rng, DIRECTIONS // 2, SAMPLES // 2)
    sizes = (f"sizes (generators x constraints) setreps {ours.num_generators}x{ours.num_constraints}, "
             f"ZonoOpt {theirs.num_generators}x{theirs.num_constraints}")
    rows = [Measurement(
        f"CZ {steps} backward steps: setreps vs ZonoOpt", wall, cpu, base,
        f"dubins k={replay.problem.N - 1}..{k0} replayed on the recursion's boxes; setreps: backend operators "
        f"(hull LPs prune redundant box faces, exact redundancy removal), ZonoOpt: pontry_diff(exact=False) "
        f"(Vinod, the same inner difference); {sizes}; {cmp.text('setreps', 'ZonoOpt')}; ZonoOpt ADMM support "
        f"error vs exact LP: max {admm_max:.1%}, median {admm_median:.1%} (converged: {converged}); the Vinod "
        f"difference at k={k0} vs ZonoOpt's exact one (pontry_diff(exact=True)): {vinod.text('Vinod', 'exact')}")]
    same = same_arrays(alg, theirs)
    rows.append(Measurement(
        f"CZ {steps} backward steps, ZonoOpt's formulas (no LP): setreps vs ZonoOpt", wall2, cpu2, base,
        f"setreps numpy arrays with every box face intersected, as ZonoOpt; same sets as ZonoOpt "
        f"to {SAME_ARRAYS:g}: {same}"))
    points, delta = membership_points(ours, rng)
    zset = to_zonoopt(ours)
    (wall3, cpu3, inside_sr), (base3, _, inside_zo) = _timed_side_by_side(
        [lambda: np.array([be.contains(ours, x) for x in points]),
         lambda: np.array([zset.contains_point(x) for x in points])], reps)
    mem = compare_membership(inside_sr, inside_zo, delta)
    per = 1e3 / len(points)
    rows.append(Measurement(
        "CZ point membership: setreps vs ZonoOpt [ms/point]", wall3 * per, cpu3 * per, base3 * per,
        f"Lambda_{k0} of the setreps chain ({ours.num_generators}x{ours.num_constraints}) for both; {mem.text()}"))
    return rows
