"""H-polytope backend: the exact yardstick of Section IV-C-1.

The backward reachable sets of eq. (9) "can be evaluated exactly using polytopes" ([P]
Section IV-C-1), at a cost that grows with every step. With the same candidate boxes, the
exact R_k of eq. (13) contains every other backend's inner R_k, so this backend measures how
much each representation gives away. Operators (docs/operators.md#hpolytope):

- ``difference``: P(H, h) minus [[-w_bar, w_bar]] = P(H, h - |H| w_bar), exact
  (Kolmanovsky and Gilbert 1998, Theorem 2.3); |H| is computed once per step.
- ``affine_map``: the preimage form {y : H M^{-1} (y - t) <= h}, exact.
- ``minkowski_sum`` with <center, G>: one segment [-g, g] at a time by Fourier-Motzkin
  elimination of its factor, exact: the shifted rows h_i + |H_i g| and, for every ridge of P
  whose two facets see g with opposite signs, the combined row (-b_j) H_i + b_i H_j with
  b = H g. Ridges come from the vertex-facet incidence of the vertex enumeration (``vertices``).
- ``intersect_box``: stacked rows, rows implied by the box dropped, exact.
- ``candidate`` (all of eq. (13) for one candidate of Algorithm 1): the composition of the
  above, except for a candidate whose outer size bound shows that Algorithm 1 rejects it: then
  the image of Phi within T_x (inner), without the Minkowski sum (``step.outer_size``).
- ``candidate_size`` (up to three dimensions): size~(R_k) of a candidate from the facet
  normals of the sum of the image A_k^{-1} Phi + t with the input zonotope (its rows, the
  Fourier-Motzkin rows of its row pairs, g_k x g_l with supports from a vertex basis the
  step keeps, qhull on Phi where that basis fails) (``step.exact_size``), so that
  Algorithm 1 builds only the candidate it chooses.
- ``reduce``: redundancy removal (exact) and an optional INNER complexity cap (the convex
  hull of a subset of the vertices, ``setreps_backends.hpolytope_ops.cap_polytope``).
- ``size`` (Algorithm 1): the exact inscribed max-norm ball about x~_k,
  min_i (h_i - H_i x~_k) / ||H_i||_1 (docs/operators.md#hpolytope).

Floating-point safety. pycddlib-standalone computes in floating point, so no conversion is
trusted unchecked: enumerated vertices must satisfy the rows (and are pulled inside along the
ray to the centre); every H-representation produced from points (a Minkowski sum, a capped
hull, a pruned set) is certified by enumerating its vertices and checking that each lies
within ``VERIFY_TOL`` of the points it must be the hull of, after which its rows are moved
inward by the measured excess. A failed check raises ``PolytopeComputationError``; a wrong
set is never returned. Enumeration works in coordinates centred at the set's centre and
scaled by its hull radius, where the set has unit size and the tolerances (``tolerances``) are relative.

The package, one job per module:

- ``value``: the set value ``HPolytope`` (translation, affine map, gauge, inscribed radius);
- ``vertices``: ``VRep`` and the vertex enumeration (qhull / pycddlib conversions);
- ``kernels``: the compiled loops (the enumeration's de-duplication and pull inside, the
  row-pair bound of ``exact_size``, the vertex cap's farthest-first order);
- ``hull``: H-representations from points and their certificate (``certify``);
- ``operators``: the Kolmanovsky-Gilbert offsets, the Minkowski sum, the box intersection;
- ``step``: what the candidates of one step of Algorithm 1 share (the difference, the best
  size so far), the outer size bound by which a rejected candidate skips its sum and the
  exact size without the sum;
- ``backend``: ``HPolytopeBackend``;
- ``tolerances``: the tolerances, in scaled coordinates.

The operations beyond eq. (13) (redundancy removal, the inner caps, the exact chain) are in
``setreps_backends.hpolytope_ops``.
"""

from __future__ import annotations

from .backend import HPolytopeBackend
from .hull import certify, from_points, hull_of_points, pull_factor
from .operators import add_segment, intersect_box, minkowski_sum, pontryagin_box
from .tolerances import VERIFY_TOL
from .value import HPolytope, chebyshev_center
from .vertices import (FACETS, FAST, ROBUST, IncrementalVertices, PolytopeComputationError, VRep,
                       enumerate_vertices, qhull_vertices, scaled_rows)

__all__ = ["FACETS", "FAST", "ROBUST", "VERIFY_TOL", "HPolytope", "HPolytopeBackend", "IncrementalVertices",
           "PolytopeComputationError", "VRep", "add_segment", "certify", "chebyshev_center", "enumerate_vertices",
           "from_points", "hull_of_points", "intersect_box", "minkowski_sum", "pontryagin_box", "pull_factor",
           "qhull_vertices", "scaled_rows"]
