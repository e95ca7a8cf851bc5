"""Nominal trajectory planning: ``plan_nominal`` (Section V of the paper).

The paper makes x~_0..x~_N, u~_0..u~_{N-1} with "a sampling-based planning approach with
steering" (LaValle and Kuffner 2001) against deflated safe and target sets and inflated unsafe
sets, so that eq. (2) holds. ``plan_nominal`` runs the seeded kinodynamic RRT of
``setreps.planning.rrt`` with a steering law of ``setreps.planning.steering``, replays the inputs
through f, checks eq. (2) (``NominalTrajectory.validate``) and records how the trajectory was
made in ``meta``.

Planners (``[nominal] planner = ...``):

``"rrt"``
    open-loop random-input steering (the authors' Dubins scheme, docs/operators.md#planners).
``"closed_loop_rrt"``
    closed-loop steering by a tracking law (option ``steering``, default
    ``"planar_quadrotor"``: eq. (17), docs/operators.md#planners).
``"trajopt"``
    trajectory optimization of the nominal with CasADi and IPOPT on the symbolic f, for any
    system (``setreps.planning.trajopt``).

Options (``[nominal.planner_options]``): for the RRT planners those of ``RRTOptions``
(max_nodes, extend_steps, goal_bias, goal_switch, state_margin, input_margin, progress) and,
for ``closed_loop_rrt``, ``steering`` and the chosen law's ``Options`` (planar_quadrotor:
speed, kp, kd, ka, kw, min_steps); for ``trajopt`` those of ``TrajOptOptions`` (steps, speed,
state_margin, input_margin, target_margin, u_ref, smoothness, restarts, grid, max_iter, tol,
max_seconds).
Any other key is a ``StudyFileError`` naming it.
"""

from __future__ import annotations

import dataclasses
from importlib.metadata import PackageNotFoundError, version
from typing import Any, Iterable

import numpy as np

from ..errors import NominalTrajectoryError, PlanningError, StudyFileError
from ..spec import ReachAvoidSpec
from ..system import System
from ..trajectory import NominalTrajectory
from .rrt import PlanningRegion, RRTOptions, kinodynamic_rrt
from .steering import STEERING_LAWS, SteeringLaw
from .trajopt import TrajOptOptions, trajopt, trajopt_region

__all__ = ["KNOWN_PLANNERS", "PLANNERS", "PlanningRegion", "RRTOptions", "STEERING_LAWS",
           "SteeringLaw", "TrajOptOptions", "plan_nominal", "planner_defaults", "seed_search"]

#: planner name -> (default steering law, default RRT options for that planner)
PLANNERS: dict[str, tuple[str, dict[str, Any]]] = {
    # the authors' scheme: N_iter = 300, N_ext = 40 (docs/operators.md#planners)
    "rrt": ("random_input", {"max_nodes": 12300, "extend_steps": 41, "goal_switch": 0.75}),
    "closed_loop_rrt": ("planar_quadrotor", {"max_nodes": 30000, "extend_steps": 100,
                                             "goal_bias": 0.2, "goal_switch": 1.0}),
}
#: the planner without a steering law (``setreps.planning.trajopt``)
TRAJOPT = "trajopt"
#: every planner name ``plan_nominal`` accepts
KNOWN_PLANNERS: tuple[str, ...] = tuple(sorted([*PLANNERS, TRAJOPT]))


def _setreps_version() -> str:
    try:
        return version("setreps")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "unknown"


def _versions() -> dict[str, str]:
    return {"setreps_version": _setreps_version(), "numpy_version": np.__version__}


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (tuple, list)):
        return [_jsonable(v) for v in value]
    return value


def planner_defaults(planner: str) -> dict[str, Any]:
    """All options of ``planner`` with their defaults (for documentation and ``setreps plan``)."""
    if planner == TRAJOPT:
        return {f.name: f.default for f in dataclasses.fields(TrajOptOptions)}
    if planner not in PLANNERS:
        raise StudyFileError(f"unknown planner {planner!r}; known: {list(KNOWN_PLANNERS)}")
    steering, rrt_defaults = PLANNERS[planner]
    out = {f.name: f.default for f in dataclasses.fields(RRTOptions)}
    out.update(rrt_defaults)
    if planner != "rrt":
        out["steering"] = steering
    out.update({f.name: f.default for f in dataclasses.fields(STEERING_LAWS[steering].Options)})
    return out


