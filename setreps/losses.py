"""Loss attribution: what each operator of eq. (13)-(14) gives away against the exact operation.

For one step k of Theorem 8 the recursion computes, for the candidate Algorithm 1 chose,

    Phi     = Lambda_{k+1} minus [[-w_bar, w_bar]]           difference (Lemma 6 for zonotopes)
    A       = A_k^{-1} Phi + t                               affine map
    P       = A + <0, A_k^{-1} B_k diag(r_u)>                sum with the input generators
    R_k     = P intersect T_x                                box intersection (eq. (12))
    Lambda_k = OrderReduction(R_k)                           reduction (eq. (14))

``chain_losses`` runs these operators again on the recorded choice (``StepRecord``: w_bar, the
radii, ``final``) and compares each result with the EXACT result of the same operation on the
same input, in support functions about the input's centre c (every set of the recursion is
symmetric about the nominal state, docs/operators.md#symmetry):

    ratio(d) = (h_op(d) - d^T c) / (h_exact(d) - d^T c)

for the directions of ``loss_directions``. An inner operator has ratio <= 1, an exact one 1.
The exact value is a closed form (affine map, sum, reduction: the unreduced set is its own
yardstick) or an LP on the input's ``linear_encoding`` (difference, intersection); where it is
neither, the row says why (NaN, never a guess). Volumes are compared where the backend has them.
It is measurement only: the chain's sets are never touched (the operators run on a fresh
backend instance, after the recursion).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd
from scipy import sparse

from .backend import LinearEncoding, SetBackend, Tag, as_step_difference
from .boxes import Box
from .errors import ComputationError, ContractError, InputError, SolverError
from .geometry import _bound_rows
from .lp import solve_lp
from .recursion import BackwardResult, StepRecord, one_step
from .study import EXACT_PATH

#: Random unit directions besides the n axis directions, drawn from this seed.
RANDOM_DIRECTIONS = 12
DIRECTIONS_SEED = 20
#: The exact difference by a box is an LP with one copy of the input's encoding per vertex of
#: the box (2^n copies); it is solved only while 2^n (q + 1) columns stay within this.
EXACT_DIFFERENCE_MAX_COLUMNS = 20_000
#: A support value about the centre below this fraction of the set's hull radius is no
#: denominator (the exact set is flat in that direction).
FLAT = 1e-14
#: The operators of one step, in the order the recursion applies them.
OPERATORS = ("difference", "affine_map", "ellipsoid_in_box", "minkowski_sum", "intersect_box", "reduce")
COLUMNS = ("k", "operator", "ratio_min", "ratio_median", "volume_ratio", "exact_available", "reason",
           "linearization_share", "seconds")


class Unavailable(Exception):
    """The exact value of an operator cannot be computed (the message says why)."""


def loss_directions(n: int) -> np.ndarray:
    """(n + RANDOM_DIRECTIONS, n): the axis directions e_1..e_n, then unit vectors drawn from a
    normal distribution with seed DIRECTIONS_SEED. By central symmetry the ratio in -d is the
    ratio in d, so these stand for the 2n axis directions and as many random pairs."""
    rng = np.random.default_rng(DIRECTIONS_SEED)
    random = rng.normal(size=(RANDOM_DIRECTIONS, n))
    return np.vstack([np.eye(n), random / np.linalg.norm(random, axis=1, keepdims=True)])


def supports(backend: SetBackend, s: Any, directions: np.ndarray, c: np.ndarray) -> np.ndarray:
    """h_s(d) - d^T c for each row d of ``directions`` (the backend's own support function)."""
    return np.array([backend.support(s, d) for d in directions]) - directions @ c


# -- exact values by LP on a linear encoding -----------------------------------------------------

def _encoding(backend: SetBackend, s: Any) -> LinearEncoding:
    try:
        return backend.linear_encoding(s)
    except ContractError:
        raise Unavailable(f"{backend.name}: the set has no linear encoding (not polyhedral)") from None


def _scaled_rows(A: sparse.csr_matrix, b: np.ndarray) -> tuple[sparse.csr_matrix, np.ndarray]:
    """Each row of A x <= b (or = b) divided by its largest |entry| (rows of 0 stay)."""
    norm = abs(A).max(axis=1).toarray().ravel()
    norm = np.where(norm > 0, norm, 1.0)
    D = sparse.diags(1.0 / norm)
    return (D @ A).tocsr(), b / norm


def lp_supports(enc: LinearEncoding, c: np.ndarray, R: np.ndarray, shifts: np.ndarray,
                directions: np.ndarray, *, cut: np.ndarray | None = None,
                y_lo: np.ndarray | None = None, y_hi: np.ndarray | None = None) -> np.ndarray:
    """max over y of (R d)^T y, i.e. h(d) - d^T c of the set of x = c + diag(R) y with

        x + shift_j in the encoded set for every row shift_j of ``shifts`` (one copy of the
        lifting variables each),  and  y_lo <= y <= y_hi,

    with ``cut`` subtracted from the right-hand sides of the inequality rows (the Pontryagin
    difference of an H-form). The coordinates are scaled by R (the input's hull radius), so a
    thin set is an LP of O(1) rows. One-shot HiGHS LPs (``setreps.lp.solve_lp``; a persistent
    model re-solved from the previous basis was slower on these LPs, 2-30 s against 3 s for the
    18 directions of a quadrotor step); a status other than optimal is a ``SolverError``, never
    a value."""
    n, q = enc.n, enc.q
    ne, npr = enc.e.size, enc.p0.size
    Ex, El = enc.Ex.reshape(ne, n), enc.El.reshape(ne, q)
    Px, Pl = enc.Px.reshape(npr, n), enc.Pl.reshape(npr, q)
    rhs = enc.p0 + enc.p1 - Px @ c - (0.0 if cut is None else cut)
    lam_lo, lam_hi, keep = _bound_rows(Px, Pl, rhs)
    Px, Pl, rhs = Px[keep], Pl[keep], rhs[keep]
    V = len(shifts)
    ones, eye = sparse.csr_matrix(np.ones((V, 1))), sparse.identity(V, format="csr")
    blocks_eq = sparse.hstack([sparse.kron(ones, sparse.csr_matrix(Ex * R)), sparse.kron(eye, sparse.csr_matrix(El))])
    b_eq = np.concatenate([enc.e - Ex @ (c + w) for w in shifts])
    blocks_ub = sparse.hstack([sparse.kron(ones, sparse.csr_matrix(Px * R)), sparse.kron(eye, sparse.csr_matrix(Pl))])
    b_ub = np.concatenate([rhs - Px @ w for w in shifts])
    A_eq, b_eq = _scaled_rows(blocks_eq.tocsr(), b_eq)
    A_ub, b_ub = _scaled_rows(blocks_ub.tocsr(), b_ub)
    lb = np.r_[np.full(n, -np.inf) if y_lo is None else y_lo, np.tile(lam_lo, V)]
    ub = np.r_[np.full(n, np.inf) if y_hi is None else y_hi, np.tile(lam_hi, V)]
    out = np.empty(len(directions))
    for i, d in enumerate(directions):
        cost = np.r_[-(R * d), np.zeros(V * q)]
        res = solve_lp(cost, A_ub if b_ub.size else None, b_ub if b_ub.size else None,
                       A_eq if b_eq.size else None, b_eq if b_eq.size else None, lb, ub,
                       where="exact support LP (loss attribution)")
        if not res.optimal:
            raise SolverError(f"exact support LP (loss attribution): {res.status}", status=res.status)
        assert res.x is not None  # an optimal LP has a solution
        out[i] = float((R * d) @ res.x[:n])
    return out


def _hull_scale(backend: SetBackend, s: Any) -> np.ndarray:
    r = backend.interval_hull(s).radius
    return np.where(r > 0, r, 1.0)


def exact_difference(backend: SetBackend, s: Any, w_bar: np.ndarray, directions: np.ndarray,
                     c: np.ndarray) -> np.ndarray:
    """h(d) - d^T c of S minus [[-w_bar, w_bar]] (the exact set of Lemma 6's operation).

    An H-form {Px x <= p}: {Px x <= p - |Px| w_bar} (Kolmanovsky and Gilbert 1998), one LP. A
    lifted encoding (zonotope, CZ): x is in the difference iff x + v is in S for each of the
    2^n vertices v of the box, one LP with 2^n copies of the lifting variables, up to
    EXACT_DIFFERENCE_MAX_COLUMNS columns."""
    enc = _encoding(backend, s)
    R = _hull_scale(backend, s)
    if enc.q == 0 and enc.e.size == 0:
        return lp_supports(enc, c, R, np.zeros((1, enc.n)), directions, cut=np.abs(enc.Px) @ w_bar)
    columns = 2**enc.n * (enc.q + 1)
    if columns > EXACT_DIFFERENCE_MAX_COLUMNS:
        raise Unavailable(f"exact difference: 2^{enc.n} copies of a {enc.q}-variable encoding "
                          f"({columns} columns > {EXACT_DIFFERENCE_MAX_COLUMNS})")
    w = np.asarray(w_bar, float)
    return lp_supports(enc, c, R, Box(-w, w).vertices(), directions)


def exact_intersection(backend: SetBackend, s: Any, box: Box, directions: np.ndarray,
                       c: np.ndarray) -> np.ndarray:
    """h(d) - d^T c of s intersected with the box (eq. (12)'s operation): one LP on the
    encoding with the box as bounds."""
    enc = _encoding(backend, s)
    R = _hull_scale(backend, s)
    return lp_supports(enc, c, R, np.zeros((1, enc.n)), directions, y_lo=(box.lo - c) / R, y_hi=(box.hi - c) / R)


# -- one step ------------------------------------------------------------------------------------

@dataclass
class Measured:
    """One operator of one step: the support values (about the centre c) of its result and of
    the exact result, or why the exact ones are missing."""

    operator: str
    inner: np.ndarray
    exact: np.ndarray | None
    reason: str = ""
    volume_ratio: float = float("nan")
    linearization_share: float = float("nan")
    seconds: float = 0.0

    def row(self, k: int) -> dict[str, Any]:
        ratio = np.full(len(self.inner), np.nan)
        if self.exact is not None:
            ok = self.exact > FLAT * np.abs(self.exact).max()
            ratio[ok] = self.inner[ok] / self.exact[ok]
        has = bool(np.isfinite(ratio).any())
        return {"k": k, "operator": self.operator,
                "ratio_min": float(np.nanmin(ratio)) if has else np.nan,
                "ratio_median": float(np.nanmedian(ratio)) if has else np.nan,
                "volume_ratio": self.volume_ratio, "exact_available": has,
                "reason": self.reason if not has else "", "linearization_share": self.linearization_share,
                "seconds": self.seconds}


def _measure(operator: str, inner: Callable[[], np.ndarray],
             exact: Callable[[], np.ndarray]) -> Measured:
    """``Measured`` of one operator; a failed or impossible exact value is a reason, not an error."""
    t0 = time.perf_counter()
    values = inner()
    try:
        ref: np.ndarray | None = exact()
        reason = ""
    except (Unavailable, ComputationError) as exc:
        ref, reason = None, f"{type(exc).__name__}: {exc}"
    return Measured(operator, values, ref, reason, seconds=time.perf_counter() - t0)


def _volume_ratio(backend: SetBackend, out: Any, exact_volume: Callable[[], float | None]) -> float:
    """vol(out) / the exact result's volume, where the backend has both (else NaN)."""
    try:
        v_out, v_exact = backend.volume(out), exact_volume()
    except ComputationError:
        return float("nan")
    if v_out is None or v_exact is None or not v_exact > 0:
        return float("nan")
    return float(v_out) / float(v_exact)


def _ellipsoid_factor(backend: SetBackend, s: Any) -> np.ndarray | None:
    """G if the ellipsoid backend's sum will replace the parallelotope c + G B_n by its
    inscribed ellipsoid c + G B2 (the ellipsoid-in-box loss), else None."""
    if backend.name != "ellipsoid":
        return None
    arrays = backend.to_arrays(s)
    return arrays["G"] if set(arrays) == {"c", "G"} else None


def step_losses(backend: SetBackend, result: BackwardResult, k: int, directions: np.ndarray) -> list[Measured]:
    """The operators of step k of eq. (13)-(14), run again on the recorded choice of
    Algorithm 1, each measured against its exact counterpart on the same input."""
    problem, rec = result.problem, result.steps[k]
    S = result.sets[k + 1]
    A_inv, t, a_inv_b = problem.lin.preimage(k)
    Gu = a_inv_b * rec.ru
    x = problem.traj.x[k]
    box = Box(x - rec.rx, x + rec.rx)
    out: list[Measured] = []

    c = backend.center(S)
    phi = backend.difference(S)(rec.w_bar, final=rec.final)
    if phi is None:
        raise ContractError(f"{backend.name}: the recorded difference of step {k} is empty now (not deterministic)")
    m = _measure("difference", lambda: supports(backend, phi, directions, c),
                 lambda: exact_difference(backend, S, rec.w_bar, directions, c))
    m.linearization_share = _linearization_share(problem.lin.w, rec)
    out.append(m)

    c = A_inv @ c + t
    moved = backend.affine_map(phi, A_inv, t)
    out.append(_measure("affine_map", lambda: supports(backend, moved, directions, c),
                        lambda: supports(backend, phi, directions @ A_inv, backend.center(phi))))

    G = _ellipsoid_factor(backend, moved)
    base = (lambda: supports(backend, moved, directions, c)) if G is None else \
        (lambda: np.linalg.norm(directions @ G, axis=1))
    if G is not None:
        out.append(_measure("ellipsoid_in_box", base, lambda: np.abs(directions @ G).sum(axis=1)))
    summed = backend.minkowski_sum(moved, np.zeros(len(t)), Gu)
    out.append(_measure("minkowski_sum", lambda: supports(backend, summed, directions, c),
                        lambda: base() + np.abs(directions @ Gu).sum(axis=1)))

    rset = backend.intersect_box(summed, box, final=rec.final)
    if rset is None:
        raise ContractError(f"{backend.name}: the recorded intersection of step {k} is empty now")
    out.append(_measure("intersect_box", lambda: supports(backend, rset, directions, c),
                        lambda: exact_intersection(backend, summed, box, directions, c)))

    reduced = backend.reduce(rset)
    m = _measure("reduce", lambda: supports(backend, reduced, directions, c),
                 lambda: supports(backend, rset, directions, c))
    m.volume_ratio = _volume_ratio(backend, reduced, lambda: backend.volume(rset))
    out.append(m)
    return out


def _linearization_share(w: np.ndarray, rec: StepRecord) -> float:
    """Mean over the coordinates of e_i / w_bar_i, with w_bar = w + e (eq. (8), Lemma 5): the
    share of the subtracted box that is linearization error (the rest is the disturbance W)."""
    w_bar = np.asarray(rec.w_bar, float)
    e = np.maximum(w_bar - np.asarray(w, float), 0.0)
    ok = w_bar > 0
    return float(np.mean(e[ok] / w_bar[ok])) if ok.any() else float("nan")


# -- the chain -----------------------------------------------------------------------------------

@dataclass
class LossReport:
    """``table``: one row per step and operator (COLUMNS); ``summary``: one row per operator;
    ``seconds``: what the attribution cost; ``yardstick``: ``same_box_yardstick``'s table, if
    asked for."""

    table: pd.DataFrame
    summary: pd.DataFrame
    seconds: float
    yardstick: pd.DataFrame | None = None


def fresh_backend(backend: SetBackend) -> SetBackend:
    """A new instance with the same options: the attribution never touches the state of the
    run's backend (warm-start bases, counters)."""
    return type(backend)(**backend.params)


def chain_losses(result: BackwardResult, every: int = 1) -> LossReport:
    """The losses of the steps k = N-1..0 of a completed chain with k a multiple of ``every``
    (1: every step); a step whose re-run fails is a row per operator with the reason."""
    if every < 1:
        raise InputError(f"losses every {every} steps: needs a positive integer")
    t0 = time.perf_counter()
    backend = fresh_backend(result.backend)
    directions = loss_directions(result.problem.system.n)
    rows: list[dict[str, Any]] = []
    for k in [k for k in range(result.N - 1, -1, -1) if k % every == 0]:
        try:
            rows.extend(m.row(k) for m in step_losses(backend, result, k, directions))
        except ComputationError as exc:
            rows.extend({"k": k, "operator": op, "exact_available": False,
                         "reason": f"{type(exc).__name__}: {exc}"} for op in OPERATORS)
    table = pd.DataFrame(rows, columns=list(COLUMNS))
    table = table.sort_values(["k", "operator"], key=_recursion_order, kind="stable").reset_index(drop=True)
    return LossReport(table, summarize(table), time.perf_counter() - t0)


def _recursion_order(column: pd.Series) -> pd.Series:
    """Sort key: k as is, an operator by its place in the step (OPERATORS)."""
    return column.map(OPERATORS.index) if column.name == "operator" else column


def same_box_yardstick(result: BackwardResult, exact: SetBackend) -> pd.DataFrame:
    """The chain of eq. (14) by ``exact`` (a backend whose operators are all exact: the uncapped
    H-polytope) through the boxes the run's Algorithm 1 chose (T_x,k, T_u,k and w_bar of each
    ``StepRecord``), and per k the run's Lambda_k against it: the support ratios in the
    directions of ``loss_directions`` (min, median) and the exact inscribed radii's ratio.
    This is the chain's distance to the exact sets on the same boxes, which the per-operator
    losses of ``chain_losses`` attribute; the steps stop where the exact chain stops (an error
    of ``exact``, its reason in the last row)."""
    inexact = [op for op in EXACT_PATH if exact.tags.get(op) != Tag.EXACT]
    if inexact:
        raise InputError(f"{exact.name} is no yardstick: its {', '.join(inexact)} is not exact (a cap?)")
    problem, be = result.problem, result.backend
    directions = loss_directions(problem.system.n)
    S = exact.from_box(problem.tubes.state_box(result.N))
    rows: list[dict[str, Any]] = []
    for k in range(result.N - 1, -1, -1):
        rec = result.steps[k]
        try:
            rset, _ = one_step(exact, problem, k, as_step_difference(exact.difference(S)), rec.rx, rec.ru, rec.w_bar)
            if rset is None:
                raise ContractError(f"{exact.name}: the exact set through the run's boxes is empty at step {k}")
            S = exact.reduce(rset)
            x = problem.traj.x[k]
            ratio = supports(be, result.sets[k], directions, x) / supports(exact, S, directions, x)
            radius = be.exact_inscribed_radius(result.sets[k], x)
            radius_exact = exact.exact_inscribed_radius(S, x)
        except ComputationError as exc:
            rows.append({"k": k, "reason": f"{type(exc).__name__}: {exc}"})
            break
        rows.append({"k": k, "ratio_min": float(ratio.min()), "ratio_median": float(np.median(ratio)),
                     "radius_fraction": np.nan if radius is None or not radius_exact else radius / radius_exact,
                     "reason": ""})
    return pd.DataFrame(rows, columns=["k", "ratio_min", "ratio_median", "radius_fraction", "reason"])


def summarize(table: pd.DataFrame) -> pd.DataFrame:
    """Per operator over the chain: the cumulative factor (the product of the ratios of the
    measured steps, median and min over the directions) and its geometric mean per step, the worst step, the
    steps measured, the cumulative volume factor where every step has one, and for the
    difference the mean linearization share of w_bar."""
    out = []
    for op in [o for o in OPERATORS if o in set(table["operator"])]:
        t = table[table["operator"] == op]
        ok = t[t["exact_available"].astype(bool)]
        row: dict[str, Any] = {"operator": op, "steps": len(t), "steps_exact": len(ok)}
        for col in ("ratio_median", "ratio_min"):
            logs = np.log(ok[col].clip(lower=np.finfo(float).tiny).to_numpy(float))
            row[f"cumulative_{col.split('_')[1]}"] = float(np.exp(logs.sum())) if len(ok) else np.nan
            row[f"geomean_{col.split('_')[1]}"] = float(np.exp(logs.mean())) if len(ok) else np.nan
        row["worst_k"] = int(ok.loc[ok["ratio_min"].idxmin(), "k"]) if len(ok) else -1
        vol = t["volume_ratio"].to_numpy(float)
        row["cumulative_volume"] = float(np.prod(vol)) if len(vol) and np.isfinite(vol).all() else np.nan
        share = t["linearization_share"].to_numpy(float)
        row["linearization_share_mean"] = float(np.nanmean(share)) if np.isfinite(share).any() else np.nan
        reasons = t.loc[~t["exact_available"].astype(bool), "reason"].dropna().unique()
        row["reason"] = reasons[0] if len(reasons) else ""
        out.append(row)
    return pd.DataFrame(out)


def figure_losses(report: LossReport, path: str | Path, title: str) -> None:
    """One line per operator over k: 1 - the smallest support ratio (log scale; an exact
    operator sits at the bottom), and the linearization share of w_bar below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    t = report.table
    for op in [o for o in OPERATORS if o in set(t["operator"])]:
        s = t[(t["operator"] == op) & t["exact_available"].astype(bool)]
        if len(s):
            ax.semilogy(s["k"], np.clip(1.0 - s["ratio_min"].to_numpy(float), 1e-16, None), label=op, lw=1.2)
    ax.set_ylabel("1 - min support ratio")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    d = t[t["operator"] == "difference"]
    bx.plot(d["k"], d["linearization_share"], color="black", lw=1.0)
    bx.set_ylabel("lin. share of w_bar")
    bx.set_xlabel("k")
    bx.set_ylim(0, 1)
    bx.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_losses(report: LossReport, out: Path, title: str) -> dict[str, Path]:
    """losses.csv, losses_summary.csv, losses.png and, with a yardstick, losses_yardstick.csv
    in ``out``."""
    files = {"losses": out / "losses.csv", "losses_summary": out / "losses_summary.csv",
             "losses_figure": out / "losses.png"}
    if report.yardstick is not None:
        files["losses_yardstick"] = out / "losses_yardstick.csv"
        report.yardstick.to_csv(files["losses_yardstick"], index=False)
    report.table.to_csv(files["losses"], index=False)
    report.summary.to_csv(files["losses_summary"], index=False)
    figure_losses(report, files["losses_figure"], title)
    return files
