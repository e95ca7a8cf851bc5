"""Why a chain emptied, per coordinate: what a user needs when Theorem 8 stops at step k.

Algorithm 1 fails at step k when every candidate's Phi = Lambda_{k+1} minus W(T_x, T_u) is
empty (or so small that its size is 0). The difference is empty as soon as the subtracted box
is wide against Lambda_{k+1} in some direction, so the report compares, per coordinate i of
x_{k+1}:

- the interval-hull radius h_i of Lambda_{k+1} about x~_{k+1} against the tube radius r_i of
  T_x,k+1 (``thinning`` = h_i / r_i: how much of its tube the set has kept), and
- w_bar_i = w_i + e_i (eq. 8) against h_i, split into the disturbance W (w_i) and the
  linearization error of Lemma 5 (e_i), for the unscaled candidate (the tubes) and for the
  most scaled candidate Algorithm 1 tried.

The coordinate whose w_bar_i / h_i is largest for the most scaled candidate (the best
Algorithm 1 could do) is the one that emptied the set, and whichever of w_i and e_i is larger
there is the term that outgrew it. If instead Lambda_{k+1} contains the box x~_{k+1} +
[[-rho, rho]] (its certified inscribed radius) with rho >= w_bar, the exact difference contains
x~_{k+1} and is not empty: then the set was lost by the backend's inner operators (the
method's approximation), not by the system, and the report says so (``backend_lost_it``).

Two signs of lost precision are added where they hold: a hull radius above the tube's (every
Lambda_{k+1} lies in T_x,k+1, so only rounding gives that; ``wider_than_tube``), and the
backend's own ``conditioning_note`` (a constrained zonotope whose generators its constraints
cancel to a set many orders of magnitude smaller; ``conditioning``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .backend import SetBackend
from .problem import TrackingProblem

#: A hull radius above (1 + HULL_OVER_TUBE) times the tube radius (the margin covers the LP
#: bounds' slack) cannot come from a set inside its tube.
HULL_OVER_TUBE = 1e-3


def explain_empty_step(problem: TrackingProblem, backend: SetBackend, lambda_next: Any, k: int,
                       w_bar: np.ndarray) -> dict[str, Any]:
    """The per-coordinate report of the module docstring for a step k at which Algorithm 1
    found no candidate; ``w_bar`` (K, n) holds the tried candidates' radii (row 0: the tubes).

    Returns a JSON-able dict: ``coordinates`` (one entry per state), ``limiting`` (the name of
    the coordinate with the largest w_bar / h for the most scaled candidate), ``term`` ("linearization error" or
    "disturbance W"), ``thinnest`` (the names of the three coordinates of smallest h / r) and
    ``text`` (one sentence for the error message).
    """
    names = [s.name for s in problem.system.states]
    x = problem.traj.x[k + 1]
    hull = backend.interval_hull(lambda_next)
    h = np.maximum(hull.hi - x, x - hull.lo)
    r = problem.tubes.x_radius[k + 1]
    w = np.asarray(problem.lin.w, float)
    first, last = np.asarray(w_bar[0], float), np.asarray(w_bar[-1], float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio_first = np.where(h > 0, first / h, np.inf)
        ratio_last = np.where(h > 0, last / h, np.inf)
        thinning = np.where(r > 0, h / r, 0.0)
    coords = [{
        "coordinate": names[i],
        "hull_radius_next": float(h[i]), "tube_radius_next": float(r[i]), "thinning": float(thinning[i]),
        "w": float(w[i]), "e_unscaled": float(first[i] - w[i]), "e_most_scaled": float(last[i] - w[i]),
        "w_bar_over_hull_unscaled": float(ratio_first[i]), "w_bar_over_hull_most_scaled": float(ratio_last[i]),
    } for i in range(len(names))]
    # the best Algorithm 1 could do is its most scaled candidate: what is left there is the cause
    i = int(np.argmax(ratio_last))
    e_i = last[i] - w[i]
    term = "linearization error" if e_i >= w[i] else "disturbance W"
    thinnest = [names[j] for j in np.argsort(thinning)[:3]]
    rho = float(backend.inscribed_radius(lambda_next, x))
    operator = bool(rho >= float(last.max()))
    text = (f"Lambda_{k + 1} kept {thinning[i]:.3g} of its tube in {names[i]} (hull radius {h[i]:.3g}); "
            f"the most scaled candidate tried still subtracts w_bar = {last[i]:.3g} there "
            f"({ratio_last[i]:.3g} of the hull radius; w = {w[i]:.3g}, e = {e_i:.3g}; with the "
            f"tubes e = {first[i] - w[i]:.3g}): ")
    # a set inside its tube has h <= r: a hull wider than the tube is lost precision, not geometry
    wide = [names[j] for j in np.flatnonzero(thinning > 1.0 + HULL_OVER_TUBE)]
    note = backend.conditioning_note(lambda_next, np.maximum((hull.hi - hull.lo) / 2, 0.0))
    if operator:
        text += (f"but Lambda_{k + 1} contains the box x~_{k + 1} + [[-{rho:.3g}, {rho:.3g}]], wider than "
                 f"w_bar, so the exact difference is not empty: the backend's inner operators (its "
                 f"Minkowski difference, or the size of the intersection) lost the set")
    else:
        text += (f"the {term} outgrew the set (inscribed radius of Lambda_{k + 1}: {rho:.3g}); thinnest "
                 f"coordinates: {', '.join(thinnest)}")
    if wide:
        text += (f"; Lambda_{k + 1}'s interval hull is wider than its tube T_x,{k + 1} in {', '.join(wide)}, "
                 f"which no exact computation gives: its representation has lost precision")
    if note:
        text += f"; {note}"
    return {"step": k, "coordinates": coords, "limiting": names[i], "term": term, "thinnest": thinnest,
            "inscribed_radius_next": rho, "backend_lost_it": operator, "wider_than_tube": wide,
            "conditioning": note, "text": text}