def plan_nominal(system: System, spec: ReachAvoidSpec, planner: str, seed: int,
                 **options: Any) -> NominalTrajectory:
    """Plan a nominal trajectory satisfying eq. (2) with the seeded kinodynamic RRT or with
    trajectory optimization.

    Parameters
    ----------
    system, spec:
        f of eq. (1) and the reach-avoid sets of Section III.
    planner:
        ``"rrt"``, ``"closed_loop_rrt"`` or ``"trajopt"`` (module docstring).
    seed:
        seeds ``numpy.random.default_rng``; the same seed gives the same trajectory.
    options:
        planner options (module docstring); unknown ones raise ``StudyFileError``.

    Returns a ``NominalTrajectory`` whose ``meta`` records planner, seed, all options (margins
    resolved), N and the setreps and numpy versions; for the RRTs also the steering law, nodes
    and iterations, for trajopt the IPOPT status and iterations, the replay used and seconds.
    Raises ``PlanningError`` when no trajectory is found (never a partial trajectory).
    """
    if planner not in KNOWN_PLANNERS:
        raise StudyFileError(f"unknown planner {planner!r}; known: {list(KNOWN_PLANNERS)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise StudyFileError(f"planner seed must be an integer >= 0, got {seed!r}")
    if planner == TRAJOPT:
        return _plan_trajopt(system, spec, int(seed), options)
    default_law, rrt_defaults = PLANNERS[planner]
    opts = dict(options)
    law_name = opts.pop("steering", default_law) if planner != "rrt" else default_law
    if law_name not in STEERING_LAWS or (planner != "rrt" and law_name == "random_input"):
        known = sorted(k for k in STEERING_LAWS if k != "random_input")
        raise StudyFileError(f"planner option steering: unknown closed-loop steering law "
                             f"{law_name!r}; known: {known}")
    law_cls = STEERING_LAWS[law_name]
    rrt_keys = {f.name for f in dataclasses.fields(RRTOptions)}
    law_keys = {f.name for f in dataclasses.fields(law_cls.Options)}
    for key in opts:
        if key not in rrt_keys | law_keys:
            known = sorted(rrt_keys | law_keys | ({"steering"} if planner != "rrt" else set()))
            raise StudyFileError(f"unknown planner option {key!r} for planner {planner!r}; "
                                 f"known: {known}")
    rrt_options = RRTOptions(**{**rrt_defaults, **{k: v for k, v in opts.items() if k in rrt_keys}})
    law_options = law_cls.Options(**{k: v for k, v in opts.items() if k in law_keys})
    region = PlanningRegion.from_spec(spec, rrt_options.state_margin, rrt_options.input_margin)
    law = law_cls(system, spec, region, law_options)
    rng = np.random.default_rng(int(seed))
    result = kinodynamic_rrt(system, spec, law, region, rrt_options, rng)
    resolved = {**dataclasses.asdict(rrt_options), **dataclasses.asdict(law_options),
                "state_margin": region.state_margin, "input_margin": region.input_margin}
    resolved.pop("progress")
    meta = {
        "planner": planner, "steering": law_name, "seed": int(seed),
        "options": {k: _jsonable(v) for k, v in resolved.items()},
        "N": int(result.u.shape[0]), "nodes": result.nodes, "iterations": result.iterations,
        "system": system.name, **_versions(),
    }
    return _validated(NominalTrajectory(result.x, result.u, meta), system, spec, planner)


def _validated(traj: NominalTrajectory, system: System, spec: ReachAvoidSpec,
               planner: str) -> NominalTrajectory:
    """``traj`` if it satisfies eq. (2), else ``PlanningError``."""
    try:
        traj.validate(system, spec)
    except NominalTrajectoryError as exc:
        raise PlanningError(f"{planner}: the planned trajectory fails eq. (2): {exc}") from exc
    return traj


def _plan_trajopt(system: System, spec: ReachAvoidSpec, seed: int,
                  options: dict[str, Any]) -> NominalTrajectory:
    """The ``"trajopt"`` branch of ``plan_nominal``."""
    import casadi

    known = [f.name for f in dataclasses.fields(TrajOptOptions)]
    for key in options:
        if key not in known:
            raise StudyFileError(f"unknown planner option {key!r} for planner {TRAJOPT!r}; "
                                 f"known: {sorted(known)}")
    opts = TrajOptOptions(**options)
    region = trajopt_region(spec, opts)
    result = trajopt(system, spec, region, opts, seed)
    resolved = {**dataclasses.asdict(opts), "state_margin": region.state_margin,
                "input_margin": region.input_margin,
                "target_margin": (region.target.lo - spec.target.lo)}
    meta = {
        "planner": TRAJOPT, "seed": seed, "options": {k: _jsonable(v) for k, v in resolved.items()},
        **result.info, "system": system.name, **_versions(),
        "casadi_version": casadi.__version__,  # type: ignore[attr-defined]  # casadi's stubs omit __version__
    }
    return _validated(NominalTrajectory(result.x, result.u, meta), system, spec, TRAJOPT)


def seed_search(system: System, spec: ReachAvoidSpec, planner: str, seeds: Iterable[int],
                target_steps: int, **options: Any) -> tuple[int, NominalTrajectory]:
    """Plan with each seed in turn and return (seed, trajectory) whose N is closest to
    ``target_steps`` (the earlier seed on ties); seeds whose search fails are skipped.

    This is how the committed trajectories were chosen: the paper reports N = 260 (Dubins) and
    N = 1190 (quadrotor) for its planner. Raises ``PlanningError`` if every seed fails.
    """
    best: tuple[int, NominalTrajectory] | None = None
    tried = []
    for seed in seeds:
        tried.append(int(seed))
        try:
            traj = plan_nominal(system, spec, planner, seed, **options)
        except PlanningError:
            continue
        if best is None or abs(traj.N - target_steps) < abs(best[1].N - target_steps):
            best = (int(seed), traj)
    if best is None:
        raise PlanningError(f"seed_search: {planner} found no trajectory for any of the seeds {tried}")
    return best
