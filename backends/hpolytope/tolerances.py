"""The tolerances of the H-polytope backend, in the scaled coordinates of the vertex
enumeration (centred at the set's centre, scaled by its hull radius: the set has unit size)."""

from __future__ import annotations

import numpy as np

#: Rows of H with a Euclidean norm below this (relative to the largest row) are 0 <= h_i.
ZERO_ROW = 1e-12
#: A row whose norm is within this of 1 is left as it is (serialization round trips exactly).
UNIT_ROW = 8 * np.finfo(float).eps
#: A vertex from cdd may violate a row by at most this (scaled units) before the vertex
#: enumeration is declared broken (cdd's own zero tolerance is 1e-7); smaller violations
#: are removed by pulling the vertex inward.
VERTEX_TOL = 1e-6
#: A vertex lies on a row (incidence, used for ridges and facets) when its scaled slack is
#: at most this. Loose on purpose: a spurious ridge only adds a valid (redundant)
#: Fourier-Motzkin row and a spurious facet keeps a redundant row; a missed one would be
#: caught by the certificate.
INCIDENCE_TOL = 1e-6
#: Certificate: each vertex of a computed hull lies within this scaled distance of the hull
#: of the points it must be the hull of (otherwise cdd missed a facet and nothing is
#: returned). cdd's floating point merges vertices closer than about 1e-7, so this is looser.
VERIFY_TOL = 1e-5
#: A vertex this close (scaled) to one of the points is bounded by that distance; farther
#: ones get an LP (a vertex of an ill-conditioned corner is accurate to about this).
MATCH_TOL = 1e-8
#: Up to this dimension the certificate measures far vertices by their gauge in qhull's hull
#: of the points; beyond it (where that hull is costly) by LPs.
GAUGE_DIM = 4
#: The certificate LP for a vertex uses this many of its nearest points (first).
HULL_NEIGHBOURS = 64
#: A set whose scaled inscribed distance about its centre is below this fraction of its
#: largest is flat: treated as empty (inner) since floating-point cdd cannot resolve it.
THIN_REL = 1e-9
#: Rows (unit normal and offset, scaled) closer than this are merged: the triangles qhull
#: reports for one facet, near-duplicates from a Minkowski sum. Nearly coincident rows make
#: vertices ill-conditioned and every later step slow.
ROW_MERGE = 1e-7
#: Facet equations closer than this are the same plane (the triangles of one qhull facet).
DUPLICATE_ROW = 1e-12
#: Vertices are re-solved from the rows within this scaled slack (cdd and qhull vertices are
#: accurate to about 1e-12 in well-conditioned cases, cdd's much worse in degenerate ones).
REFINE_TOL = 1e-7
#: A vertex whose slacks on its rows are all below this is accurate already (not re-solved).
REFINED = 1e-12
#: Vertices closer than this (scaled max norm) are one (duplicates, cdd and qhull agreeing).
VERTEX_MERGE = 1e-10
#: Generators shorter than this (scaled) are skipped in the Minkowski sum (a subset, inner).
TINY_GENERATOR = 1e-12
#: Co-centredness of a box and a set, relative to the size of their coordinates.
COCENTRED_TOL = 1e-9
#: A set's centre and a box's centre this close (relative to the box radius) but not
#: co-centred are apart by rounding (x~_k drifts under A_k^{-1}): the box centre is kept.
CENTRE_DRIFT = 1e-6
#: ``volume`` runs qhull on the vertices only up to this dimension and vertex count.
MAX_VOLUME_DIM = 6
MAX_VOLUME_VERTICES = 20_000
