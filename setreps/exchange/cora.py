"""CORA (the MATLAB reachability toolbox) data: a chain, or single sets, as MATLAB .mat files
of plain structs (docs/exchange.md#cora-layout).

Each set is a struct with a char field ``class`` and the arguments of CORA's constructor of
that class, vectors as columns: ``zonotope`` (c, G), ``conZonotope`` (c, G, A, b),
``polytope`` (A, b; A x <= b), ``ellipsoid`` (Q, q), ``interval`` (inf, sup). A chain file
holds the cells ``Lambda`` (1 x N+1: Lambda{k+1} is Lambda_k), ``Phi``, ``Tx`` and ``Tu``
(1 x N), the matrices rx, ru, w_bar, x_nominal, u_nominal, and ``backend``, ``N`` and
``format``. The files are written and read with ``scipy.io``; no CORA code is involved.

Import reads a chain file, or any .mat file holding one set (a struct with or without the
``class`` field, e.g. ``struct(Z)`` of a CORA object, whose class is then told by its
fields; CORA's older ``Z = [c, G]`` field is read too), or a cell of such structs (read as
Lambda_0, Lambda_1, ...).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import scipy.io

from ..backend import SetBackend
from ..errors import SetClassError, SetFileError
from .chain import EXTRAS, Chain, read_set
from .forms import CLASSES, FIELDS, GENERATOR_TOL, SetData, from_backend_arrays

#: The value of the ``format`` variable of a chain file written by ``save_cora``.
FORMAT = "setreps-cora 1"
#: The cells of a chain file, in order.
CELLS = ("Lambda", "Phi", "Tx", "Tu")


def cora_struct(data: SetData) -> dict[str, Any]:
    """``data`` as the fields of its .mat struct: ``class`` and the constructor's arguments,
    vectors as (n, 1) columns."""
    out: dict[str, Any] = {"class": data.kind}
    for name, value in data.fields.items():
        value = np.asarray(value, float)
        out[name] = value.reshape(-1, 1) if value.ndim == 1 else value
    return out


def _cell(sets: list[SetData]) -> np.ndarray:
    cell = np.empty((1, len(sets)), dtype=object)
    for i, s in enumerate(sets):
        cell[0, i] = cora_struct(s)
    return cell


def save_cora(chain: Chain, path: str | Path) -> Path:
    """Write ``chain`` as a CORA-layout chain file (module docstring)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tx, tu = chain.tubes()
    variables: dict[str, Any] = {"format": FORMAT, "backend": chain.backend, "N": float(chain.N),
                                 "Lambda": _cell(chain.sets), "Phi": _cell(chain.phi), "Tx": _cell(tx), "Tu": _cell(tu)}
    variables.update({k: np.atleast_2d(v) for k, v in chain.extras.items()})
    scipy.io.savemat(path, variables, do_compression=True, long_field_names=True)
    return path


def save_cora_sets(backend: SetBackend, sets: dict[str, Any], path: str | Path) -> Path:
    """Write set values of ``backend``, each as a struct variable of the given name."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(path, {name: cora_struct(from_backend_arrays(backend.to_arrays(s))) for name, s in sets.items()},
                     do_compression=True, long_field_names=True)
    return path


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------


def _text(value: Any) -> str | None:
    """A MATLAB char array as a str (None if ``value`` is not one)."""
    arr = np.asarray(value)
    if arr.dtype.kind == "U":
        return "".join(str(x) for x in arr.ravel())
    return None


def _fields(value: Any) -> dict[str, Any] | None:
    """A MATLAB struct (as scipy.io reads it with struct_as_record=False) as a dict."""
    if isinstance(value, scipy.io.matlab.mat_struct):
        return {name: getattr(value, name) for name in value._fieldnames}
    if isinstance(value, np.ndarray) and value.dtype == object and value.size == 1:
        return _fields(value.ravel()[0])
    return None


def _infer_class(names: set[str]) -> str | None:
    """The set class a struct without a ``class`` field holds, from its field names."""
    if {"A", "b"} <= names and ({"c", "G"} <= names or "Z" in names):
        return "conZonotope"
    if {"c", "G"} <= names or "Z" in names:
        return "zonotope"
    if {"A", "b"} <= names:
        return "polytope"
    if {"Q", "q"} <= names:
        return "ellipsoid"
    if {"inf", "sup"} <= names:
        return "interval"
    return None


def _matrix(value: Any, name: str, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    """A 2-D float matrix; a MATLAB empty [] becomes (rows or 0, cols or 0)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SetFileError(f"field {name!r} is not a numeric matrix") from None
    if arr.size == 0:
        return np.zeros((rows or 0, cols or 0))
    if arr.ndim != 2 or (rows is not None and arr.shape[0] != rows) or (cols is not None and arr.shape[1] != cols):
        raise SetFileError(f"field {name!r} has shape {arr.shape}, expected ({rows if rows is not None else 'any'}, "
                           f"{cols if cols is not None else 'any'})")
    return arr


def _vector(value: Any, name: str, size: int | None = None) -> np.ndarray:
    """A MATLAB column or row vector as a 1-D float array."""
    arr = _matrix(value, name)
    if arr.size and min(arr.shape) != 1:
        raise SetFileError(f"field {name!r} has shape {arr.shape}, expected a vector")
    arr = arr.ravel()
    if size is not None and arr.size != size:
        raise SetFileError(f"field {name!r} has {arr.size} entries, expected {size}")
    return arr


