"""Reading a run back for the certificate: what ``setreps run`` wrote (summary.json,
sets.npz), with its study and backend rebuilt and checked to belong together, and the run's
controller rebuilt from the loaded sets."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..backend import SetBackend
from ..boxes import Box
from ..errors import InputError, ShapeError, StudyFileError
from ..studyfile import Study, load_study
from ..trajectory import NominalTrajectory

#: The nominal trajectory stored in sets.npz must equal the study's to this relative precision.
MATCH_TOL = 1e-12


@dataclass
class LoadedRun:
    """What ``setreps run`` wrote, with the study and backend rebuilt from it."""

    run_dir: Path
    summary: dict[str, Any]
    study: Study
    backend: SetBackend
    traj: NominalTrajectory
    sets: list[Any]
    rx: np.ndarray  # (N, n) radii of T_x,k chosen by Algorithm 1
    ru: np.ndarray  # (N, m) radii of T_u,k
    w_bar: np.ndarray  # (N, n) radii of W(T_x,k, T_u,k) (only the controller uses them)

    @property
    def N(self) -> int:
        return len(self.sets) - 1

    def state_box(self, k: int) -> Box:
        return Box.from_center_radius(self.traj.x[k], self.rx[k], name=f"T_x,{k}")

    def input_box(self, k: int) -> Box:
        return Box.from_center_radius(self.traj.u[k], self.ru[k], name=f"T_u,{k}")


def load_run(run_dir: str | Path) -> LoadedRun:
    """Read RUN_DIR/summary.json and RUN_DIR/sets.npz, rebuild study and backend, and check
    that they belong together. Bad input raises an ``InputError`` naming the cause."""
    from ..registry import get_backend
    from ..run import load_nominal, load_sets

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError(f"certify: {run_dir} is not a folder written by `setreps run`")
    summary_path, sets_path = run_dir / "summary.json", run_dir / "sets.npz"
    if not summary_path.is_file():
        raise InputError(f"certify: {run_dir} has no summary.json (not a `setreps run` output folder)")
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"certify: cannot read {summary_path}: {exc}") from exc
    if not isinstance(summary, dict):
        raise InputError(f"certify: {summary_path} does not hold a JSON object")
    if summary.get("error"):
        raise InputError(f"certify: the run in {run_dir} stopped with an error ({summary['error']}); "
                         "there is no chain to certify")
    for key in ("study_path", "backend", "backend_params"):
        if summary.get(key) is None:
            raise InputError(f"certify: {summary_path} has no {key!r}")
    if not sets_path.is_file():
        raise InputError(f"certify: {run_dir} has no sets.npz (the run wrote no chain)")
    study = load_study(summary["study_path"])
    if "study" in summary and summary["study"] != study.name:
        raise StudyFileError(f"certify: {run_dir} is a run of study {summary['study']!r}, but "
                             f"{summary['study_path']} is study {study.name!r}")
    if not isinstance(summary["backend_params"], dict):
        raise InputError(f"certify: backend_params in {summary_path} is not a table")
    backend = get_backend(summary["backend"], **summary["backend_params"])
    try:
        with np.load(sets_path, allow_pickle=False) as data:
            arrays = {key: np.asarray(data[key]) for key in data.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"certify: cannot read {sets_path}: {exc}") from exc
    for key in ("backend", "N", "rx", "ru", "w_bar", "x_nominal", "u_nominal"):
        if key not in arrays:
            raise ShapeError(f"certify: {sets_path} has no array {key!r}")
    if str(arrays["backend"]) != backend.name:
        raise InputError(f"certify: {sets_path} holds sets of backend {str(arrays['backend'])!r}, "
                         f"summary.json names {backend.name!r}")
    traj = load_nominal(study)
    N, n, m = traj.N, traj.n, traj.m
    if int(arrays["N"]) != N:
        raise StudyFileError(f"certify: {sets_path} has N = {int(arrays['N'])} steps, the nominal "
                             f"trajectory of study {study.name!r} has N = {N}")
    for key, ref in (("x_nominal", traj.x), ("u_nominal", traj.u)):
        got = arrays[key]
        if got.shape != ref.shape or not np.allclose(got, ref, rtol=MATCH_TOL, atol=MATCH_TOL):
            raise StudyFileError(f"certify: {key} in {sets_path} is not the nominal trajectory of "
                                 f"study {study.name!r} ({summary['study_path']})")
    for key, width in (("rx", n), ("ru", m), ("w_bar", n)):
        a = arrays[key]
        if a.shape != (N, width):
            raise ShapeError(f"certify: {key} in {sets_path} has shape {a.shape}, expected {(N, width)}")
        if not np.all(np.isfinite(a)) or (a < 0).any():
            raise InputError(f"certify: {key} in {sets_path} holds negative or non-finite radii")
    try:
        sets = load_sets(backend, sets_path)
    except KeyError as exc:
        raise ShapeError(f"certify: {sets_path} lacks the arrays of a set: {exc}") from None
    return LoadedRun(run_dir, summary, study, backend, traj, sets,
                     arrays["rx"].astype(float), arrays["ru"].astype(float), arrays["w_bar"].astype(float))


def run_controller(run: LoadedRun):
    """The run's controller (eq. 15 or the relaxation of its study), rebuilt from the loaded
    sets: a ``BackwardResult`` with the saved boxes, whose targets phi_k = Lambda_{k+1} minus
    W(T_x,k, T_u,k) are re-derived on demand with the backend's difference, as the recursion's
    last evaluation did (``ControllerTargets``). Each is checked non-empty here first."""
    from ..controller import TrackingController
    from ..problem import prepare_problem
    from ..recursion import BackwardResult, ControllerTargets, StepRecord

    study, be = run.study, run.backend
    problem = prepare_problem(study.system, study.spec, run.traj, float(study.backward["alpha"]))
    sets = list(run.sets)
    steps = [StepRecord(k=k, candidate=-1, candidates_evaluated=0, rx=run.rx[k], ru=run.ru[k],
                        w_bar=run.w_bar[k], size=float("nan"), complexity={}, complexity_unreduced={},
                        seconds=0.0, final=be.refines_final) for k in range(run.N)]
    for k, rec in enumerate(steps):
        if be.difference(sets[k + 1])(rec.w_bar, final=rec.final) is None:
            raise InputError(f"certify: Lambda_{k + 1} minus W(T_x,{k}, T_u,{k}) is empty; the saved "
                             "chain cannot come from Theorem 8")
    result = BackwardResult(be, problem, sets, ControllerTargets(be, sets, steps), steps, 0.0,
                            {"loaded_from": str(run.run_dir)})
    ctl = study.controller
    return TrackingController(result, ctl["relaxation"], ctl["objective"], ctl["input_set"])
