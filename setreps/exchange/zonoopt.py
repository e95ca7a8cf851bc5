"""ZonoOpt's JSON set files: each set written and read by ZonoOpt itself (``zonoopt.to_json``,
``zonoopt.from_json``; docs/exchange.md#zonoopt-layout).

ZonoOpt (2.5) serializes one zonotopic set per file (its ``Zono``, ``ConZono``, ``HybZono``),
so a chain is a folder: ``Lambda_{k}.json``, ``Phi_{k}.json``, ``Tx_{k}.json``,
``Tu_{k}.json`` and a manifest ``chain.json`` (the backend, N, those file names per cell, and
the matrices rx, ru, w_bar, x_nominal, u_nominal). The classes map as follows:

- zonotope -> ``Zono(G, c)``; conZonotope -> ``ConZono(G, c, A, b)`` (the same arrays; exact);
- interval -> ``Zono(diag(r), c)`` with c, r the centre and radius (exact up to their rounding);
- polytope {x : A x <= b} -> ``ConZono`` with the factors of a bounding box B = c_B + R xi and
  one slack factor per row: A (c_B + R xi) + d/2 (1 + xi_s) = b, d_i = b_i - min_B A_i x
  (Scott et al. 2016, Thm. 1): the same set whenever B contains the polytope, which holds
  because B is the LP interval hull padded by ``BOX_PAD``;
- ellipsoid: none (ZonoOpt has no ellipsoids): ``SetClassError``.

Import reads a ``Zono`` or ``ConZono`` (a 0-1 form set is converted to [-1, 1] form on a
copy) as a zonotope or conZonotope; into the box backend, a ``Zono`` whose generators are
each along one axis is read as an interval (exactly: its radius is the sum of |G|).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize
import scipy.sparse as sp

from ..backend import SetBackend
from ..errors import InputError, SetClassError, SetFileError
from .chain import EXTRAS, Chain, read_set
from .forms import GENERATOR_TOL, SetData

#: The ``format`` of a chain manifest written by ``save_zonoopt``.
FORMAT = "setreps-zonoopt 1"
#: The manifest of a chain folder.
MANIFEST = "chain.json"
#: The LP interval hull of a polytope is widened by this, relative to max(1, its largest
#: |bound|), before it bounds the polytope's ConZono (it must contain the polytope).
BOX_PAD = 1e-9
#: How to get ZonoOpt (the optional extra declared in pyproject.toml).
ZONOOPT_HINT = "pip install setreps[bench]"


def _zonoopt() -> Any:
    try:
        import zonoopt
    except ImportError as exc:
        raise InputError(f"ZonoOpt files need the optional package zonoopt ({ZONOOPT_HINT})") from exc
    return zonoopt


def _polytope_box(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of a box containing {x : A x <= b}: the interval hull by 2n LPs, padded."""
    n = A.shape[1]
    lo, hi = np.empty(n), np.empty(n)
    for i in range(n):
        for sign, out in ((1.0, lo), (-1.0, hi)):
            cost = np.zeros(n)
            cost[i] = sign
            res = scipy.optimize.linprog(cost, A_ub=A, b_ub=b, bounds=(None, None), method="highs")
            if res.status != 0:
                raise SetFileError(f"the polytope is empty or unbounded (LP status {res.status}: {res.message}); "
                                   "a ConZono needs a bounded nonempty set")
            out[i] = sign * res.fun
    pad = BOX_PAD * max(1.0, float(np.abs(np.r_[lo, hi]).max()))
    return lo - pad, hi + pad


def to_zonoopt(data: SetData) -> Any:
    """``data`` as a ZonoOpt set (module docstring: the classes and what is exact)."""
    zo = _zonoopt()
    f = data.fields
    if data.kind == "zonotope":
        return zo.Zono(sp.csc_matrix(f["G"]), f["c"])
    if data.kind == "conZonotope":
        return zo.ConZono(sp.csc_matrix(f["G"]), f["c"], sp.csc_matrix(f["A"]), f["b"])
    if data.kind == "interval":
        return zo.Zono(sp.csc_matrix(np.diag(0.5 * (f["sup"] - f["inf"]))), 0.5 * (f["inf"] + f["sup"]))
    if data.kind == "polytope":
        A, b = f["A"], f["b"]
        lo, hi = _polytope_box(A, b)
        cB, R = 0.5 * (lo + hi), 0.5 * (hi - lo)
        d = b - A @ cB + np.abs(A) @ R  # b_i - min over the box of A_i x (>= 0 on a nonempty set)
        m, n = A.shape
        G = np.hstack([np.diag(R), np.zeros((n, m))])
        Ac = np.hstack([A * R, np.diag(0.5 * d)])
        return zo.ConZono(sp.csc_matrix(G), cB, sp.csc_matrix(Ac), b - A @ cB - 0.5 * d)
    raise SetClassError(f"ZonoOpt has no counterpart of a {data.kind} (it holds zonotopes, constrained and "
                        "hybrid zonotopes); export this chain to CORA's format instead")


