"""setreps.exchange (docs/exchange.md): CORA-layout .mat files and ZonoOpt JSON files, written
and read back for every built-in backend, real-run chains through the CLI, import of
near-zero generators and redundant constraints, and ZonoOpt's own support function on the
files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.io
import scipy.sparse as sp

from setreps.boxes import Box
from setreps.cli import main
from setreps.errors import SetClassError, SetFileError
from setreps.exchange import (chain_of_sets, export_run, import_file, load_cora, load_zonoopt, read_run, save_cora,
                              save_cora_sets, save_zonoopt, save_zonoopt_set)
from setreps.exchange.forms import SetData
from setreps.registry import get_backend
from setreps.run import load_sets, run_study
from tests.conftest import external_study

zo = pytest.importorskip("zonoopt")

BACKENDS = ("box", "zonotope", "constrained_zonotope", "hpolytope", "ellipsoid")
#: Arrays and support functions of a set read back agree with the written set to this.
SAME = 1e-12
DIRECTIONS = 50
#: The ADMM tolerances asked of ZonoOpt (eps_prim = eps_dual) for its support function, and
#: the bound on its error relative to h(d) - d^T c (ten times that tolerance).
ZONOOPT_EPS = 1e-6
ZONOOPT_REL = 10 * ZONOOPT_EPS


def small_set(name: str, rng: np.random.Generator):
    """A non-trivial set of the backend: a box mapped, summed with a zonotope and cut by a
    box (the operators of eq. (13))."""
    be = get_backend(name)
    s = be.from_box(Box(-np.ones(3), np.array([1.0, 2.0, 3.0])))
    if name != "box":
        s = be.affine_map(s, np.eye(3) + 0.3 * rng.normal(size=(3, 3)), rng.normal(size=3))
        s = be.minkowski_sum(s, np.zeros(3), 0.2 * rng.normal(size=(3, 2)))
        cut = be.intersect_box(s, Box(be.center(s) - 1.0, be.center(s) + 1.0))
        s = cut if cut is not None else s
    return be, s


def assert_same(be, a, b, rng: np.random.Generator, tol: float = SAME) -> None:
    """The arrays of a and b agree to ``tol`` (relative to the largest entry), and so do their
    support functions in DIRECTIONS random directions."""
    xa, xb = be.to_arrays(a), be.to_arrays(b)
    assert xa.keys() == xb.keys()
    for key in xa:
        assert xa[key].shape == xb[key].shape, key
        assert np.abs(xa[key] - xb[key]).max(initial=0.0) <= tol * max(1.0, np.abs(xa[key]).max(initial=0.0)), key
    assert_same_support(be, a, b, rng, tol)


def assert_same_support(be, a, b, rng: np.random.Generator, tol: float, be_b=None) -> None:
    for d in rng.normal(size=(DIRECTIONS, be.interval_hull(a).lo.size)):
        ha, hb = be.support(a, d), (be_b or be).support(b, d)
        assert abs(ha - hb) <= tol * max(1.0, abs(ha)), (d, ha, hb)


@pytest.mark.parametrize("name", BACKENDS)
def test_cora_round_trip(name: str, tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    be, s = small_set(name, rng)
    _, phi = small_set(name, rng)
    save_cora(chain_of_sets(be, [s, s], [phi]), tmp_path / "chain.mat")
    back = load_cora(tmp_path / "chain.mat", be)
    assert back.N == 1 and not back.cleaned
    sets, phis = back.values(be)
    assert_same(be, s, sets[0], rng)
    assert_same(be, phi, phis[0], rng)
    save_cora_sets(be, {"R": s}, tmp_path / "one.mat")  # one set, as a struct variable
    (one,), _ = load_cora(tmp_path / "one.mat", be).values(be)
    assert_same(be, s, one, rng)


@pytest.mark.parametrize("name", BACKENDS)
def test_zonoopt_round_trip(name: str, tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    be, s = small_set(name, rng)
    chain = chain_of_sets(be, [s])
    if name == "ellipsoid":  # ZonoOpt has no ellipsoids
        with pytest.raises(SetClassError, match="ellipsoid"):
            save_zonoopt(chain, tmp_path / "z")
        return
    save_zonoopt(chain, tmp_path / "z")
    if name == "hpolytope":  # written as an exact ConZono: read back as a constrained zonotope
        cz = get_backend("constrained_zonotope")
        with pytest.raises(SetClassError, match="conZonotope"):
            load_zonoopt(tmp_path / "z", be)
        (back,), _ = load_zonoopt(tmp_path / "z", cz).values(cz)
        # the same set: its support by the CZ LP (over 9 factors, HiGHS feasibility ~1e-9 each)
        # and by the polytope's LP agree to the LPs' tolerances
        assert_same_support(be, s, back, rng, 1e-7, be_b=cz)
        return
    (back,), _ = load_zonoopt(tmp_path / "z", be).values(be)
    assert_same(be, s, back, rng)


def test_real_run_through_the_cli(tmp_path: Path) -> None:
    """A 61-step zonotope chain: exported to both formats by the CLI, imported back, the same
    sets; the tubes in the .mat file are T_x,k and T_u,k."""
    run_study(external_study("dubins_xu_61"), "zonotope", rollouts_count=0, out=tmp_path / "run", figure=False)
    be = get_backend("zonotope")
    original = load_sets(be, tmp_path / "run" / "sets.npz")
    rng = np.random.default_rng(3)
    for fmt, out in (("cora", tmp_path / "chain.mat"), ("zonoopt", tmp_path / "zonoopt")):
        assert main(["export", str(tmp_path / "run"), "--format", fmt, "--out", str(out)]) == 0
        npz = tmp_path / f"{fmt}.npz"
        assert main(["import", str(out), "--format", fmt, "--backend", "zonotope", "--out", str(npz)]) == 0
        back = load_sets(be, npz)
        assert len(back) == len(original) == 62
        for k in (0, 30, 61):
            assert_same(be, original[k], back[k], rng)
        assert read_run(npz).phi and np.array_equal(read_run(npz).extras["rx"], read_run(tmp_path / "run").extras["rx"])
    mat = scipy.io.loadmat(tmp_path / "chain.mat", struct_as_record=False)
    run = read_run(tmp_path / "run")
    tx = mat["Tx"][0, 5][0, 0]  # a cell's entry: a 1 x 1 struct
    assert str(getattr(tx, "class")[0]) == "interval"
    np.testing.assert_array_equal(tx.inf.ravel(), run.extras["x_nominal"][5] - run.extras["rx"][5])
    assert mat["Lambda"].shape == (1, 62) and mat["Phi"].shape == (1, 61) and mat["Tu"].shape == (1, 61)
    assert str(getattr(mat["Lambda"][0, 0][0, 0], "class")[0]) == "zonotope"


def test_near_zero_generators(tmp_path: Path) -> None:
    """A CORA-style struct (no class field, struct(Z) of a zonotope) with a zero and a 1e-16
    generator: both dropped, the set the same (to the stated Hausdorff bound)."""
    rng = np.random.default_rng(4)
    G = rng.normal(size=(3, 4))
    Gz = np.column_stack([G[:, :2], np.zeros(3), 1e-16 * np.ones(3), G[:, 2:]])
    c = rng.normal(size=(3, 1))
    scipy.io.savemat(tmp_path / "z.mat", {"Z": {"c": c, "G": Gz}})
    be = get_backend("zonotope")
    chain = load_cora(tmp_path / "z.mat", be)
    report = chain.cleaned["Z"]
    assert report.generators_dropped == 2 and 0 < report.hausdorff_bound <= 2e-16 and not report.exact
    (z,), _ = chain.values(be)
    assert z.G.shape == (3, 4)
    np.testing.assert_array_equal(z.G, G)
    # a constrained zonotope: the zero generator (A[:, 2] = 0) is dropped, exactly; the tiny one
    # has a nonzero constraint column (a slack of an inequality): kept
    A = np.array([[1.0, 0.0, 0.0, 0.5, 0.5, 1.0]])
    scipy.io.savemat(tmp_path / "cz.mat", {"S": {"class": "conZonotope", "c": c, "G": Gz, "A": A, "b": [[0.2]]}})
    cz = get_backend("constrained_zonotope")
    chain = load_cora(tmp_path / "cz.mat", cz)
    assert chain.cleaned["S"].generators_dropped == 1 and chain.cleaned["S"].exact
    (s,), _ = chain.values(cz)
    assert s.G.shape == (3, 5) and s.A.shape == (1, 5)


def test_redundant_constraints(tmp_path: Path) -> None:
    """Duplicate and 0 = 0 rows of a conZonotope are removed, a dependent row kept; duplicate
    and redundant rows of a polytope: the sets are the same."""
    rng = np.random.default_rng(5)
    cz = get_backend("constrained_zonotope")
    G, A, b = rng.normal(size=(2, 4)), rng.normal(size=(1, 4)), np.array([0.1])
    exact = cz.from_arrays({"c": np.zeros(2), "G": G, "A": A, "b": b})
    A_red = np.vstack([A, A, np.zeros((1, 4)), 2 * A])
    scipy.io.savemat(tmp_path / "cz.mat", {"S": {"class": "conZonotope", "c": np.zeros((2, 1)), "G": G, "A": A_red,
                                                 "b": np.c_[[0.1, 0.1, 0.0, 0.2]]}})
    chain = load_cora(tmp_path / "cz.mat", cz)
    assert chain.cleaned["S"].rows_dropped == 2 and chain.cleaned["S"].exact
    (s,), _ = chain.values(cz)
    assert s.A.shape == (2, 4)
    assert_same_support(cz, exact, s, rng, 1e-9)
    hp = get_backend("hpolytope")
    H = np.vstack([np.eye(2), -np.eye(2)])
    polytope = {"A": np.vstack([H, H[:1], [[1.0, 1.0]]]), "b": np.c_[[1, 1, 1, 1, 1, 5.0]],
                "Ae": np.zeros((0, 2)), "be": np.zeros((0, 1))}  # a duplicate row and an implied one
    scipy.io.savemat(tmp_path / "p.mat", {"P": polytope})
    chain = load_cora(tmp_path / "p.mat", hp)
    assert chain.cleaned["P"].rows_dropped == 1
    (p,), _ = chain.values(hp)
    box = get_backend("box")
    assert_same_support(hp, p, Box(-np.ones(2), np.ones(2)), rng, 1e-9, be_b=box)


def zonoopt_support(z, d: np.ndarray) -> float:
    settings = zo.OptSettings()
    settings.eps_prim = settings.eps_dual = ZONOOPT_EPS
    settings.k_max_admm = 1_000_000
    sol = zo.OptSolution()
    value = float(z.support(d, settings=settings, solution=sol))
    assert sol.converged
    return value


def test_zonoopt_reads_an_exported_cz(tmp_path: Path) -> None:
    """A CZ written by setreps, loaded by ZonoOpt: ZonoOpt's support (ADMM) is the exact LP
    support to its tolerance; and a ConZono made and saved by ZonoOpt, imported by setreps."""
    rng = np.random.default_rng(6)
    be, s = small_set("constrained_zonotope", rng)
    path = save_zonoopt_set(SetData("conZonotope", be.to_arrays(s)), tmp_path / "s.json")
    z = zo.from_json(str(path))
    assert z.is_conzono() and not z.is_0_1_form()
    for d in rng.normal(size=(DIRECTIONS, 3)):
        h = be.support(s, d)
        assert abs(zonoopt_support(z, d) - h) <= ZONOOPT_REL * (h - d @ s.c)
    made = zo.intersection(zo.Zono(sp.csc_matrix(rng.normal(size=(2, 4))), np.zeros(2)),
                           zo.Zono(sp.csc_matrix(np.diag([0.5, 0.7])), np.array([0.1, 0.0])))
    zo.to_json(made, str(tmp_path / "made.json"))
    (t,), _ = load_zonoopt(tmp_path / "made.json", be).values(be)
    for d in rng.normal(size=(DIRECTIONS, 2)):
        h = be.support(t, d)
        assert abs(zonoopt_support(made, d) - h) <= ZONOOPT_REL * (h - d @ be.center(t))


def test_bad_input_is_named(tmp_path: Path) -> None:
    be = get_backend("zonotope")
    scipy.io.savemat(tmp_path / "nofields.mat", {"S": {"x": np.ones((2, 1))}})
    with pytest.raises(SetFileError, match="none of the classes"):
        load_cora(tmp_path / "nofields.mat", be)
    scipy.io.savemat(tmp_path / "missing.mat", {"S": {"class": "conZonotope", "c": np.ones((2, 1)), "G": np.eye(2)}})
    with pytest.raises(SetFileError, match="missing A, b"):
        load_cora(tmp_path / "missing.mat", get_backend("constrained_zonotope"))
    scipy.io.savemat(tmp_path / "ell.mat", {"E": {"class": "ellipsoid", "Q": np.eye(2), "q": np.zeros((2, 1))}})
    with pytest.raises(SetClassError, match="ellipsoid cannot be read into the zonotope backend"):
        load_cora(tmp_path / "ell.mat", be)
    scipy.io.savemat(tmp_path / "shape.mat", {"Z": {"class": "zonotope", "c": np.ones((2, 1)), "G": np.eye(3)}})
    with pytest.raises(SetFileError, match="'G' has shape"):
        load_cora(tmp_path / "shape.mat", be)
    scipy.io.savemat(tmp_path / "eq.mat",
                     {"P": {"A": np.eye(2), "b": np.ones((2, 1)), "Ae": [[1.0, 0.0]], "be": [[0.0]]}})
    with pytest.raises(SetFileError, match="equality constraints"):
        load_cora(tmp_path / "eq.mat", get_backend("hpolytope"))
    scipy.io.savemat(tmp_path / "empty.mat", {"S": {"class": "conZonotope", "c": [[0.0]], "G": [[1.0]],
                                                    "A": [[0.0]], "b": [[1.0]]}})
    with pytest.raises(SetFileError, match="empty"):
        load_cora(tmp_path / "empty.mat", get_backend("constrained_zonotope"))
    (tmp_path / "bad.json").write_text('{"x": 1}')
    with pytest.raises(SetFileError, match="ZonoOpt cannot read"):
        load_zonoopt(tmp_path / "bad.json", be)
    with pytest.raises(SetFileError, match="no such file"):
        export_run(tmp_path / "nowhere", "cora", tmp_path / "x.mat")
    with pytest.raises(SetFileError, match="unknown exchange format"):
        import_file(tmp_path / "ell.mat", "lazysets", be)
    assert main(["import", str(tmp_path / "ell.mat"), "--format", "cora", "--backend", "box",
                 "--out", str(tmp_path / "x.npz")]) == 2
