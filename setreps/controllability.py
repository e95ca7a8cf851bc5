"""The limits of the method, stated before the recursion: controllability of the linearization.

Theorem 8 keeps a state in Lambda_k only by steering it: a direction of the state that the
inputs of the linearization (A_k, B_k) of eq. (7) cannot move (a constant yaw rate, a
decoupled integrator) or move only weakly (a trailer's heading) has no feedback to absorb the
disturbance and the linearization error, and the chain may empty there for the method's own
reasons. That is detected here from the time-varying controllability matrices over windows of
``window`` steps (default: a WINDOW_FRACTION-th of the horizon, at least n),

    C_k = [Phi_{k+w, k+1} B_k, Phi_{k+w, k+2} B_{k+1}, ..., B_{k+w-1}],
    Phi_{j, i} = A_{j-1} ... A_i,

in the coordinates scaled by the tubes (x / r_x,k+w, u / r_u): the ratio of the smallest to the
largest singular value measures how evenly the inputs reach every direction, and the left
singular vector of the smallest names the coordinates of the weakest direction.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .problem import TrackingProblem

#: sigma_min / sigma_max below this: the direction is not controllable (numerically zero).
UNCONTROLLABLE = 1e-10
#: ... below this: weakly controllable (the chain may thin there).
WEAK = 1e-4
#: Default window: a WINDOW_FRACTION-th of the horizon (at least n steps): a fine time step
#: needs many steps before an input reaches a state through a chain of integrators.
WINDOW_FRACTION = 10
#: Coordinates of the weakest direction named in the report (those with |v_i| >= this).
NAMED_SHARE = 0.3


def controllability_report(problem: TrackingProblem, window: int | None = None) -> dict[str, Any]:
    """The weakest controllability over all windows of the nominal (module docstring).

    Returns a JSON-able dict: ``verdict`` ("controllable", "weak" or "uncontrollable"),
    ``ratio`` (the smallest sigma_min / sigma_max over the windows), ``step`` (the first k of
    that window), ``window``, ``coordinates`` (the weakest direction's main coordinates),
    ``disturbed`` (whether W is non-zero in them) and ``text`` (one sentence).
    """
    lin, tubes = problem.lin, problem.tubes
    n, N = problem.system.n, problem.N
    w = max(1, min(int(window or max(n, N // WINDOW_FRACTION)), N))
    names = [s.name for s in problem.system.states]
    worst = (np.inf, 0, np.zeros(n))
    for k in range(0, N - w + 1, max(1, w // 2)):
        blocks = []
        Phi = np.eye(n)
        for j in range(k + w - 1, k - 1, -1):  # B_{k+w-1}, then A_{k+w-1} B_{k+w-2}, ...
            blocks.append(Phi @ (lin.B[j] * tubes.u_radius[j]))
            Phi = Phi @ lin.A[j]
        rx = np.maximum(tubes.x_radius[k + w], np.finfo(float).tiny)
        C = np.hstack(blocks) / rx[:, None]
        U, s, _ = np.linalg.svd(C, full_matrices=True)
        s_full = np.zeros(n)
        s_full[:min(n, s.size)] = s[:n]
        ratio = s_full[-1] / s_full[0] if s_full[0] > 0 else 0.0
        if ratio < worst[0]:
            worst = (ratio, k, U[:, n - 1])
    ratio, k, v = worst
    verdict = "uncontrollable" if ratio < UNCONTROLLABLE else "weak" if ratio < WEAK else "controllable"
    share = np.abs(v) / max(float(np.abs(v).max()), np.finfo(float).tiny)
    coords = [names[i] for i in np.argsort(-share) if share[i] >= NAMED_SHARE]
    disturbed = bool(np.any(problem.spec.w[[names.index(c) for c in coords]] > 0))
    text = {
        "controllable": f"the linearization is controllable over every {w}-step window "
                        f"(smallest sigma_min / sigma_max {ratio:.3g})",
        "weak": f"weakly controllable: over steps {k}..{k + w} the inputs reach the direction of "
                f"{', '.join(coords)} only at {ratio:.3g} of the strongest; the chain may thin there",
        "uncontrollable": f"not controllable: over steps {k}..{k + w} no input moves the direction of "
                          f"{', '.join(coords)}; " + (
                              "W is non-zero there, so the chain will empty for the method's own reasons"
                              if disturbed else "W is zero there, so only the linearization error must fit"),
    }[verdict]
    return {"verdict": verdict, "ratio": float(ratio), "step": int(k), "window": w, "coordinates": coords,
            "disturbed": disturbed, "text": text}
