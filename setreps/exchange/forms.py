"""The five set classes that setreps exchanges with other tools, between a backend's arrays
(``SetBackend.to_arrays``) and a file format (docs/exchange.md).

A ``SetData`` is one set in CORA's naming (the classes and fields of CORA's constructors):

- ``zonotope``: ``c`` (n,), ``G`` (n, p): {c + G xi : ||xi||_inf <= 1};
- ``conZonotope``: ``c``, ``G``, ``A`` (nc, p), ``b`` (nc,): the same with A xi = b;
- ``polytope``: ``A`` (m, n), ``b`` (m,): {x : A x <= b}; optional ``center`` (n,), a point
  about which the set is symmetric (the H-polytope backend's ``c``);
- ``ellipsoid``: ``Q`` (n, n), ``q`` (n,): {x : (x - q)^T Q^{-1} (x - q) <= 1}; optional
  ``L`` (n, n) with Q = L L^T (the ellipsoid backend's factor, kept so that its sets come
  back bit for bit);
- ``interval``: ``inf`` (n,), ``sup`` (n,).

``from_backend_arrays`` classifies a backend's arrays by their keys (every built-in backend's
``to_arrays`` layout); ``to_backend_arrays`` gives the arrays a named built-in backend's
``from_arrays`` takes, for the classes that backend holds exactly (``ACCEPTS``).
``clean`` is the import-time treatment of near-zero generators and redundant constraints.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..errors import SetClassError, SetFileError

#: The set classes, by their CORA names.
CLASSES = ("zonotope", "conZonotope", "polytope", "ellipsoid", "interval")
#: The fields each class needs (more may be present: ``OPTIONAL``).
FIELDS: dict[str, tuple[str, ...]] = {
    "zonotope": ("c", "G"),
    "conZonotope": ("c", "G", "A", "b"),
    "polytope": ("A", "b"),
    "ellipsoid": ("Q", "q"),
    "interval": ("inf", "sup"),
}
#: Fields setreps writes beside the required ones and reads back when present.
OPTIONAL: dict[str, tuple[str, ...]] = {"polytope": ("center",), "ellipsoid": ("L",)}
#: The classes a built-in backend holds exactly, by backend name (an interval is a zonotope,
#: a constrained zonotope and a polytope; a zonotope is a constrained zonotope with no
#: constraints; the ellipsoid backend's parallelotopes are zonotopes with n independent
#: generators).
ACCEPTS: dict[str, tuple[str, ...]] = {
    "box": ("interval",),
    "zonotope": ("zonotope", "interval"),
    "constrained_zonotope": ("conZonotope", "zonotope", "interval"),
    "hpolytope": ("polytope", "interval"),
    "ellipsoid": ("ellipsoid", "zonotope"),
}
#: A generator (column of G) whose Euclidean norm is at most this times the largest column's
#: norm is dropped on import (``clean``), unless it takes part in a constraint of a
#: constrained zonotope. The set read is then a subset of the file's set within Hausdorff
#: distance the sum of the dropped norms (``CleanReport.hausdorff_bound``); exactly zero
#: generators are dropped with no change of the set.
GENERATOR_TOL = 1e-12


@dataclass(frozen=True)
class SetData:
    """One set: its class (``CLASSES``) and its fields (1-D vectors, 2-D matrices)."""

    kind: str
    fields: dict[str, np.ndarray]

    def __post_init__(self) -> None:
        if self.kind not in CLASSES:
            raise SetClassError(f"unknown set class {self.kind!r} (known: {', '.join(CLASSES)})")
        missing = [f for f in FIELDS[self.kind] if f not in self.fields]
        if missing:
            raise SetFileError(f"a {self.kind} needs the fields {', '.join(FIELDS[self.kind])}; "
                               f"missing {', '.join(missing)}")


@dataclass(frozen=True)
class CleanReport:
    """What ``clean`` removed from a set: the generators dropped (their count and the sum of
    their Euclidean norms, which bounds the Hausdorff distance between the set read and the
    file's set; the set read is a subset), and the equality or inequality rows dropped (each
    an exact duplicate of a kept row, or the row 0 = 0 / 0 <= b with b >= 0: the set is the
    same)."""

    generators_dropped: int = 0
    hausdorff_bound: float = 0.0
    rows_dropped: int = 0

    @property
    def exact(self) -> bool:
        """Whether the set read is the file's set (no nonzero generator was dropped)."""
        return self.hausdorff_bound == 0.0


def from_backend_arrays(arrays: Mapping[str, np.ndarray]) -> SetData:
    """A backend's ``to_arrays`` output as a ``SetData``, classified by its keys: {c, G, A, b}
    conZonotope, {c, G} zonotope, {H, h} (and c) polytope, {q, L} or {q, Q} ellipsoid,
    {lo, hi} interval."""
    a = {k: np.asarray(v, float) for k, v in arrays.items()}
    keys = set(a)
    if {"c", "G", "A", "b"} <= keys:
        return SetData("conZonotope", {"c": a["c"], "G": a["G"], "A": a["A"], "b": a["b"]})
    if {"c", "G"} <= keys:
        return SetData("zonotope", {"c": a["c"], "G": a["G"]})
    if {"H", "h"} <= keys:
        fields = {"A": a["H"], "b": a["h"]}
        if "c" in a:
            fields["center"] = a["c"]
        return SetData("polytope", fields)
    if {"q", "L"} <= keys:
        L = a["L"]
        return SetData("ellipsoid", {"Q": L @ L.T, "q": a["q"], "L": L})
    if {"q", "Q"} <= keys:
        return SetData("ellipsoid", {"Q": a["Q"], "q": a["q"]})
    if {"lo", "hi"} <= keys:
        return SetData("interval", {"inf": a["lo"], "sup": a["hi"]})
    raise SetClassError(f"no exchange class for a set with the arrays {sorted(keys)} (known layouts: "
                        "c, G [, A, b]; H, h [, c]; q, L or q, Q; lo, hi)")


