"""Boxes and the tube lemmas of Section IV-A (setreps.boxes): Lemma 2 (eq. (4)), Lemma 3
(eq. (5)), Corollary 1 (eq. (6)), checked in exact rational arithmetic on the float data (so that
an ulp outside is caught), by sampling, and against an LP for the distance M of Lemma 3."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from scipy.optimize import linprog

from setreps.boxes import (
    Box,
    corollary1_R,
    corollary1_R_radius,
    lemma2_H,
    lemma2_H_radius,
    lemma3_S,
)
from setreps.errors import BoxError, NonFiniteError, ShapeError

#: Random cases per lemma in the default run and in the slow run.
CASES = 300
CASES_SLOW = 3000


def F(v: float) -> Fraction:
    return Fraction(float(v))


def random_box(rng: np.random.Generator, dim: int, *, thin: bool = False) -> Box:
    lo = rng.uniform(-10, 10, dim) * 10.0 ** rng.integers(-3, 3)
    width = 10.0 ** rng.uniform(-12 if thin else -3, 1, dim)
    if rng.uniform() < 0.1:
        width[rng.integers(dim)] = 0.0  # a degenerate coordinate
    return Box(lo, lo + width)


def point_in(rng: np.random.Generator, box: Box) -> np.ndarray:
    """A point of the box: random, a vertex, on a face, or an ulp inside a face."""
    v = rng.uniform(box.lo, box.hi)
    mode = rng.integers(0, 5)
    j = int(rng.integers(box.dim))
    if mode == 1:
        v = box.vertices()[rng.integers(2**box.dim)]
    elif mode == 2:
        v[j] = box.hi[j]
    elif mode == 3:
        v[j] = max(np.nextafter(box.hi[j], -np.inf), box.lo[j])
    elif mode == 4:
        v[j] = min(np.nextafter(box.lo[j], np.inf), box.hi[j])
    return np.clip(v, box.lo, box.hi)


def point_outside(rng: np.random.Generator, box: Box) -> np.ndarray:
    """A point outside the box: far, an ulp outside a face, or outside a corner."""
    x = rng.uniform(box.lo - 2 * box.radius - 1, box.hi + 2 * box.radius + 1)
    j = int(rng.integers(box.dim))
    mode = rng.integers(0, 4)
    if mode == 1:
        x = point_in(rng, box)
        x[j] = np.nextafter(box.hi[j], np.inf)
    elif mode == 2:
        x = point_in(rng, box)
        x[j] = box.lo[j] - 10.0 ** rng.uniform(-14, 0) * max(1.0, abs(box.lo[j]))
    elif mode == 3:
        x = box.hi + 10.0 ** rng.uniform(-10, 0, box.dim)
    if box.contains(x):
        x[j] = box.hi[j] + 1.0
    return x


def box_inside_exactly(center: np.ndarray, radius: np.ndarray, box: Box) -> bool:
    """center + [[-radius, radius]] inside box, in exact arithmetic."""
    return all(F(c) - F(r) >= F(a) and F(c) + F(r) <= F(b)
               for c, r, a, b in zip(center, radius, box.lo, box.hi))


def boxes_meet_exactly(center: np.ndarray, radius: np.ndarray, box: Box) -> bool:
    return all(F(c) - F(r) <= F(b) and F(a) <= F(c) + F(r)
               for c, r, a, b in zip(center, radius, box.lo, box.hi))


# ---------------------------------------------------------------------------------------------
# Box
# ---------------------------------------------------------------------------------------------


def test_box_basics():
    b = Box([0.0, -1.0], [2.0, 1.0], name="Xo")
    assert b.dim == 2
    assert np.array_equal(b.center, [1.0, 0.0]) and np.array_equal(b.radius, [1.0, 1.0])
    assert b.contains([2.0, 1.0]) is True and b.contains([2.1, 0.0]) is False
    assert np.array_equal(b.contains(np.array([[0, 0], [3, 0], [1, 1]])), [True, False, True])
    assert b.contains([2.0 + 1e-10, 0.0], tol=1e-9)
    assert b.contains_in_interior([1.0, 0.0]) is True
    assert b.contains_in_interior([2.0, 0.0]) is False
    assert np.array_equal(b.contains_in_interior(np.array([[1, 0], [0, 0]])), [True, False])
    assert b.contains_box(Box([0.5, 0.0], [2.0, 1.0]))
    assert not b.contains_box(Box([0.5, 0.0], [2.5, 1.0]))
    assert b.contains_box(Box([0.5, 0.0], [2.0 + 1e-12, 1.0]), tol=1e-9)
    assert b.intersects(Box([2.0, 1.0], [3.0, 3.0]))  # touching closed boxes share a point
    assert not b.intersects(Box([2.0 + 1e-15, 0.0], [3.0, 3.0]))
    v = b.vertices()
    assert v.shape == (4, 2)
    rng = np.random.default_rng(1)
    for _ in range(200):  # the vertices are the corners exactly (no rounding through c +- r)
        lo = rng.uniform(-10, 10, 3)
        box = Box(lo, lo + rng.uniform(0, 3, 3))
        assert box.contains(box.vertices()).all()
        assert set(np.unique(box.vertices()[:, 0])) <= {box.lo[0], box.hi[0]}
    assert {tuple(p) for p in v} == {(0.0, -1.0), (0.0, 1.0), (2.0, -1.0), (2.0, 1.0)}
    pts = b.sample(np.random.default_rng(0), 100)
    assert pts.shape == (100, 2) and b.contains(pts).all()
    assert b.project([1]) == Box([-1.0], [1.0])
    assert Box.from_pairs(b.to_pairs()) == b
    assert Box.from_center_radius([1.0, 0.0], [1.0, 1.0]) == b
    assert b != Box([0.0, -1.0], [2.0, 1.5]) and b != "box"
    assert Box([1.0], [1.0]).is_singleton and not b.is_singleton
    with pytest.raises(TypeError):
        hash(b)
    assert "Box(lo=" in repr(b)
    assert not b.lo.flags.writeable


@pytest.mark.parametrize("lo,hi,error,match", [
    ([0.0, 2.0], [1.0, 1.0], BoxError, "inverted in coordinate 2: lower 2.0 > upper 1.0"),
    ([np.nan, 0.0], [1.0, 1.0], NonFiniteError, "Xo.lo: contains NaN"),
    ([0.0, 0.0], [1.0, np.nan], NonFiniteError, "Xo.hi: contains NaN"),
    ([0.0, -np.inf], [1.0, 1.0], NonFiniteError, "Xo.lo: contains an infinity"),
    ([0.0, 0.0], [1.0, 1.0, 1.0], ShapeError, r"lower bound has shape \(2,\), upper \(3,\)"),
    ([], [], ShapeError, "at least one dimension"),
    ([[0.0, 0.0]], [[1.0, 1.0]], ShapeError, r"expected shape \(\?\), got \(1, 2\)"),
    (0.0, 1.0, ShapeError, r"expected shape \(\?\), got \(\)"),
    (["a", "b"], [1.0, 1.0], ShapeError, "cannot be read as an array of numbers"),
])
def test_box_validation(lo, hi, error, match):
    with pytest.raises(error, match=match):
        Box(lo, hi, name="Xo")


def test_box_infinite_bounds_only_when_allowed():
    b = Box([0.0, -np.inf], [1.0, np.inf], allow_inf=True)
    assert b.contains([0.5, 1e300])
    with pytest.raises(BoxError, match="negative radius"):
        Box.from_center_radius([0.0], [-1.0])
    with pytest.raises(ShapeError):
        Box.from_center_radius([0.0, 0.0], [1.0])
    with pytest.raises(ShapeError):
        Box.from_pairs([[0.0, 1.0, 2.0]])
    with pytest.raises(BoxError):
        Box.from_pairs([[1.0, 0.0]])


# ---------------------------------------------------------------------------------------------
# Lemma 2
# ---------------------------------------------------------------------------------------------


def run_lemma2(rng: np.random.Generator, cases: int) -> None:
    for _ in range(cases):
        box = random_box(rng, int(rng.integers(1, 6)), thin=rng.uniform() < 0.3)
        v = point_in(rng, box)
        h = lemma2_H(v, box)
        r = lemma2_H_radius(v, box)
        assert np.array_equal(h.lo, v - r) and np.array_equal(h.hi, v + r)
        assert np.all(r >= 0)
        assert box_inside_exactly(v, r, box), (v, r, box)
        assert box.contains_box(h)
        # not absurdly small: r is min(v - a, b - v) rounded down (exactly it when representable)
        for ri, vi, a, b in zip(r, v, box.lo, box.hi):
            exact = min(F(vi) - F(a), F(b) - F(vi))
            assert F(ri) <= exact and F(np.nextafter(ri, np.inf)) > exact
        pts = np.vstack([h.vertices() if h.dim <= 4 else h.sample(rng, 16), h.sample(rng, 32)])
        assert box.contains(pts).all()


def test_lemma2_H_inside_box():
    run_lemma2(np.random.default_rng(21), CASES)


@pytest.mark.slow
def test_lemma2_H_inside_box_long():
    run_lemma2(np.random.default_rng(22), CASES_SLOW)


def test_lemma2_batched_equals_per_point():
    rng = np.random.default_rng(23)
    box = random_box(rng, 3)
    vs = np.array([point_in(rng, box) for _ in range(50)]).reshape(5, 10, 3)
    r = lemma2_H_radius(vs, box)
    assert r.shape == (5, 10, 3)
    for i in range(5):
        for j in range(10):
            assert np.array_equal(r[i, j], lemma2_H_radius(vs[i, j], box))
            h = lemma2_H(vs[i, j], box)
            assert np.array_equal(h.lo, vs[i, j] - r[i, j]) and np.array_equal(h.hi, vs[i, j] + r[i, j])


def test_lemma2_H_errors_and_edge_cases():
    box = Box([0.0, 0.0], [1.0, 2.0])
    with pytest.raises(BoxError, match="outside"):
        lemma2_H([1.5, 1.0], box)
    with pytest.raises(ShapeError):
        lemma2_H([0.5], box)
    with pytest.raises(NonFiniteError):
        lemma2_H([np.nan, 1.0], box)
    assert np.array_equal(lemma2_H([1.0, 1.0], box).radius, [0.0, 1.0])  # on a face
    single = Box([0.5, 1.0], [0.5, 1.0])
    assert lemma2_H([0.5, 1.0], single).is_singleton


# ---------------------------------------------------------------------------------------------
# Lemma 3
# ---------------------------------------------------------------------------------------------


def lp_distance(x: np.ndarray, box: Box) -> float:
    """min over y in the box of ||x - y||_inf, by an LP in (y, t)."""
    p = x.size
    c = np.zeros(p + 1)
    c[-1] = 1.0
    eye = np.eye(p)
    a_ub = np.block([[eye, -np.ones((p, 1))], [-eye, -np.ones((p, 1))]])
    b_ub = np.concatenate([x, -x])
    bounds = [(a, b) for a, b in zip(box.lo, box.hi)] + [(0, None)]
    res = linprog(c, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
    assert res.status == 0
    return float(res.fun)


def run_lemma3(rng: np.random.Generator, cases: int, alpha_choices=(0.0, 0.5, 0.99)) -> None:
    for case in range(cases):
        box = random_box(rng, int(rng.integers(1, 6)), thin=rng.uniform() < 0.3)
        x = point_outside(rng, box)
        alpha = float(rng.choice(alpha_choices)) if rng.uniform() < 0.7 else float(rng.uniform(0, 1))
        i, half = lemma3_S(x, box, alpha)
        i = int(i)
        # M is the true max-norm distance (exact, by brute force over the coordinates)
        d = [max(F(a) - F(xi), F(xi) - F(b), Fraction(0)) for xi, a, b in zip(x, box.lo, box.hi)]
        m_true = max(d)
        assert m_true > 0
        assert d[i] >= m_true * (1 - Fraction(1, 2**51)), "i~ is not a maximiser"
        assert F(half) <= alpha * d[i]
        assert F(half) >= Fraction(alpha) * d[i] * (1 - Fraction(1, 2**50)) - Fraction(2) ** -1074
        if case % 10 == 0 and m_true > Fraction(1, 10**3):  # HiGHS works to about 1e-7
            assert lp_distance(x, box) == pytest.approx(float(m_true), rel=1e-6, abs=1e-7)
        # the slab misses the box: exactly in coordinate i~ ...
        assert F(x[i]) + F(half) < F(box.lo[i]) or F(x[i]) - F(half) > F(box.hi[i])
        # ... and by sampling the slab restricted to a bounding region around both
        region_lo = np.minimum(box.lo, x) - 1.0
        region_hi = np.maximum(box.hi, x) + 1.0
        z = rng.uniform(region_lo, region_hi, (200, x.size))
        z[:, i] = x[i] + rng.uniform(-1, 1, 200) * half
        z[3:20] = np.clip(z[3:20], box.lo, box.hi)  # other coordinates inside the box's range
        z[3:20, i] = x[i] + rng.uniform(-1, 1, 17) * half
        z[:3, i] = [x[i] - half, x[i] + half, x[i]]
        # keep the float points that are in the slab exactly (x_i~ + t half rounds)
        in_slab = np.array([abs(F(zi) - F(x[i])) <= F(half) for zi in z[:, i]])
        assert in_slab[2]
        assert not box.contains(z[in_slab]).any()


def test_lemma3_S_misses_the_box():
    run_lemma3(np.random.default_rng(31), CASES)


@pytest.mark.slow
def test_lemma3_S_misses_the_box_long():
    run_lemma3(np.random.default_rng(32), CASES_SLOW)


def test_lemma3_inside_gives_zero_and_batches():
    rng = np.random.default_rng(33)
    box = random_box(rng, 4)
    inside = np.array([point_in(rng, box) for _ in range(20)])
    _, half = lemma3_S(inside, box, 0.9)
    assert np.all(half == 0.0)
    pts = np.array([point_outside(rng, box) if k % 3 else point_in(rng, box) for k in range(60)])
    pts = pts.reshape(3, 20, 4)
    idx, half = lemma3_S(pts, box, 0.99)
    assert idx.shape == (3, 20) and half.shape == (3, 20)
    for a in range(3):
        for b in range(20):
            i1, h1 = lemma3_S(pts[a, b], box, 0.99)
            assert int(i1) == idx[a, b] and float(h1) == half[a, b]


def test_lemma3_first_maximiser_and_example():
    box = Box([0.0, 0.0], [1.0, 1.0])
    i, half = lemma3_S(np.array([3.0, -2.0]), box, 0.5)  # distances (2, 2): first one
    assert int(i) == 0 and float(half) == pytest.approx(1.0, rel=1e-15)
    i, half = lemma3_S(np.array([0.5, 1.25]), box, 0.8)
    assert int(i) == 1 and float(half) == pytest.approx(0.2, rel=1e-15)


# ---------------------------------------------------------------------------------------------
# Corollary 1
# ---------------------------------------------------------------------------------------------


def random_scene(rng: np.random.Generator, dim: int):
    xo = Box(-5 * np.ones(dim), 5 * np.ones(dim)) if rng.uniform() < 0.5 else random_box(rng, dim)
    while (xo.radius <= 0).any():
        xo = random_box(rng, dim)
    unsafe = []
    for _ in range(int(rng.integers(1, 5))):
        c = rng.uniform(xo.lo, xo.hi)
        r = xo.radius * rng.uniform(0.01, 0.3, dim)
        unsafe.append(Box(c - r, c + r))
    return xo, unsafe


def safe_point(rng: np.random.Generator, xo: Box, unsafe: list[Box]) -> np.ndarray | None:
    for _ in range(100):
        if rng.uniform() < 0.3:
            # an ulp outside an unsafe box, or on a face of Xo
            u = unsafe[int(rng.integers(len(unsafe)))]
            y = point_outside(rng, u) if rng.uniform() < 0.5 else point_in(rng, xo)
            y = np.clip(y, xo.lo, xo.hi)
        else:
            y = rng.uniform(xo.lo, xo.hi)
        if not any(u.contains(y) for u in unsafe):
            return y
    return None


def run_corollary1(rng: np.random.Generator, cases: int) -> None:
    done = 0
    while done < cases:
        dim = int(rng.integers(1, 5))
        xo, unsafe = random_scene(rng, dim)
        y = safe_point(rng, xo, unsafe)
        if y is None:
            continue
        alpha = float(rng.choice([0.0, 0.5, 0.99, rng.uniform()]))
        R = corollary1_R(y, xo, unsafe, alpha)
        r = corollary1_R_radius(y, xo, unsafe, alpha)
        assert np.all(r >= 0)
        # the float corners of R are y -+ r rounded inward
        for a, b, yi, ri in zip(R.lo, R.hi, y, r):
            assert F(yi) - F(ri) <= F(a) < F(yi) - F(ri) + F(np.spacing(abs(a)))
            assert F(yi) + F(ri) - F(np.spacing(abs(b))) < F(b) <= F(yi) + F(ri)
        assert box_inside_exactly(y, r, xo), (y, r, xo)
        for u in unsafe:
            assert not boxes_meet_exactly(y, r, u), (y, r, u)
        pts = np.vstack([R.vertices(), R.sample(rng, 64)])
        assert xo.contains(pts).all()
        for u in unsafe:
            assert not u.contains(pts).any()
        done += 1


def test_corollary1_R_inside_safe_set():
    run_corollary1(np.random.default_rng(41), CASES)


@pytest.mark.slow
def test_corollary1_R_inside_safe_set_long():
    run_corollary1(np.random.default_rng(42), CASES_SLOW)


def test_corollary1_batched_equals_per_point():
    rng = np.random.default_rng(43)
    xo, unsafe = random_scene(rng, 3)
    ys = np.array([p for p in (safe_point(rng, xo, unsafe) for _ in range(40)) if p is not None])
    r = corollary1_R_radius(ys, xo, unsafe, 0.99)
    assert r.shape == ys.shape
    for y, ry in zip(ys, r):
        assert np.array_equal(ry, corollary1_R_radius(y, xo, unsafe, 0.99))
        R = corollary1_R(y, xo, unsafe, 0.99)
        assert np.all(R.lo >= y - ry) and np.all(R.hi <= y + ry)


def test_corollary1_errors():
    xo = Box([0.0, 0.0], [5.0, 5.0])
    unsafe = [Box([1.0, 1.0], [2.0, 2.0]), Box([3.0, 3.0], [4.0, 4.0])]
    with pytest.raises(BoxError, match="unsafe box 2"):
        corollary1_R([3.5, 3.5], xo, unsafe, 0.5)
    with pytest.raises(BoxError, match="unsafe box 1"):
        corollary1_R([2.0, 1.5], xo, unsafe, 0.5)  # on the boundary: Xu is closed
    with pytest.raises(BoxError, match="outside the operating domain"):
        corollary1_R([6.0, 0.5], xo, unsafe, 0.5)
    for alpha in (1.0, -0.1, 1.5):
        with pytest.raises(BoxError, match="alpha"):
            corollary1_R([0.5, 0.5], xo, unsafe, alpha)
    with pytest.raises(ShapeError):
        corollary1_R([0.5], xo, unsafe, 0.5)
    R = corollary1_R([0.5, 0.5], xo, [], 0.5)  # no unsafe boxes: H(y, Xo)
    assert R == lemma2_H(np.array([0.5, 0.5]), xo)


def test_corollary1_example():
    """y = (2.5, 1.5) between two unsafe boxes: x-distance 0.5 to box 1, 0.5 to box 2."""
    xo = Box([0.0, 0.0], [5.0, 3.0])
    unsafe = [Box([1.0, 0.0], [2.0, 3.0]), Box([3.0, 0.0], [4.0, 3.0])]
    R = corollary1_R([2.5, 1.5], xo, unsafe, 0.8)
    assert R.radius[0] == pytest.approx(0.4, rel=1e-15)
    assert R.radius[1] == pytest.approx(1.5, rel=1e-15)
