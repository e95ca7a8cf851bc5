"""Nominal trajectories {x~_k}_{k=0..N}, {u~_k}_{k=0..N-1} and their check against eq. (2).

Storage: ``.npz`` (arrays ``x`` (N+1, n), ``u`` (N, m) and free-form ``meta`` JSON), and the
MATLAB files of the authors' group (``load_mat``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .arrays import finite_array
from .boxes import Box
from .errors import InputError, NominalTrajectoryError, ShapeError
from .spec import ReachAvoidSpec
from .system import System

#: Relative tolerance on x~_{k+1} = f(x~_k, u~_k) (eq. 2): residual <= tol * (1 + |x~_{k+1}|).
DYNAMICS_TOL = 1e-9
#: Absolute tolerance on x~_0 in Xi and u~_k in U (data read from text or MATLAB files).
MEMBERSHIP_TOL = 1e-12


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
        path = Path(path)
        if path.suffix == ".mat":
            return load_mat(path)[0]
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