def to_backend_arrays(data: SetData, backend: str) -> dict[str, np.ndarray]:
    """The arrays the built-in backend named ``backend`` rebuilds ``data`` from (its
    ``from_arrays``), for the classes in ``ACCEPTS[backend]``; every conversion is exact."""
    accepted = ACCEPTS.get(backend)
    if accepted is None:
        raise SetClassError(f"backend {backend!r} has no exchange layout (built-in backends: {', '.join(ACCEPTS)})")
    if data.kind not in accepted:
        raise SetClassError(f"a {data.kind} cannot be read into the {backend} backend, which holds "
                            f"{' or '.join(accepted)} sets exactly")
    f = data.fields
    if data.kind == "interval":
        lo, hi = f["inf"], f["sup"]
        if backend == "box":
            return {"lo": lo, "hi": hi}
        c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
        if backend == "hpolytope":
            n = lo.size
            return {"H": np.vstack([np.eye(n), -np.eye(n)]), "h": np.r_[hi, -lo], "c": c}
        zono = {"c": c, "G": np.diag(r)}
        return zono if backend == "zonotope" else {**zono, "A": np.zeros((0, lo.size)), "b": np.zeros(0)}
    if data.kind == "zonotope" and backend == "constrained_zonotope":
        p = f["G"].shape[1]
        return {"c": f["c"], "G": f["G"], "A": np.zeros((0, p)), "b": np.zeros(0)}
    if data.kind in ("zonotope", "conZonotope"):
        return {k: f[k] for k in FIELDS[data.kind]}
    if data.kind == "polytope":
        out = {"H": f["A"], "h": f["b"]}
        if "center" in f:
            out["c"] = f["center"]
        return out
    # ellipsoid
    return {"q": f["q"], "L": f["L"]} if "L" in f else {"q": f["q"], "Q": f["Q"]}


def clean(data: SetData, generator_tol: float = GENERATOR_TOL) -> tuple[SetData, CleanReport]:
    """``data`` with near-zero generators dropped and exactly redundant rows removed.

    - Zonotope / constrained zonotope: column j of G is dropped when ||G[:, j]||_2 <=
      ``generator_tol`` * max_i ||G[:, i]||_2 and (constrained zonotope) A[:, j] = 0 exactly:
      the result is the subset with xi_j = 0, within Hausdorff distance ||G[:, j]||_2 of the
      set (exactly the set when G[:, j] = 0). A column with a nonzero A[:, j] is kept (it may
      be a slack of an inequality).
    - Constrained zonotope: a row of [A b] that is 0 = 0, or an exact copy of an earlier row,
      is dropped (the set is the same); a row 0 = b_i with b_i != 0 means the set is empty
      (``SetFileError``). Rows that are linear combinations of others are kept: the set is the
      same either way, and removing them is exact only up to rounding.
    - Polytope: exact copies of an earlier row of [A b] are dropped (the set is the same);
      other redundant inequalities are kept.
    """
    if generator_tol < 0:
        raise SetFileError(f"generator_tol must be >= 0, got {generator_tol}")
    f = dict(data.fields)
    report = CleanReport()
    dropped_rows = 0
    if data.kind in ("zonotope", "conZonotope"):
        G = f["G"]
        norms = np.linalg.norm(G, axis=0)
        small = norms <= generator_tol * (norms.max() if norms.size else 0.0)
        if data.kind == "conZonotope":
            small &= ~np.any(f["A"] != 0.0, axis=0)
        if np.any(small):
            keep = ~small
            f["G"] = G[:, keep]
            if data.kind == "conZonotope":
                f["A"] = f["A"][:, keep]
            report = CleanReport(int(small.sum()), float(norms[small].sum()))
    if data.kind == "conZonotope":
        A, b = f["A"], f["b"]
        zero = ~np.any(A != 0.0, axis=1)
        if np.any(zero & (b != 0.0)):
            raise SetFileError("a conZonotope has a constraint 0 = b_i with b_i != 0: the set is empty")
        keep = ~zero & _first_copies(np.column_stack([A, b]))
        dropped_rows = int((~keep).sum())
        f["A"], f["b"] = A[keep], b[keep]
    elif data.kind == "polytope":
        keep = _first_copies(np.column_stack([f["A"], f["b"]]))
        dropped_rows = int((~keep).sum())
        f["A"], f["b"] = f["A"][keep], f["b"][keep]
    if dropped_rows:
        report = CleanReport(report.generators_dropped, report.hausdorff_bound, dropped_rows)
    return SetData(data.kind, f), report


def _first_copies(rows: np.ndarray) -> np.ndarray:
    """Mask of the rows that are not an exact copy of an earlier row."""
    if rows.shape[0] == 0:
        return np.zeros(0, bool)
    _, first = np.unique(rows, axis=0, return_index=True)
    mask = np.zeros(rows.shape[0], bool)
    mask[first] = True
    return mask
