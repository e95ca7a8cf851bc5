"""Constrained-zonotope backend: the CZ variant of Section V-A, made a first-class backend.

A constrained zonotope (Scott, Raimondo, Marseglia, Braatz, Automatica 2016) is

    <c, G, A, b> = {c + G xi : A xi = b, ||xi||_inf <= 1}.

Operators of the recursion (eq. (13)) and how they relate to the exact result:

- ``difference``: S minus [[-w_bar, w_bar]] by the closed form of Yang, Zhang, Jeannin, Ozay
  (IEEE TCAD 2022, ref. [24]) / Vinod et al.: Gamma0 = [G; A]^+ [I_n; 0] once per step, then
  <c, G D, A D, b> with D = diag(1 - |Gamma0| w_bar). Inner; the CZ analogue of Lemma 6.
- ``affine_map``, ``minkowski_sum``: exact (Scott et al. 2016, eqs. (11)-(12)).
- ``intersect_box``: the generalized intersection (Scott et al. 2016, eq. (13)) with the box,
  restricted to the coordinates whose faces the set reaches (the others are redundant). The box
  is first shrunk by the centre offset left by A_k^{-1} (Lemma 2; ~1e-16), so the box is centred
  exactly at c and b stays 0; hence the tag is "inner" (it is exact when the centres agree).
- ``candidate`` (the fused operator, all of eq. (13) for one candidate of Algorithm 1): the
  composition of the above, with the hull LPs of the intersection solved on persistent models
  that the step's ``VinodDifference`` holds and all its candidates share; tag "exact" (the
  composition's set).
- ``reduce``: exact redundancy removal, then the inner reductions of ``setreps_backends.cz_reduction``
  within the budgets ``max_generators`` / ``max_constraints``: by default "auto" (bounded by
  the dimension: ``auto_budgets``), or "none" for the paper's variant (no reduction: the
  complexity grows every step, without bound).
- ``size``: "hull_product" (the paper's heuristic of Section V-A: the product of interval-hull
  widths plus offsets, e.g. +3 on x3 for Dubins) or "inscribed" (the certified inscribed-box
  radius 1/||[G; A]^+ [I_n; 0]||_inf, the CZ analogue of footnote 5).

Every set of the recursion is kept centred at the nominal state with b = 0
(docs/operators.md#cz-representation): it is then symmetric about c, the interval hull needs
n LPs instead of 2n, and xi = 0 is always feasible (the Vinod difference cannot turn the set
empty through its constraints).

The package, one job per module:

- ``value``: the set value ``ConstrainedZonotope`` (exact operations, support / hull /
  membership LPs, the pseudo-inverse and the inscribed radius);
- ``models``: the HiGHS models (options, matrix cleaning) and the factor LP ``FactorLP``;
- ``gamma``: ``optimized_gamma``, the LP choice of Gamma;
- ``difference``: ``VinodDifference`` and the step's shared hull LPs (``_HullModels``);
- ``hull_lp``: those LPs on the compiled dual simplex (one compiled call per candidate,
  duality certificates), HiGHS for the LPs it does not answer;
- ``controller``: ``CZStepSolver``, the controller LP of eq. (15);
- ``options``: the backend's options and the "auto" reduction budgets;
- ``projection``: 2-D projection and sampling;
- ``backend``: ``ConstrainedZonotopeBackend``.
"""

from __future__ import annotations

from .backend import ConstrainedZonotopeBackend
from .controller import CZStepSolver
from .difference import VinodDifference
from .gamma import optimized_gamma
from .models import FactorLP, new_model, solve_model
from .options import GAMMAS, SIZES, auto_budgets
from .projection import project, sample
from .pinv import min_norm_solve
from .value import ConstrainedZonotope

__all__ = ["ConstrainedZonotope", "ConstrainedZonotopeBackend", "CZStepSolver", "FactorLP", "GAMMAS", "SIZES",
           "VinodDifference", "auto_budgets", "min_norm_solve", "new_model", "optimized_gamma", "project",
           "sample", "solve_model"]
