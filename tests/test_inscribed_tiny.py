"""The exact inscribed box LP on zonotopes carrying generators far smaller than the others
(sets imported from other tools): tiny generators neither break the LP nor change the radius."""

from __future__ import annotations

import numpy as np
import pytest

from setreps_backends.zonotope import Zonotope, ZonotopeBackend
from setreps.backend import LinearEncoding
from setreps.geometry import NEGLIGIBLE_LIFTING, exact_inscribed_radius


def _with_tiny(seed: int, norm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A 3-D zonotope: 3 to 5 unit generators, then 1 to 5 generators of the given norm; and a
    point x (its centre for odd seeds, else a point near it)."""
    rng = np.random.default_rng(seed)
    c = rng.normal(size=3)
    big = rng.normal(size=(3, int(rng.integers(3, 6))))
    big /= np.linalg.norm(big, axis=0)
    tiny = rng.normal(size=(3, int(rng.integers(1, 6))))
    tiny *= norm / np.linalg.norm(tiny, axis=0)
    x = c if seed % 2 else c + 0.02 * rng.normal(size=3)
    return c, big, tiny, x


# (seed, norm): cases whose LP HiGHS solved to a point breaking a bound |lam_i| <= 1 by
# 1e-7 to 4e-7 (a SolverError), and generators of norm 1e-12
CASES = [(78, 3e-9), (99, 3e-9), (7, 1e-8), (96, 1e-8), (112, 1e-8), (180, 1e-8), (236, 1e-8),
         (0, 1e-12), (1, 1e-12), (2, 1e-12), (3, 1e-12)]


@pytest.mark.parametrize("seed, norm", CASES)
def test_tiny_generators_keep_the_radius(seed, norm):
    c, big, tiny, x = _with_tiny(seed, norm)
    backend = ZonotopeBackend()
    without = backend.exact_inscribed_radius(Zonotope(c, big), x)
    with_tiny = backend.exact_inscribed_radius(Zonotope(c, np.hstack([big, tiny])), x)
    assert without > 0.05
    # adding generators enlarges the set: its radius is at least the one without them, and by
    # the cancellation law at most that plus the box the tiny generators span
    slack = np.abs(tiny).sum(axis=1).max()
    assert without * (1 - 1e-9) - 1e-12 <= with_tiny <= without + slack + 1e-9 * without
    assert with_tiny == pytest.approx(without, rel=1e-6)


def test_generators_of_norm_1e12_are_dropped_soundly():
    """Generators of norm 1e-12 beside unit ones are fixed to 0: the radius is that of the
    zonotope without them, to rounding."""
    c, big, tiny, x = _with_tiny(4, 1e-12)
    assert np.abs(tiny).max() <= NEGLIGIBLE_LIFTING * np.abs(big).max(axis=1).min()
    backend = ZonotopeBackend()
    without = backend.exact_inscribed_radius(Zonotope(c, big), x)
    with_tiny = backend.exact_inscribed_radius(Zonotope(c, np.hstack([tiny, big, tiny])), x)
    assert with_tiny == pytest.approx(without, rel=1e-9)


def test_bound_rows_at_any_scale():
    """Rows on one lifting variable alone (|lam_i| <= 1, here also scaled by 2) read as its
    bounds: the radius of an axis-aligned box, about its centre and about another point."""
    G = np.diag([1.0, 2.0, 0.5])
    c = np.array([1.0, -1.0, 0.0])
    enc = Zonotope(c, G).encoding()
    assert exact_inscribed_radius(enc, c) == pytest.approx(0.5, rel=1e-12)
    scaled = LinearEncoding(Ex=enc.Ex, El=enc.El, e=enc.e, Px=enc.Px, Pl=2 * enc.Pl, p0=2 * enc.p0,
                            p1=2 * enc.p1)
    assert exact_inscribed_radius(scaled, c + 0.1, symmetric=False) == pytest.approx(0.4, rel=1e-9)


def test_contradictory_bounds_are_an_empty_set():
    """lam <= -1 and lam >= 1 on one variable: the set is empty and its radius 0."""
    enc = LinearEncoding(Ex=np.eye(1), El=-np.ones((1, 1)), e=np.zeros(1), Px=np.zeros((2, 1)),
                         Pl=np.array([[1.0], [-1.0]]), p0=np.zeros(2), p1=np.array([-1.0, -1.0]))
    assert exact_inscribed_radius(enc, np.zeros(1), symmetric=False) == 0.0
