"""``optimized_gamma``: the generalized inverse Gamma of the Vinod difference chosen by LP
instead of the least-norm [G; A]^+ [I; 0] (docs/operators.md#cz-difference)."""

from __future__ import annotations

import numpy as np

from setreps.errors import SolverError
from setreps.lp.highs import solve_lp

from .pinv import min_norm_solve, residual_ok
from .value import ConstrainedZonotope

#: ``optimized_gamma``: the total-shrink LP may exceed the optimal largest row sum by this.
GAMMA_SLACK = 0.01


def optimized_gamma(cz: ConstrainedZonotope, gamma0: np.ndarray) -> np.ndarray:
    """A Gamma with G Gamma = I, A Gamma = 0 chosen by LP (docs/operators.md#cz-difference;
    [P] Remark 3: other generalized inverses trade computation for accuracy), instead of the
    least-norm Gamma0 = [G; A]^+ [I; 0]:

    1. min t s.t. [G; A] Gamma = [I; 0], sum_j |Gamma_ij| <= t (the largest certified inscribed box
       1/t, and the smallest worst-case shrink of a factor by any w_bar);
    2. with that row bound (times 1 + GAMMA_SLACK), min sum_i v_i sum_j |Gamma_ij| (the total shrink,
       v_i = the length of generator i, as in the weighted LP of docs/operators.md#cz-difference).

    Gamma = Gamma+ - Gamma- with Gamma+-, >= 0. The LP's point is then moved onto
    [G; A] Gamma = [I; 0] exactly (to rounding) by the least-norm correction, so the difference stays
    sound whatever the LP's tolerance. Falls back to Gamma0 if the result is not better, or if
    an LP fails its residual check (an ill-conditioned [G; A])."""
    n, p, nc = cz.dim, cz.num_generators, cz.num_constraints
    M = np.vstack([cz.G, cz.A])
    E = np.zeros((n + nc, n))
    E[np.arange(n), np.arange(n)] = 1.0
    nv = 2 * p * n + 1
    # Gamma+ in columns [0, pn), Gamma- in [pn, 2pn) (column-major blocks per state j), then t
    A_eq = np.zeros(((n + nc) * n, nv))
    for j in range(n):
        A_eq[j * (n + nc):(j + 1) * (n + nc), j * p:(j + 1) * p] = M
        A_eq[j * (n + nc):(j + 1) * (n + nc), p * n + j * p:p * n + (j + 1) * p] = -M
    b_eq = E.T.ravel()
    rowsum = np.zeros((p, nv))
    for j in range(n):
        rowsum[np.arange(p), j * p + np.arange(p)] = 1.0
        rowsum[np.arange(p), p * n + j * p + np.arange(p)] = 1.0
    rowsum[:, -1] = -1.0
    cost = np.zeros(nv)
    cost[-1] = 1.0
    try:
        first = solve_lp(cost, rowsum, np.zeros(p), A_eq, b_eq, lb=0.0, ub=np.inf, where="CZ Gamma LP (max row)")
    except SolverError:  # an ill-conditioned [G; A]: the closed form is the safe answer
        return gamma0
    if not first.optimal:
        return gamma0
    assert first.x is not None  # an optimal LP has a solution
    t_star = float(first.x[-1]) * (1.0 + GAMMA_SLACK)
    v = np.linalg.norm(cz.G, axis=0)
    v = v / v.max() if v.max() > 0 else np.ones(p)
    cost2 = np.r_[np.tile(v, 2 * n), 0.0]
    try:
        second = solve_lp(cost2, rowsum, np.zeros(p), A_eq, b_eq, lb=0.0,
                          ub=np.r_[np.full(nv - 1, np.inf), t_star], where="CZ Gamma LP (total shrink)")
    except SolverError:
        second = first
    x = second.x if second.optimal else first.x
    assert x is not None  # an optimal LP's solution: second's if optimal, else first's
    gamma = (x[:p * n] - x[p * n:2 * p * n]).reshape(n, p).T
    correction = min_norm_solve(M, E - M @ gamma)
    if correction is None:
        return gamma0
    gamma = gamma + correction
    if not residual_ok(M, gamma, E):
        return gamma0
    return gamma if np.abs(gamma).sum(axis=1).max() <= np.abs(gamma0).sum(axis=1).max() else gamma0
