"""Declarative study files (TOML): a system, its spec, a nominal trajectory and parameters.

A study file never runs code. Expressions (dynamics, bounds, parameters) go through the
whitelist parser of ``setreps.expressions``; unknown keys and wrong types are a
``StudyFileError`` that names the table and key. Relative paths resolve against the folder of
the study file. Tables:

``[system]`` states, inputs, parameters (name = number or expression), dynamics (one
expression per state). ``[spec]`` operating, unsafe (a list of boxes), target, initial, inputs
(boxes as per-dimension [lo, hi] pairs) and disturbance (the radius w of W = [[-w, w]]).
An unsafe box may instead be a table of [lo, hi] pairs keyed by state names, giving only the
coordinates it restricts; the others span the operating domain Xo. In a 12-state study,
``unsafe = [ { x1 = [1.5, 3.0], x2 = [0.0, 0.5] }, [[...], ...] ]`` is the slab of Xo over
that rectangle, then a box given in full. An unknown state name or a wrong pair is a
``StudyFileError`` naming the obstacle (counted from 1) and the key; TOML itself refuses a
state named twice in one table (the error gives its line).
``[nominal]`` file (.npz or .mat) and/or planner, seed and planner_options (with both,
runs read the file and ``setreps plan`` remakes it); spec_from_file ("check", the default: a
.mat file's own boxes must agree with [spec]; "ignore": run with [spec] regardless).
``[backward]`` alpha,
epsilon, order, nsc_max, delta_sc (Algorithm 1's shrinking factors of the candidate boxes:
n + m entries in [0, 1], the states x1.. then the inputs u1..; an entry equal to 1 leaves its
coordinate unscaled), time_limit (seconds of the recursion; the step during which it passes is
interrupted with a ``TimeLimitError``, and the run keeps the sets computed before it). ``[controller]`` relaxation
(default "affine", or "eq15" for a system that is not affine in its inputs; "affine" asked for
on such a system is an error when the study is read), objective, input_set.
``[simulation]`` rollouts, disturbances, initial, seed. ``[plot]`` dims. ``[backends.NAME]``
options of one backend. ``extends = "other.toml"`` at the top: a variant of another study
(``read_study_data``).
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import sympy as sp

from .boxes import Box
from .errors import InputError, NotAffineInControlError, StudyFileError
from .expressions import parse_expression
from .spec import ReachAvoidSpec
from .system import System

_NUM = (int, float, str)  # a number or an expression string

#: table -> key -> (accepted types, required)
SCHEMA: dict[str, dict[str, tuple[tuple[type, ...], bool]]] = {
    "": {"name": ((str,), True), "title": ((str,), False), "description": ((str,), False),
         "extends": ((str,), False),
         "system": ((dict,), True), "spec": ((dict,), True), "nominal": ((dict,), True),
         "backward": ((dict,), False), "controller": ((dict,), False),
         "simulation": ((dict,), False), "plot": ((dict,), False), "backends": ((dict,), False)},
    "system": {"states": ((list,), True), "inputs": ((list,), True), "parameters": ((dict,), False),
               "dynamics": ((list,), True), "name": ((str,), False)},
    "spec": {"operating": ((list,), True), "unsafe": ((list,), False), "target": ((list,), True),
             "initial": ((list,), True), "inputs": ((list,), True), "disturbance": ((list,), False)},
    "nominal": {"file": ((str,), False), "planner": ((str,), False), "seed": ((int,), False),
                "planner_options": ((dict,), False), "spec_from_file": ((str,), False)},
    "backward": {"alpha": ((int, float), False), "epsilon": ((int, float), False),
                 "order": ((int, float), False), "nsc_max": ((int,), False),
                 "delta_sc": ((list,), False), "time_limit": ((int, float), False)},
    "controller": {"relaxation": ((str,), False), "objective": ((str,), False),
                   "input_set": ((str,), False)},
    "simulation": {"rollouts": ((int,), False), "disturbances": ((list,), False),
                   "initial": ((str,), False), "seed": ((int,), False)},
    "plot": {"dims": ((list,), False)},
}

DEFAULTS: dict[str, dict[str, Any]] = {
    "backward": {"alpha": 0.99, "nsc_max": 1000},
    "controller": {"relaxation": "affine", "objective": "inf", "input_set": "tube"},
    "simulation": {"rollouts": 100, "disturbances": ["uniform", "vertex"], "initial": "nominal", "seed": 0},
    "plot": {"dims": [1, 2]},
}


@dataclass
class Study:
    """A parsed study file."""

    name: str
    title: str
    system: System
    spec: ReachAvoidSpec
    nominal: dict[str, Any]
    backward: dict[str, Any]
    controller: dict[str, Any]
    simulation: dict[str, Any]
    plot: dict[str, Any]
    backends: dict[str, dict[str, Any]]
    path: Path | None = None
    raw: dict[str, Any] = field(default_factory=dict)

    @property
    def plot_dims(self) -> tuple[int, int]:
        """0-based coordinates of the x-y plot (study files count from 1, like x1, x2)."""
        a, b = self.plot["dims"]
        return int(a) - 1, int(b) - 1

    def backend_options(self, name: str) -> dict[str, Any]:
        return dict(self.backends.get(name, {}))

    def with_backward(self, **values: Any) -> "Study":
        """A copy with these ``[backward]`` entries replaced (this study unchanged)."""
        return replace(self, backward={**self.backward, **values})


def _check_table(table: Mapping[str, Any], where: str) -> None:
    schema = SCHEMA[where]
    label = f"[{where}]" if where else "the top level"
    for key, value in table.items():
        if key not in schema:
            raise StudyFileError(f"study file: unknown key {key!r} in {label}; known: {sorted(schema)}")
        types, _ = schema[key]
        if isinstance(value, bool) or not isinstance(value, types):
            raise StudyFileError(
                f"study file: {label} {key} must be {' or '.join(t.__name__ for t in types)}, "
                f"got {type(value).__name__}")
    for key, (_, required) in schema.items():
        if required and key not in table:
            raise StudyFileError(f"study file: {label} needs the key {key!r}")


def _number(value: Any, names: Mapping[str, sp.Expr], where: str) -> float:
    expr = parse_expression(value, names, where=where)
    if expr.free_symbols:
        raise StudyFileError(f"{where}: {value!r} is not a constant")
    out = float(sp.N(expr, 17))
    if not np.isfinite(out):
        raise StudyFileError(f"{where}: {value!r} is not finite")
    return out


def _box(pairs: Any, names: Mapping[str, sp.Expr], where: str, dim: int) -> Box:
    if not isinstance(pairs, list) or len(pairs) != dim:
        raise StudyFileError(f"{where}: expected {dim} [lo, hi] pairs, got {pairs!r}")
    lo, hi = [], []
    for i, pair in enumerate(pairs):
        if not isinstance(pair, list) or len(pair) != 2:
            raise StudyFileError(f"{where}[{i}]: expected a [lo, hi] pair, got {pair!r}")
        lo.append(_number(pair[0], names, f"{where}[{i}][0]"))
        hi.append(_number(pair[1], names, f"{where}[{i}][1]"))
    return Box(lo, hi, name=where)


def _obstacle(raw: Any, names: Mapping[str, sp.Expr], number: int, states: list[str],
              operating: Box) -> Box:
    """Unsafe box ``number`` (from 1) of ``[spec] unsafe``: a list of n [lo, hi] pairs, or a
    table of pairs keyed by state names whose other coordinates are those of Xo."""
    where = f"[spec] unsafe box {number}"
    if isinstance(raw, list):
        return _box(raw, names, where, len(states))
    if not isinstance(raw, dict):
        raise StudyFileError(f"{where}: expected a list of {len(states)} [lo, hi] pairs or a table "
                             f"of [lo, hi] pairs keyed by state names, got {raw!r}")
    if not raw:
        raise StudyFileError(f"{where}: the table names no state (give e.g. {states[0]} = [lo, hi])")
    lo, hi = operating.lo.copy(), operating.hi.copy()
    for key, pair in raw.items():
        if key not in states:
            raise StudyFileError(f"{where}: unknown state {key!r}; states: {', '.join(states)}")
        if not isinstance(pair, list) or len(pair) != 2:
            raise StudyFileError(f"{where} {key}: expected a [lo, hi] pair, got {pair!r}")
        j = states.index(key)
        lo[j] = _number(pair[0], names, f"{where} {key}[0]")
        hi[j] = _number(pair[1], names, f"{where} {key}[1]")
    return Box(lo, hi, name=where)


def parse_study(data: Mapping[str, Any], path: Path | None = None) -> Study:
    """Validate and build a ``Study`` from parsed TOML."""
    _check_table(data, "")
    for table in ("system", "spec", "nominal", "backward", "controller", "simulation", "plot"):
        if table in data:
            _check_table(data[table], table)
    sysd = data["system"]
    params = dict(sysd.get("parameters", {}))
    for key, value in params.items():
        if isinstance(value, bool) or not isinstance(value, _NUM):
            raise StudyFileError(f"[system.parameters] {key} must be a number or an expression string")
    for key in ("states", "inputs", "dynamics"):
        if not all(isinstance(s, str) for s in sysd[key]):
            raise StudyFileError(f"[system] {key} must be a list of strings")
    system = System.from_strings(sysd["states"], sysd["inputs"], sysd["dynamics"], params,
                                 name=sysd.get("name", data["name"]))
    names: dict[str, sp.Expr] = {}
    for key, value in params.items():
        names[key] = parse_expression(value, names, where=f"parameter {key}")
    n, m = system.n, system.m
    specd = data["spec"]
    unsafe_raw = specd.get("unsafe", [])
    if not isinstance(unsafe_raw, list):
        raise StudyFileError("[spec] unsafe must be a list of boxes")
    w_raw = specd.get("disturbance", [0] * n)
    if len(w_raw) != n:
        raise StudyFileError(f"[spec] disturbance needs {n} radii, got {len(w_raw)}")
    w = np.array([_number(v, names, f"[spec] disturbance[{i}]") for i, v in enumerate(w_raw)])
    if (w < 0).any():
        raise StudyFileError(f"[spec] disturbance radii must be >= 0, got {w.tolist()}")
    operating = _box(specd["operating"], names, "[spec] operating", n)
    spec = ReachAvoidSpec(
        operating=operating,
        unsafe=[_obstacle(b, names, i + 1, sysd["states"], operating) for i, b in enumerate(unsafe_raw)],
        target=_box(specd["target"], names, "[spec] target", n),
        initial=_box(specd["initial"], names, "[spec] initial", n),
        inputs=_box(specd["inputs"], names, "[spec] inputs", m),
        disturbance=Box(-w, w, name="W"),
    )
    nominal = dict(data["nominal"])
    if "file" not in nominal and "planner" not in nominal:
        raise StudyFileError("[nominal] needs 'file' (a trajectory) or 'planner' (with seed and "
                             "planner_options); with both, runs read the file and `setreps plan` "
                             "re-plans it")
    if "file" in nominal:
        base = path.parent if path is not None else Path.cwd()
        nominal["file"] = (base / os.path.expandvars(nominal["file"])).resolve()
    sections = {k: {**DEFAULTS.get(k, {}), **dict(data.get(k, {}))}
                for k in ("backward", "controller", "simulation", "plot")}
    backward = sections["backward"]
    if "delta_sc" in backward:
        if len(backward["delta_sc"]) != n + m:
            raise StudyFileError(
                f"[backward] delta_sc needs n + m = {n + m} entries (states {sysd['states'][0]}.., "
                f"then inputs {sysd['inputs'][0]}..), got {len(backward['delta_sc'])}")
        backward["delta_sc"] = [_number(v, names, f"[backward] delta_sc[{i}]")
                                for i, v in enumerate(backward["delta_sc"])]
    _fit_relaxation(sections["controller"], "relaxation" in data.get("controller", {}), system)
    dims = sections["plot"]["dims"]
    if len(dims) != 2 or not all(isinstance(d, int) and 1 <= d <= n for d in dims):
        raise StudyFileError(f"[plot] dims must be two state indices in 1..{n}, got {dims}")
    backends = data.get("backends", {})
    for bname, opts in backends.items():
        if not isinstance(opts, dict):
            raise StudyFileError(f"[backends.{bname}] must be a table of options")
    return Study(name=data["name"], title=data.get("title", data["name"]), system=system, spec=spec,
                 nominal=nominal, backward=backward, controller=sections["controller"],
                 simulation=sections["simulation"], plot=sections["plot"],
                 backends={k: dict(v) for k, v in backends.items()}, path=path, raw=dict(data))


def _fit_relaxation(controller: dict[str, Any], explicit: bool, system: System) -> None:
    """The controller's relaxation checked against f when the study is read, not after the
    backward recursion: "affine" (the default) needs f = f0(x) + f1(x) u. Asked for explicitly on
    a system that is not affine in the input it is an error; as the default it becomes "eq15"
    (eq. (15) itself, which Theorem 8 guarantees for any f)."""
    if controller["relaxation"] != "affine" or system.is_affine_in_control:
        return
    if explicit:
        raise NotAffineInControlError(
            f"[controller] relaxation = 'affine' needs f = f0(x) + f1(x) u, and {system.name} is not "
            "affine in its inputs: use 'eq15' (eq. (15) itself) or 'hull'")
    controller["relaxation"] = "eq15"
    if controller.get("input_set") == "U":
        raise StudyFileError("[controller] input_set 'U' is valid only with the affine relaxation, "
                             f"and {system.name} is not affine in its inputs")


def builtin_studies_dir() -> Path:
    """The repository's ``studies/`` folder (or $SETREPS_STUDIES)."""
    env = os.environ.get("SETREPS_STUDIES")
    return Path(env) if env else Path(__file__).resolve().parent.parent / "studies"


