"""Nominal trajectories {x~_k}_{k=0..N}, {u~_k}_{k=0..N-1} and their check against eq. (2).

Storage: ``.npz`` (arrays ``x`` (N+1, n), ``u`` (N, m) and free-form ``meta`` JSON), and the
MATLAB files of the authors' group (``load_mat``), which also store the boxes their trajectory
was planned for; ``load_nominal_file`` compares those with the study's spec.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .arrays import finite_array
from .boxes import Box
from .errors import InputError, NominalTrajectoryError, ShapeError, SpecError
from .options import one_of
from .spec import ReachAvoidSpec
from .system import System

#: Relative tolerance on x~_{k+1} = f(x~_k, u~_k) (eq. 2): residual <= tol * (1 + |x~_{k+1}|).
DYNAMICS_TOL = 1e-9
#: Absolute tolerance on x~_0 in Xi and u~_k in U (data read from text or MATLAB files).
MEMBERSHIP_TOL = 1e-12
#: Relative tolerance on a bound a MATLAB file stores against the spec's: a and b agree if
#: |a - b| <= FILE_SPEC_RTOL * (1 + max(|a|, |b|)) (the files store pi/2 to 17 digits).
FILE_SPEC_RTOL = 1e-9
#: Values of a study's ``[nominal] spec_from_file``: compare the file's boxes with [spec]
#: ("check", the default), or run with [spec] whatever the file stores ("ignore").
SPEC_FROM_FILE = ("check", "ignore")


@dataclass(frozen=True, eq=False)
class NominalTrajectory:
    """States x (N+1, n) and inputs u (N, m); ``meta`` records how it was made (planner, seed)."""

    x: np.ndarray
    u: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        x = finite_array(self.x, "nominal states x~", (None, None))
        u = finite_array(self.u, "nominal inputs u~", (None, None))
        if x.shape[0] < 2:
            raise ShapeError(f"nominal states x~: need N >= 1 steps, got {x.shape[0]} states")
        if u.shape[0] != x.shape[0] - 1:
            raise ShapeError(
                f"nominal trajectory: {x.shape[0]} states need {x.shape[0] - 1} inputs, got {u.shape[0]}"
            )
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "u", u)

    @property
    def N(self) -> int:
        return int(self.u.shape[0])

    @property
    def n(self) -> int:
        return int(self.x.shape[1])

    @property
    def m(self) -> int:
        return int(self.u.shape[1])

    # -- eq. (2) -------------------------------------------------------------------------------
    def validate(self, system: System, spec: ReachAvoidSpec) -> None:
        """Check eq. (2); raise ``NominalTrajectoryError`` naming the first offending step."""
        if (self.n, self.m) != (system.n, system.m):
            raise ShapeError(
                f"nominal trajectory has n={self.n}, m={self.m}; the system n={system.n}, m={system.m}"
            )
        if (spec.n, spec.m) != (system.n, system.m):
            raise ShapeError(f"spec has n={spec.n}, m={spec.m}; the system n={system.n}, m={system.m}")
        x, u = self.x, self.u
        with np.errstate(invalid="ignore"):  # f undefined at a state (sqrt(-1)) gives NaN
            residual = np.abs(x[1:] - system.f(x[:-1], u)).max(axis=1)
        # written as "not <=" so that a NaN residual is a violation, not a pass
        bad = np.flatnonzero(~(residual <= DYNAMICS_TOL * (1.0 + np.abs(x[1:]).max(axis=1))))
        if bad.size:
            k = int(bad[0])
            raise NominalTrajectoryError(
                f"eq. (2): x~_{k + 1} != f(x~_{k}, u~_{k}) (residual {residual[k]:.3g})",
                step=k, condition="dynamics")
        ok_u = spec.inputs.contains(u, tol=MEMBERSHIP_TOL)
        if not np.all(ok_u):
            k = int(np.flatnonzero(~ok_u)[0])
            raise NominalTrajectoryError(f"eq. (2): u~_{k} = {u[k].tolist()} lies outside U = {spec.inputs}",
                                         step=k, condition="input")
        interior = spec.operating.contains_in_interior(x)
        if not np.all(interior):
            k = int(np.flatnonzero(~interior)[0])
            raise NominalTrajectoryError(
                f"eq. (2): x~_{k} = {x[k].tolist()} is not in the interior of Xo", step=k,
                condition="operating")
        for i, box in enumerate(spec.unsafe):
            hit = box.contains(x)
            if np.any(hit):
                k = int(np.flatnonzero(hit)[0])
                raise NominalTrajectoryError(f"eq. (2): x~_{k} lies in unsafe box {i + 1}", step=k,
                                             condition="unsafe")
        if not spec.initial.contains(x[0], tol=MEMBERSHIP_TOL):
            raise NominalTrajectoryError(f"eq. (2): x~_0 = {x[0].tolist()} is not in Xi = {spec.initial}",
                                         step=0, condition="initial")
        if not spec.target.contains_in_interior(x[-1]):
            raise NominalTrajectoryError(
                f"eq. (2): x~_{self.N} = {x[-1].tolist()} is not in the interior of Xt", step=self.N,
                condition="target")

    # -- files ---------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        # through a file handle: np.savez on a name appends ".npz", and load(path) then fails
        with open(Path(path), "wb") as fh:
            np.savez(fh, x=self.x, u=self.u, meta=np.array(json.dumps(self.meta)))

    @classmethod
    def load(cls, path: str | Path) -> "NominalTrajectory":
        """Read a ``.npz`` file (``save``) or a MATLAB file (``load_mat``, its boxes unread)."""
        path = Path(path)
        if path.suffix == ".mat":
            return load_mat(path)[0]
        _require_file(path, "cannot read a nominal trajectory from")
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"])) if "meta" in data else {}
                x, u = data["x"], data["u"]
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"cannot read a nominal trajectory from {path}: {exc}") from exc
        # outside the try: a NaN or a wrong shape keeps its own error type (NonFiniteError, ...)
        return cls(x, u, meta)


def load_mat(path: str | Path) -> tuple[NominalTrajectory, dict[str, Any]]:
    """Read a MATLAB trajectory file of the authors' group (``shared/external/README.md``).

    Returns the trajectory and the boxes it was planned for: ``operating``, ``target``,
    ``initial`` (a singleton at X0), ``inputs`` (Box) and ``unsafe`` (list of Box).
    """
    from scipy.io import loadmat
    from scipy.io.matlab import MatReadError

    path = Path(path)
    _require_file(path, "cannot read MATLAB file")
    try:
        d = loadmat(path)
    except (OSError, ValueError, MatReadError) as exc:
        raise InputError(f"cannot read MATLAB file {path}: {exc}") from exc
    missing = {"X", "Trajectory_input", "X0", "Xsl", "Xsu", "Xtl", "Xtu", "XulArray", "XuuArray",
               "Ul", "Uu"} - set(d)
    if missing:
        raise InputError(f"{path}: missing variables {sorted(missing)}")
    col = lambda key: np.asarray(d[key], dtype=float).ravel()  # noqa: E731
    traj = NominalTrajectory(np.asarray(d["X"], float).T, np.asarray(d["Trajectory_input"], float).T,
                             {"source": str(path.name)})
    lows, highs = np.asarray(d["XulArray"], float), np.asarray(d["XuuArray"], float)
    boxes = {
        "operating": Box(col("Xsl"), col("Xsu"), name="Xo"),
        "target": Box(col("Xtl"), col("Xtu"), name="Xt"),
        "initial": Box(col("X0"), col("X0"), name="Xi"),
        "inputs": Box(col("Ul"), col("Uu"), name="U"),
        "unsafe": [Box(lows[:, j], highs[:, j], name=f"Xu{j + 1}") for j in range(lows.shape[1])],
    }
    return traj, boxes


def _require_file(path: Path, doing: str) -> None:
    """``InputError`` "<doing> <absolute path>: the file does not exist" if it does not."""
    if not path.exists():
        raise InputError(f"{doing} {path.resolve()}: the file does not exist")


def _bound_differences(label: str, which: str, file: np.ndarray, spec: np.ndarray) -> list[str]:
    """One line per coordinate where the file's and the spec's bound differ (``FILE_SPEC_RTOL``)."""
    gap = np.abs(file - spec)
    bad = np.flatnonzero(gap > FILE_SPEC_RTOL * (1.0 + np.maximum(np.abs(file), np.abs(spec))))
    return [f"{label}: {which} bound of coordinate {i + 1} is {float(file[i])!r} in the file and "
            f"{float(spec[i])!r} in the spec (differs by {gap[i]:.3g})" for i in bad]


def _box_differences(label: str, file: Box, spec: Box) -> list[str]:
    """The differing bounds of one box (or its dimension, if that differs)."""
    if file.dim != spec.dim:
        return [f"{label}: {file.dim} coordinates in the file, {spec.dim} in the spec"]
    return (_bound_differences(label, "lower", file.lo, spec.lo)
            + _bound_differences(label, "upper", file.hi, spec.hi))


def spec_differences(boxes: dict[str, Any], spec: ReachAvoidSpec) -> list[str]:
    """Where the boxes of a MATLAB file (``load_mat``) and ``spec`` differ: one line per box
    and bound, naming the coordinate, both values and the gap; empty if they agree. Unsafe
    boxes are compared in order; W is not stored in the files."""
    lines = []
    for key, label in (("operating", "Xo (operating)"), ("target", "Xt (target)"),
                       ("initial", "Xi (initial, the file's X0)"), ("inputs", "U (inputs)")):
        lines += _box_differences(label, boxes[key], getattr(spec, key))
    file_unsafe, spec_unsafe = boxes["unsafe"], spec.unsafe
    if len(file_unsafe) != len(spec_unsafe):
        lines.append(f"unsafe boxes: {len(file_unsafe)} in the file, {len(spec_unsafe)} in the spec")
    for j, (a, b) in enumerate(zip(file_unsafe, spec_unsafe)):
        lines += _box_differences(f"unsafe box {j + 1}", a, b)
    return lines


def load_nominal_file(path: str | Path, spec: ReachAvoidSpec, *,
                      spec_from_file: str = "check") -> NominalTrajectory:
    """A study's nominal trajectory from its file. A MATLAB file's own boxes (Xo, Xt, X0, U,
    the unsafe boxes) must agree with ``spec`` to ``FILE_SPEC_RTOL``, else ``SpecError``
    naming each difference; ``spec_from_file="ignore"`` (the study file's
    ``[nominal] spec_from_file = "ignore"``) runs with ``spec`` regardless. A ``.npz`` file
    stores no boxes."""
    one_of("[nominal] spec_from_file", spec_from_file, SPEC_FROM_FILE)
    path = Path(path)
    if path.suffix != ".mat":
        return NominalTrajectory.load(path)
    traj, boxes = load_mat(path)
    differences = spec_differences(boxes, spec) if spec_from_file == "check" else []
    if differences:
        raise SpecError(
            f"the spec disagrees with the boxes stored in {path.resolve()} (relative tolerance "
            f"{FILE_SPEC_RTOL:g}):\n  " + "\n  ".join(differences)
            + '\nmake [spec] match the file, or set [nominal] spec_from_file = "ignore" to run '
              "with [spec] as it is")
    return traj