def from_zonoopt(z: Any, *, interval: bool = False) -> SetData:
    """A ZonoOpt ``Zono`` / ``ConZono`` as a zonotope / conZonotope (in [-1, 1] form); with
    ``interval``, a ``Zono`` whose generators are along the axes as an interval."""
    if z.is_empty_set() or z.is_hybzono() or not (z.is_zono() or z.is_conzono()):
        what = "an empty set" if z.is_empty_set() else "a hybrid zonotope" if z.is_hybzono() else "another set"
        raise SetClassError(f"expected a ZonoOpt Zono or ConZono, got {what} ({type(z).__name__})")
    if z.is_0_1_form():
        z = z.copy()
        z.convert_form()
    G = z.G.toarray()
    c = np.asarray(z.c, float).ravel()
    if z.is_zono() or z.A.shape[0] == 0:
        if interval and np.all(np.count_nonzero(G, axis=0) <= 1):
            r = np.abs(G).sum(axis=1)
            return SetData("interval", {"inf": c - r, "sup": c + r})
        return SetData("zonotope", {"c": c, "G": G})
    return SetData("conZonotope", {"c": c, "G": G, "A": z.A.toarray(), "b": np.asarray(z.b, float).ravel()})


def save_zonoopt_set(data: SetData, path: str | Path) -> Path:
    """One set as a ZonoOpt JSON file, written by ``zonoopt.to_json``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _zonoopt().to_json(to_zonoopt(data), str(path))
    return path


def save_zonoopt(chain: Chain, folder: str | Path) -> Path:
    """Write ``chain`` as a folder of ZonoOpt JSON files and its manifest (module docstring);
    returns the manifest's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tx, tu = chain.tubes()
    cells: dict[str, list[str]] = {}
    for cell, sets in (("Lambda", chain.sets), ("Phi", chain.phi), ("Tx", tx), ("Tu", tu)):
        cells[cell] = []
        for k, s in enumerate(sets):
            try:
                save_zonoopt_set(s, folder / f"{cell}_{k}.json")
            except SetFileError as exc:
                raise type(exc)(f"{cell}_{k}: {exc}") from exc
            cells[cell].append(f"{cell}_{k}.json")
    manifest = {"format": FORMAT, "backend": chain.backend, "N": chain.N, **cells,
                **{k: np.asarray(v, float).tolist() for k, v in chain.extras.items()}}
    path = folder / MANIFEST
    path.write_text(json.dumps(manifest, indent=1))
    return path


def read_zonoopt_set(path: str | Path, *, interval: bool = False) -> SetData:
    """One ZonoOpt JSON file, read by ``zonoopt.from_json`` (``from_zonoopt``)."""
    path = Path(path)
    if not path.is_file():
        raise SetFileError(f"{path}: no such file")
    try:
        z = _zonoopt().from_json(str(path))
    except RuntimeError as exc:
        raise SetFileError(f"{path}: ZonoOpt cannot read it as a set ({exc})") from exc
    return from_zonoopt(z, interval=interval)


def load_zonoopt(path: str | Path, backend: SetBackend, *, generator_tol: float = GENERATOR_TOL) -> Chain:
    """The sets of a ZonoOpt chain folder (or its manifest), or of one ZonoOpt JSON set file
    (a chain with N = 0), checked against ``backend`` and cleaned as ``cora.load_cora``
    does; ``chain.values(backend)`` gives the set values."""
    path = Path(path)
    manifest_path = path / MANIFEST if path.is_dir() else path
    interval = backend.name == "box"
    cleaned: dict = {}
    try:
        manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else None
    except (UnicodeDecodeError, json.JSONDecodeError):
        manifest = None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        if path.is_dir():
            raise SetFileError(f"{path}: a folder without a {MANIFEST} written by setreps export --format zonoopt")
        data = read_set(read_zonoopt_set(path, interval=interval), backend, path.name, generator_tol, cleaned)
        return Chain(backend.name, [data], [], {}, cleaned)
    folder = manifest_path.parent

    def cell(name: str) -> list[SetData]:
        return [read_set(read_zonoopt_set(folder / f, interval=interval), backend, f"{folder / f}", generator_tol,
                         cleaned) for f in manifest.get(name, [])]

    sets, phi = cell("Lambda"), cell("Phi")
    if len(sets) != int(manifest.get("N", -1)) + 1:
        raise SetFileError(f"{manifest_path}: N = {manifest.get('N')} but {len(sets)} Lambda files")
    extras = {k: np.asarray(manifest[k], float) for k in EXTRAS if k in manifest}
    return Chain(backend.name, sets, phi, extras, cleaned)