def resolve_study_path(study: str | Path) -> Path:
    """A path to a study file, or the name of a built-in one (``dubins`` -> studies/dubins.toml)."""
    p = Path(study)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise StudyFileError(f"study file {p} does not exist")
        return p.resolve()
    candidate = builtin_studies_dir() / f"{study}.toml"
    if not candidate.exists():
        known = sorted(q.stem for q in builtin_studies_dir().glob("*.toml"))
        raise StudyFileError(f"no study file {study!r} and no built-in study of that name; built-in: {known}")
    return candidate


def _toml_line(path: Path, exc: tomllib.TOMLDecodeError) -> str:
    """The line a TOML error points at (``at line L``), for the message; empty if none."""
    match = re.search(r"at line (\d+)", str(exc))
    if match is None:
        return ""
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    number = int(match.group(1))
    return f": {lines[number - 1].strip()}" if 1 <= number <= len(lines) else ""


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise StudyFileError(f"{path}: not valid TOML: {exc}{_toml_line(path, exc)}") from None


def _merged(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` laid on ``base``: tables merge key by key, any other value replaces."""
    out = dict(base)
    for key, value in over.items():
        out[key] = (_merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict)
                    else value)
    return out


def read_study_data(path: Path, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A study file's TOML with its ``extends`` resolved: ``extends = "other.toml"`` (relative to
    the file) starts from that study and replaces what this file sets, table by table and key by
    key (a variant of a study: another horizon, sampling time or nominal). A ``[nominal] file``
    stays relative to the file that names it."""
    if path in _seen:
        raise StudyFileError(f"study file {path}: 'extends' is circular: "
                             + " -> ".join(str(p) for p in (*_seen, path)))
    data = _read_toml(path)
    nominal = data.get("nominal")
    if isinstance(nominal, dict) and isinstance(nominal.get("file"), str):
        nominal["file"] = str(path.parent / os.path.expandvars(nominal["file"]))
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise StudyFileError(f"study file {path}: extends must be a path (a string), got {parent!r}")
    base_path = (path.parent / parent).resolve()
    if not base_path.is_file():
        raise StudyFileError(f"study file {path}: extends {parent!r}, and {base_path} does not exist")
    return _merged(read_study_data(base_path, (*_seen, path)), data)


def load_study(study: str | Path) -> Study:
    """Read and validate a study file (a path or a built-in name; ``extends`` resolved)."""
    path = resolve_study_path(study)
    data = read_study_data(path)
    try:
        return parse_study(data, path)
    except InputError as exc:
        exc.add_note(f"in study file {path}")
        raise
