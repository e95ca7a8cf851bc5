"""Zonotope backend: soundness of Lemma 6, eq. (12) and every inner reduction against an exact
H-representation oracle (n = 2, 3), and the exact operations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from setreps_backends.zonotope import REDUCTIONS, Zonotope, ZonotopeBackend, inv_pinv_norm, pseudo_inverse
from setreps.boxes import Box
from setreps.errors import ContractError, ShapeError, StudyFileError
from tests.oracles import box_vertices, inside_hrep, zonotope_hrep, zonotope_support

CASES = 300


def random_zonotope(rng: np.random.Generator, n: int, p: int, kind: str = "random") -> Zonotope:
    c = rng.normal(size=n)
    G = rng.normal(size=(n, p))
    if kind == "thin":  # one direction much shorter than the others
        G[0] *= 1e-3
    elif kind == "parallel":  # near-parallel generators
        G[:, 1:] = G[:, :1] + 1e-4 * rng.normal(size=(n, p - 1))
        G[:, -n:] += rng.normal(size=(n, n))  # keep it full-dimensional
    elif kind == "tiny":
        G *= 1e-6
    return Zonotope(c, G)


KINDS = ["random", "thin", "parallel", "tiny"]


def cases(seed: int, count: int = CASES):
    rng = np.random.default_rng(seed)
    for i in range(count):
        n = 2 + i % 2
        yield rng, random_zonotope(rng, n, int(rng.integers(n, 4 * n + 1)), KINDS[i % len(KINDS)])


def test_lemma6_is_inner_and_matches_eq10():
    be = ZonotopeBackend()
    checked = 0
    for rng, z in cases(1):
        n = z.dim
        gp = pseudo_inverse(z.G)
        # a subtrahend box that Lemma 6 can take: ||w||_inf below 1/||G^+||_inf, some near it
        w = rng.uniform(0.0, 1.0, size=n) * inv_pinv_norm(z.G) * rng.choice([0.3, 0.9, 0.999])
        out = be.difference(z)(w)
        if np.abs(gp).dot(w).max() >= 1:
            assert out is None
            continue
        assert out is not None
        np.testing.assert_allclose(out.c, z.c)
        np.testing.assert_allclose(out.G, z.G * (1 - np.abs(gp) @ w), rtol=1e-12, atol=0)
        H, h = zonotope_hrep(z.c, z.G)
        # exact containment out + W in Z: supports add up
        assert np.all(zonotope_support(out.c, out.G, H) + np.abs(H) @ w <= h + 1e-9 * (1 + np.abs(h)))
        # and the defining property on samples: z + v in Z for every vertex v of W
        pts = be.sample(out, rng, 20)
        for v in box_vertices(w):
            assert inside_hrep(H, h, pts + v).all()
        checked += 1
    assert checked > CASES // 2


def test_lemma6_refuses_too_large_subtrahend():
    z = Zonotope(np.zeros(2), np.eye(2))
    assert ZonotopeBackend().difference(z)(np.array([1.0, 0.1])) is None
    assert ZonotopeBackend().difference(z)(np.array([0.5, 0.5])) is not None


def test_intersection_eq12_is_inner_and_keeps_alpha_min():
    for eps in (0.2, 1.0):
        be = ZonotopeBackend(epsilon=eps)
        for rng, z in cases(2, CASES // 2):
            r = np.abs(z.G).sum(axis=1) * rng.uniform(0.2, 1.5, size=z.dim)
            box = Box(z.c - r, z.c + r)
            out = be.intersect_box(z, box)
            assert out is not None
            H, h = zonotope_hrep(z.c, z.G)
            assert np.all(zonotope_support(out.c, out.G, H) <= h + 1e-9 * (1 + np.abs(h)))
            assert np.all(np.abs(out.G).sum(axis=1) <= r * (1 + 1e-9))  # inside the box
            pts = be.sample(out, rng, 30)
            assert inside_hrep(H, h, pts).all() and box.contains(pts, tol=1e-9).all()
            # footnote 3: eta >= alpha_min keeps the result full-dimensional
            assert np.linalg.matrix_rank(out.G) == z.dim


def test_intersection_is_exact_when_the_zonotope_fits(rng):
    z = Zonotope(np.array([1.0, 2.0]), np.array([[1.0, 0.5], [0.0, 0.5]]))
    out = ZonotopeBackend().intersect_box(z, Box([-1, 0], [3, 4]))
    # the same set (the LP of eq. (12) may split g1 into eta and xi)
    for d in rng.normal(size=(50, 2)):
        assert abs(out.support(d) - z.support(d)) <= 1e-9


def test_intersection_needs_cocentred_sets():
    z = Zonotope(np.zeros(2), np.eye(2))
    with pytest.raises(ContractError, match="co-centred"):
        ZonotopeBackend().intersect_box(z, Box([0, 0], [2, 2]))


def test_intersection_drops_zero_generators_and_reports_empty_cases():
    be = ZonotopeBackend()
    z = Zonotope(np.zeros(2), np.array([[1.0, 0.0, 0.5], [0.0, 0.0, 1.0]]))
    out = be.intersect_box(z, Box([-1, -1], [1, 1]))
    assert out is not None and np.abs(out.G).sum(axis=0).min() > 0  # the zero column is gone
    assert be.intersect_box(z, Box([-1, 0], [1, 0])) is None  # a flat box
    assert be.intersect_box(Zonotope(np.zeros(2), np.array([[1.0, 2.0], [1.0, 2.0]])),
                            Box([-1, -1], [1, 1])) is None  # rank-deficient generators


@pytest.mark.parametrize("method", sorted(REDUCTIONS))
def test_reductions_are_inner(method):
    be = ZonotopeBackend(order=2, reduction=method)
    for rng, z in cases(3, CASES // 3):
        big = Zonotope(z.c, np.hstack([z.G, 0.3 * rng.normal(size=(z.dim, 12))]))
        out = be.reduce(big)
        assert out.num_generators <= 2 * z.dim
        H, h = zonotope_hrep(big.c, big.G)
        assert np.all(zonotope_support(out.c, out.G, H) <= h + 1e-9 * (1 + np.abs(h)))
        assert inside_hrep(H, h, be.sample(out, rng, 20)).all()


def test_reduction_keeps_small_zonotopes_and_cora_sum_layout():
    be = ZonotopeBackend(order=1, reduction="sum")
    z = Zonotope(np.zeros(2), np.array([[3.0, 0, 1, 0.1], [0, 2.0, 1, -0.1]]))
    out = be.reduce(z)
    # floor(o n) - 1 = 1 longest kept, the remaining three summed
    np.testing.assert_allclose(out.G, [[3.0, 1.1], [0.0, 2.9]])
    assert be.reduce(Zonotope(np.zeros(2), np.eye(2))).num_generators == 2


def test_tighter_reductions_beat_cora_sum_on_random_sets():
    rng = np.random.default_rng(4)
    sizes = {m: [] for m in REDUCTIONS}
    for _ in range(50):
        z = Zonotope(np.zeros(3), rng.normal(size=(3, 40)))
        for m in REDUCTIONS:
            sizes[m].append(inv_pinv_norm(ZonotopeBackend(order=3, reduction=m).reduce(z).G))
    assert np.mean(sizes["merge"]) > np.mean(sizes["sum"])
    assert np.mean(sizes["signed_sum"]) >= np.mean(sizes["sum"])


def test_size_is_an_inscribed_box_footnote5():
    be = ZonotopeBackend()
    for _, z in cases(5, 60):
        rho = be.size(z)
        H, h = zonotope_hrep(z.c, z.G)
        assert inside_hrep(H, h, z.c + rho * box_vertices(np.ones(z.dim))).all()
        # the exact largest centred box is at least as large
        from setreps.geometry import exact_inscribed_radius

        assert exact_inscribed_radius(z.encoding(), z.c) >= rho * (1 - 1e-9)


def test_geometry_membership_hull_projection_volume_roundtrip(rng):
    be = ZonotopeBackend()
    z = random_zonotope(rng, 3, 7)
    H, h = zonotope_hrep(z.c, z.G)
    pts = z.c + rng.uniform(-1.5, 1.5, size=(200, 3)) * np.abs(z.G).sum(axis=1)
    truth = inside_hrep(H, h, pts, tol=0)
    got = np.array([be.contains(z, p, tol=0) for p in pts])
    assert (truth == got).mean() > 0.99  # boundary points may differ by rounding
    hull = be.interval_hull(z)
    verts = z.c + np.array(list(np.ndindex(*(2,) * 7))) @ (2 * z.G.T) - z.G.sum(axis=1)
    np.testing.assert_allclose(hull.lo, verts.min(axis=0))
    np.testing.assert_allclose(hull.hi, verts.max(axis=0))
    np.testing.assert_allclose(be.volume(z), ConvexHull(verts).volume, rtol=1e-9)
    poly = be.project(z, (0, 2))
    np.testing.assert_allclose(ConvexHull(poly).volume, ConvexHull(verts[:, [0, 2]]).volume, rtol=1e-9)
    back = be.from_arrays(be.to_arrays(z))
    np.testing.assert_array_equal(back.G, z.G)
    np.testing.assert_array_equal(back.c, z.c)


def test_bad_input_and_options():
    with pytest.raises(ShapeError):
        Zonotope(np.zeros(3), np.zeros((2, 4)))
    with pytest.raises(StudyFileError, match="reduction"):
        ZonotopeBackend(reduction="girard")
    with pytest.raises(StudyFileError, match="epsilon"):
        ZonotopeBackend(epsilon=0)
    with pytest.raises(StudyFileError, match="unknown option"):
        ZonotopeBackend(volume=True)


@pytest.mark.slow
@pytest.mark.parametrize("method", sorted(REDUCTIONS))
def test_long_soundness_run(method):
    """>= 1000 random cases per inner operator."""
    be = ZonotopeBackend(order=2, reduction=method)
    for rng, z in cases(11, 1000):
        H, h = zonotope_hrep(z.c, z.G)
        w = rng.uniform(0, 1, z.dim) * inv_pinv_norm(z.G) * 0.95
        d = be.difference(z)(w)
        assert np.all(zonotope_support(d.c, d.G, H) + np.abs(H) @ w <= h + 1e-9 * (1 + np.abs(h)))
        r = np.abs(z.G).sum(axis=1) * rng.uniform(0.2, 1.5, size=z.dim)
        i = be.intersect_box(z, Box(z.c - r, z.c + r))
        assert np.all(zonotope_support(i.c, i.G, H) <= h + 1e-9 * (1 + np.abs(h)))
        big = Zonotope(z.c, np.hstack([z.G, 0.3 * rng.normal(size=(z.dim, 12))]))
        Hb, hb = zonotope_hrep(big.c, big.G)
        red = be.reduce(big)
        assert np.all(zonotope_support(red.c, red.G, Hb) <= hb + 1e-9 * (1 + np.abs(hb)))


def test_lp_optimized_difference_remark3_is_inner_and_tighter():
    be = ZonotopeBackend(difference="lp")
    assert be.refines_final
    gains = []
    for rng, z in cases(7, 80):
        w = rng.uniform(0.0, 1.0, size=z.dim) * inv_pinv_norm(z.G) * 0.5
        lemma6, lp = be.difference(z)(w), be.difference(z)(w, final=True)
        H, h = zonotope_hrep(z.c, z.G)
        assert np.all(zonotope_support(lp.c, lp.G, H) + np.abs(H) @ w <= h + 1e-9 * (1 + np.abs(h)))
        for v in box_vertices(w):
            assert inside_hrep(H, h, be.sample(lp, rng, 10) + v).all()
        norms = np.linalg.norm(z.G, axis=0)
        gains.append(norms @ np.linalg.norm(lp.G, axis=0) / (norms @ np.linalg.norm(lemma6.G, axis=0)))
    assert min(gains) >= 1 - 1e-9 and np.mean(gains) > 1.001


def test_pseudo_inverse_by_qr():
    """G^+ from the QR of G^T: the Moore-Penrose inverse for full row rank (also thin and
    ill-conditioned G), None for p < n and for rank-deficient G."""
    rng = np.random.default_rng(11)
    for n, p, cond in [(2, 2, 1.0), (3, 40, 10.0), (6, 130, 1e6), (3, 5, 1e8)]:
        U = np.linalg.qr(rng.normal(size=(n, n)))[0]
        V = np.linalg.qr(rng.normal(size=(p, n)))[0]
        G = U @ np.diag(np.logspace(0, -np.log10(cond), n)) @ V.T
        gp = pseudo_inverse(G)
        assert gp is not None and gp.shape == (p, n)
        np.testing.assert_allclose(G @ gp, np.eye(n), atol=1e-14 * cond * p)
        np.testing.assert_allclose(gp, np.linalg.pinv(G), rtol=0, atol=1e-12 * cond * np.abs(gp).max())
    assert pseudo_inverse(rng.normal(size=(3, 2))) is None
    G = rng.normal(size=(3, 10))
    G[2] = G[0] + G[1]  # rank 2
    assert pseudo_inverse(G) is None
    assert pseudo_inverse(np.zeros((2, 4))) is None
    assert inv_pinv_norm(np.zeros((2, 4))) == 0.0
    # the compiled kernel takes any layout, read-only or not (validated sets are read-only)
    G = rng.normal(size=(12, 4))
    want = np.linalg.pinv(G.T)
    for view in (G.T, np.ascontiguousarray(G.T), G.T[:, ::1], Zonotope(np.zeros(4), G.T).G):
        np.testing.assert_allclose(pseudo_inverse(view), want, atol=1e-13)
    strided = rng.normal(size=(4, 24))[:, ::2]
    np.testing.assert_allclose(pseudo_inverse(strided), np.linalg.pinv(strided), atol=1e-13)
    assert inv_pinv_norm(G.T) == pytest.approx(1.0 / np.abs(want).sum(axis=1).max(), rel=1e-12)


def test_eq12_previous_basis_is_kept_only_when_optimal():
    """The certificate check of the previous optimal basis (``eq11_basis_solution``): on LPs
    near the last one solved, an accepted basis gives a feasible point with HiGHS's optimal
    value of eq. (12); on LPs far from it the basis is rejected (and HiGHS solves)."""
    from setreps_backends import zonotope_kernels as kernels
    from setreps.tolerances import CENTER_TOL, RANK_TOL
    from setreps_backends.zonotope import BASIS_TOL
    from setreps.lp import solve_lp

    rng = np.random.default_rng(8)
    kept = rejected = 0
    for _ in range(80):
        n = int(rng.choice([2, 3, 6]))
        p = int(rng.integers(n, 6 * n))
        G = rng.normal(size=(n, p))
        r0 = np.abs(G).sum(axis=1) * rng.uniform(0.3, 1.2, size=n)
        be = ZonotopeBackend()
        be.intersect_box(Zonotope(np.zeros(n), G), Box(-r0, r0))
        spread = float(rng.choice([1e-3, 0.3]))  # near the solved LP, or far from it
        G2 = G * rng.uniform(1 - spread, 1 + spread, size=p)
        r2 = r0 * rng.uniform(1 - spread, 1 + spread, size=n)
        status, _, Ga, Gp, r, cost, lower, _ = kernels.eq11_setup(np.zeros(n), G2, -r2, r2, 0.2,
                                                                 CENTER_TOL, RANK_TOL)
        assert status == kernels.OK
        ok, x = kernels.eq11_basis_solution(Ga, Gp, r, lower[0], *be._lp.basis_status((p + n, p + n)),
                                            BASIS_TOL)
        M = np.block([[np.eye(p), np.abs(Gp) * r], [np.abs(Ga) / r[:, None], np.eye(n)]])
        ref = solve_lp(cost, M, np.ones(p + n), lb=lower)
        assert ref.optimal
        if ok:
            kept += 1
            assert np.all(M @ x <= 1 + 1e-8) and np.all(x >= lower - 1e-8)
            assert cost @ x <= ref.objective + 1e-7 * (1 + abs(ref.objective))
        else:
            rejected += 1
    assert kept >= 10 and rejected >= 10