def set_from_struct(fields: dict[str, Any]) -> SetData:
    """One set from the fields of its struct: the class from ``class`` or from the field
    names, the arrays shaped and checked against each other."""
    names = set(fields)
    kind = _text(fields["class"]) if "class" in fields else _infer_class(names)
    if kind is None:
        raise SetFileError(f"a struct with the fields {sorted(names)} is none of the classes {', '.join(CLASSES)} "
                           "(and has no 'class' field)")
    if kind not in CLASSES:
        raise SetClassError(f"unknown set class {kind!r} (known: {', '.join(CLASSES)})")
    if kind in ("zonotope", "conZonotope") and "Z" in names and not {"c", "G"} <= names:
        Z = _matrix(fields["Z"], "Z")
        fields = {**fields, "c": Z[:, :1], "G": Z[:, 1:]}
        names |= {"c", "G"}
    missing = [f for f in FIELDS[kind] if f not in names]
    if missing:
        raise SetFileError(f"a {kind} struct needs the fields {', '.join(FIELDS[kind])}; missing {', '.join(missing)}")
    out: dict[str, np.ndarray] = {}
    if kind in ("zonotope", "conZonotope"):
        out["c"] = _vector(fields["c"], "c")
        out["G"] = _matrix(fields["G"], "G", rows=out["c"].size)
        if kind == "conZonotope":
            out["A"] = _matrix(fields["A"], "A", cols=out["G"].shape[1])
            out["b"] = _vector(fields["b"], "b", out["A"].shape[0])
    elif kind == "polytope":
        out["A"] = _matrix(fields["A"], "A")
        out["b"] = _vector(fields["b"], "b", out["A"].shape[0])
        for eq in ("Ae", "be"):
            if eq in names and np.asarray(fields[eq]).size:
                raise SetFileError(f"the polytope has equality constraints ({eq!r} is not empty): "
                                   "the hpolytope backend holds full-dimensional sets {x : A x <= b} only")
        if "center" in names:
            out["center"] = _vector(fields["center"], "center", out["A"].shape[1])
    elif kind == "ellipsoid":
        out["q"] = _vector(fields["q"], "q")
        n = out["q"].size
        out["Q"] = _matrix(fields["Q"], "Q", n, n)
        if "L" in names:
            out["L"] = _matrix(fields["L"], "L", n, n)
    else:
        out["inf"] = _vector(fields["inf"], "inf")
        out["sup"] = _vector(fields["sup"], "sup", out["inf"].size)
    return SetData(kind, out)


def _sets_of(value: Any, where: str) -> list[tuple[str, SetData]]:
    """The sets a variable holds: one struct, or a cell of structs (named where{i})."""
    if isinstance(value, np.ndarray) and value.dtype == object and value.size != 1:
        return [item for i, v in enumerate(value.ravel(order="F")) for item in _sets_of(v, f"{where}{{{i + 1}}}")]
    fields = _fields(value)
    if fields is None:
        raise SetFileError(f"{where} is not a struct or a cell of structs")
    try:
        return [(where, set_from_struct(fields))]
    except SetFileError as exc:
        raise type(exc)(f"{where}: {exc}") from exc


def load_cora(path: str | Path, backend: SetBackend, *, variable: str | None = None,
              generator_tol: float = GENERATOR_TOL) -> Chain:
    """The sets of a CORA-layout .mat file, checked against ``backend`` (each must be of a
    class in ``forms.ACCEPTS[backend.name]`` and rebuild through its ``from_arrays``), with
    near-zero generators and exactly redundant rows removed (``forms.clean``;
    ``Chain.cleaned`` says what was removed).

    A chain file (with ``Lambda``) gives its chain; otherwise ``variable`` (or the only struct
    or cell variable, or the file's top-level variables if they form one set) gives
    Lambda_0..: one set, N = 0, or a cell's sets in order. ``chain.values(backend)`` gives the
    set values."""
    path = Path(path)
    try:
        mat = scipy.io.loadmat(path, squeeze_me=False, struct_as_record=False, chars_as_strings=True)
    except FileNotFoundError:
        raise SetFileError(f"{path}: no such file") from None
    except (ValueError, TypeError, OSError) as exc:
        raise SetFileError(f"{path}: not a readable .mat file ({exc})") from exc
    variables = {k: v for k, v in mat.items() if not k.startswith("__")}
    cleaned: dict = {}

    def checked(items: list[tuple[str, SetData]]) -> list[SetData]:
        try:
            return [read_set(d, backend, where, generator_tol, cleaned) for where, d in items]
        except SetFileError as exc:
            raise type(exc)(f"{path}: {exc}") from exc

    if variable is None and "Lambda" in variables:
        sets = checked(_sets_of(variables["Lambda"], "Lambda"))
        phi = checked(_sets_of(variables["Phi"], "Phi")) if "Phi" in variables and variables["Phi"].size else []
        extras = {k: np.asarray(variables[k], float) for k in EXTRAS if k in variables}
        return Chain(backend.name, sets, phi, extras, cleaned)
    if variable is not None:
        if variable not in variables:
            raise SetFileError(f"{path}: no variable {variable!r} (the file holds {sorted(variables)})")
        items = _sets_of(variables[variable], variable)
    else:
        candidates = [k for k, v in variables.items() if _fields(v) is not None
                      or (isinstance(v, np.ndarray) and v.dtype == object)]
        if len(candidates) == 1:
            items = _sets_of(variables[candidates[0]], candidates[0])
        elif not candidates and ("class" in variables or _infer_class(set(variables))):
            items = [("the file's variables", set_from_struct(variables))]
        else:
            raise SetFileError(f"{path}: {'several' if candidates else 'no'} set variables "
                               f"({sorted(candidates) or sorted(variables)}); name one with variable=")
    return Chain(backend.name, checked(items), [], {}, cleaned)
