"""The facet form of a zonotope: the exact inscribed box against the inscribed-box LP and
against sampled box vertices."""

from __future__ import annotations

import numpy as np
import pytest

from setreps_backends.zonotope import Zonotope, ZonotopeBackend
from setreps_backends.zonotope_facets import MAX_FACET_SUBSETS, facet_normals, inscribed_radius_by_facets
from setreps.boxes import Box
from setreps.geometry import exact_inscribed_radius, gauge


def _case(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 5))
    p = int(rng.integers(n, 3 * n + 4))
    G = rng.normal(size=(n, p)) * rng.uniform(0.05, 2.0, size=p)
    c = rng.normal(size=n)
    x = c + (0.0 if seed % 3 == 0 else 0.3) * rng.normal(size=n)
    return c, G, x


@pytest.mark.parametrize("seed", range(60))
def test_facet_radius_is_the_lp_radius(seed):
    c, G, x = _case(seed)
    rho = inscribed_radius_by_facets(c, G, x)
    lp = exact_inscribed_radius(Zonotope(c, G).encoding(), x, symmetric=bool(np.array_equal(x, c)))
    assert rho is not None
    assert rho == pytest.approx(lp, rel=1e-7, abs=1e-9)


@pytest.mark.parametrize("seed", range(20))
def test_the_box_fits_and_a_larger_one_does_not(seed):
    """The defining property: every vertex of x + rho B_n lies in Z (gauge <= 1), and some
    vertex of x + 1.001 rho B_n does not."""
    c, G, x = _case(seed)
    rho = inscribed_radius_by_facets(c, G, x)
    assert rho is not None
    if rho == 0.0:
        return
    enc = Zonotope(c, G).encoding()
    vertices = Box(x - rho, x + rho).vertices()
    assert max(gauge(enc, v) for v in vertices) <= 1.0 + 1e-9
    bigger = Box(x - 1.001 * rho, x + 1.001 * rho).vertices()
    assert max(gauge(enc, v) for v in bigger) > 1.0


def test_flat_and_outside():
    c = np.zeros(3)
    flat = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    assert inscribed_radius_by_facets(c, flat, c) == 0.0
    assert inscribed_radius_by_facets(c, np.eye(3), np.array([2.0, 0.0, 0.0])) == 0.0
    assert inscribed_radius_by_facets(c, np.eye(3)[:, :2], c) == 0.0  # fewer generators than n
    assert inscribed_radius_by_facets(np.zeros(1), np.array([[0.5, -0.25]]), np.array([0.1])) == \
        pytest.approx(0.65)


def test_too_many_subsets_fall_back_to_the_lp():
    rng = np.random.default_rng(1)
    n, p = 4, 80  # C(80, 3) = 82160 subsets
    assert facet_normals(rng.normal(size=(n, p))) is None and 82160 > MAX_FACET_SUBSETS
    G = rng.normal(size=(n, p))
    z = Zonotope(np.zeros(n), G)
    lp = exact_inscribed_radius(z.encoding(), z.c)
    assert ZonotopeBackend().exact_inscribed_radius(z, z.c) == pytest.approx(lp, rel=1e-9)


def test_the_backend_uses_the_facet_form():
    c, G, x = _case(4)
    z = Zonotope(c, G)
    assert ZonotopeBackend().exact_inscribed_radius(z, x) == inscribed_radius_by_facets(c, G, x)
