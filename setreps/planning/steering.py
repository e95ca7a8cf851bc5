"""Steering laws for ``kinodynamic_rrt``: how the tree grows towards a sample.

A steering law is a plug-in: a subclass of ``SteeringLaw`` with a ``name``, an ``Options``
dataclass (its keys in ``[nominal.planner_options]``), the coordinates it samples and compares
(``sample_dims``) and ``extend(tree, sample, max_steps, rng)``, which returns a parent node and
states x_1..x_L with inputs u_0..u_{L-1} satisfying x_{j+1} = f(x_j, u_j) (x_0 the parent's
state), every input in the deflated U. The RRT keeps the free prefix; the final path is
replayed through f, so eq. (2) holds to machine precision whatever the law does internally.

Two laws ship:

* ``random_input``: the open-loop scheme of the authors' Dubins planner
  (docs/operators.md#planners): one input sampled uniformly in the deflated U is applied from
  *every* node at once (batched f), the free successor nearest to the sample in the max norm is
  kept and the same input is held for up to ``max_steps`` steps.
* ``planar_quadrotor``: closed-loop steering for the planar quadrotor of eq. (17)
  (docs/operators.md#planners): from the node nearest in position, track a quintic
  (minimum-jerk) position reference towards the sample with a differential-flatness law
  (thrust direction from the commanded acceleration, PD on attitude) and record the inputs
  actually applied, clipped to the deflated U. Its model parameters (tau, g, m, l/J) are
  identified from ``System`` and checked against eq. (17), not written down a second time.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..errors import ModelError, StudyFileError
from ..spec import ReachAvoidSpec
from ..system import System
from .rrt import Extension, PlanningRegion, Tree

#: Relative tolerance when checking a System against the planar-quadrotor model of eq. (17).
MODEL_MATCH_TOL = 1e-9
#: Number of random points of Xo x U at which that check is made.
MODEL_MATCH_POINTS = 64
#: A sample closer than this (in position) to its nearest node is skipped.
MIN_STEER_DISTANCE = 1e-6


def _check_positive(options: Any, *keys: str) -> None:
    for key in keys:
        value = getattr(options, key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise StudyFileError(f"planner option {key} must be a number > 0, got {value!r}")


class SteeringLaw(ABC):
    """Interface of a steering law (see the module docstring)."""

    #: the name selecting the law (``steering = "..."`` in ``[nominal.planner_options]``)
    name: ClassVar[str]
    #: coordinates sampled and compared in the max norm; None = all
    sample_dims: tuple[int, ...] | None = None

    @dataclass(frozen=True)
    class Options:
        """The law's options (none by default)."""

    def __init__(self, system: System, spec: ReachAvoidSpec, region: PlanningRegion,
                 options: "SteeringLaw.Options") -> None:
        self.system = system
        self.spec = spec
        self.region = region
        self.options = options

    def root_aux(self, x0: np.ndarray) -> np.ndarray:
        """The law's per-node data at the root (none by default)."""
        return np.empty(0)

    @abstractmethod
    def extend(self, tree: Tree, sample: np.ndarray, max_steps: int,
               rng: np.random.Generator) -> Extension | None:
        """Grow towards ``sample`` (in ``sample_dims`` coordinates) by at most ``max_steps``
        steps; None if no extension is possible."""


class RandomInputSteering(SteeringLaw):
    """Open-loop steering of the authors' Dubins RRT (docs/operators.md#planners): one random
    input from all nodes, the successor nearest to the sample in max norm, then hold the input."""

    name = "random_input"

    def extend(self, tree: Tree, sample: np.ndarray, max_steps: int,
               rng: np.random.Generator) -> Extension | None:
        u = rng.uniform(self.region.inputs.lo, self.region.inputs.hi)
        succ = self.system.f(tree.x, u)
        free = self.region.is_free(succ)
        if not free.any():
            return None
        dist = np.where(free, np.abs(succ - sample).max(axis=1), np.inf)
        parent = int(np.argmin(dist))
        xs = [succ[parent]]
        while len(xs) < max_steps and not self.region.in_target(xs[-1]):
            nxt = self.system.f(xs[-1], u)
            if not self.region.is_free(nxt):
                break
            xs.append(nxt)
        states = np.array(xs)
        return Extension(parent, states, np.broadcast_to(u, (states.shape[0], u.size)))


# ---------------------------------------------------------------------------------------------
# Planar quadrotor, eq. (17)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class QuadrotorModel:
    """Parameters of eq. (17): sampling time tau, gravity g, mass m and kappa = l / J."""

    tau: float
    g: float
    mass: float
    kappa: float

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The model of eq. (17) (with the last row updating x6), batched."""
        x1, x2, x3, x4, x5, x6 = np.moveaxis(np.asarray(x, dtype=float), -1, 0)
        u1, u2 = np.moveaxis(np.asarray(u, dtype=float), -1, 0)
        s, c = np.sin(x3), np.cos(x3)
        t = self.tau
        return np.stack([x1 + t * (x4 * c - x5 * s), x2 + t * (x4 * s + x5 * c), x3 + t * x6,
                         x4 + t * (x5 * x6 - self.g * s),
                         x5 + t * (-x4 * x6 - self.g * c + (u1 + u2) / self.mass),
                         x6 + t * self.kappa * (u1 - u2)], axis=-1)


def identify_planar_quadrotor(system: System, spec: ReachAvoidSpec) -> QuadrotorModel:
    """Read tau, g, m and l/J off ``system`` (f and its Jacobians at the origin) and check that
    ``system.f`` is eq. (17) with them at random points of Xo x U; ``ModelError`` otherwise."""
    if (system.n, system.m) != (6, 2):
        raise ModelError(f"planar_quadrotor steering needs n = 6, m = 2; {system.name} has "
                         f"n = {system.n}, m = {system.m}")
    zx, zu = np.zeros(6), np.zeros(2)
    a, b = system.jacobians(zx, zu)
    tau = float(a[0, 3])
    if not tau > 0:
        raise ModelError(f"{system.name}: d f1 / d x4 at the origin is {tau}, not a sampling "
                         "time > 0")
    model = QuadrotorModel(tau=tau, g=float(-system.f(zx, zu)[4] / tau), mass=float(tau / b[4, 0]),
                           kappa=float(b[5, 0] / tau))
    rng = np.random.default_rng(0)  # a fixed check, independent of the planner's seed
    xs = spec.operating.sample(rng, MODEL_MATCH_POINTS)
    us = spec.inputs.sample(rng, MODEL_MATCH_POINTS)
    ref, got = model.f(xs, us), system.f(xs, us)
    err = np.abs(ref - got).max()
    if not err <= MODEL_MATCH_TOL * (1.0 + np.abs(ref).max()):
        raise ModelError(
            f"{system.name} is not the planar quadrotor of eq. (17) (identified {model}; largest "
            f"mismatch {err:.3g}): the planar_quadrotor steering law does not apply")
    return model


def quintic(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, p1: np.ndarray, v1: np.ndarray,
            duration: float) -> np.ndarray:
    """Coefficients c (6, d) of the quintic p(t) = sum_i c_i t^i with p, p', p'' equal to
    (p0, v0, a0) at t = 0 and (p1, v1, 0) at t = duration (minimum jerk between those states)."""
    t = duration
    dp = p1 - p0
    c3 = (20 * dp - (8 * v1 + 12 * v0) * t - 3 * a0 * t**2) / (2 * t**3)
    c4 = (-30 * dp + (14 * v1 + 16 * v0) * t + 3 * a0 * t**2) / (2 * t**4)
    c5 = (12 * dp - 6 * (v1 + v0) * t - a0 * t**2) / (2 * t**5)
    return np.array([p0, v0, a0 / 2, c3, c4, c5])


def eval_quintic(coef: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity and acceleration of ``quintic`` coefficients at times t (T,): (T, d)
    each."""
    powers = t[:, None] ** np.arange(6)
    pos = powers @ coef
    vel = powers[:, :5] @ (coef[1:] * np.arange(1, 6)[:, None])
    acc = powers[:, :4] @ (coef[2:] * np.array([2.0, 6.0, 12.0, 20.0])[:, None])
    return pos, vel, acc


class PlanarQuadrotorSteering(SteeringLaw):
    """Closed-loop steering for eq. (17) by differential flatness (docs/operators.md#planners).

    The flat output is the position p = (x1, x2); the world velocity is v = R(x3) (x4, x5) and
    eq. (17) gives p'' = (-sin x3, cos x3) T / m - (0, g) with T = u1 + u2. Each node stores the
    state (p_r, v_r, a_r) of the position reference it was tracking (``aux``; at the root the
    vehicle's own position at rest). Towards a sample p_s from the node nearest in position, a
    quintic reference runs from (p_r, v_r, a_r) to p_r + min(|p_s - p_r|, speed * max_steps *
    tau) in the direction of p_s, arriving with velocity ``speed`` in that direction, in
    duration distance / speed (at least ``min_steps`` steps). The reference is thus C^2 across
    extensions and the applied inputs are continuous along a path. Each step applies
    ``a = a_r + kd (v_r - v) + kp (p_r - p)``, ``T = m |a + (0, g)|``,
    ``theta_d = atan2(-a_1, a_2 + g)``, ``u1 - u2 = (ka (theta_d - x3) - kw x6) / kappa`` with
    kappa = l / J, ``u1 + u2 = T``, clipped to the deflated U.
    """

    name = "planar_quadrotor"
    sample_dims = (0, 1)

    @dataclass(frozen=True)
    class Options(SteeringLaw.Options):
        """speed: cruise speed of the reference (m/s; sets N). kp, kd: position PD gains
        (1/s^2, 1/s). ka, kw: attitude PD gains (1/s^2, 1/s). min_steps: shortest extension."""

        speed: float = 0.25
        kp: float = 4.0
        kd: float = 4.0
        ka: float = 400.0
        kw: float = 40.0
        min_steps: int = 10

    options: "PlanarQuadrotorSteering.Options"

    def __init__(self, system: System, spec: ReachAvoidSpec, region: PlanningRegion,
                 options: "PlanarQuadrotorSteering.Options") -> None:
        super().__init__(system, spec, region, options)
        _check_positive(options, "speed", "kp", "kd", "ka", "kw", "min_steps")
        self.model = identify_planar_quadrotor(system, spec)

    def root_aux(self, x0: np.ndarray) -> np.ndarray:
        """Reference (p, v, a) at the root: x0's position, world velocity, zero acceleration."""
        s, c = math.sin(x0[2]), math.cos(x0[2])
        return np.array([x0[0], x0[1], x0[3] * c - x0[4] * s, x0[3] * s + x0[4] * c, 0.0, 0.0])

    def control(self, x: np.ndarray, p_ref: np.ndarray, v_ref: np.ndarray,
                a_ref: np.ndarray) -> np.ndarray:
        """The flatness + PD law at state x for a reference (p, v, a); clipped to deflated U."""
        mdl, opt = self.model, self.options
        s, c = math.sin(x[2]), math.cos(x[2])
        vel = np.array([x[3] * c - x[4] * s, x[3] * s + x[4] * c])
        a = a_ref + opt.kd * (v_ref - vel) + opt.kp * (p_ref - x[:2])
        thrust = mdl.mass * math.hypot(a[0], a[1] + mdl.g)
        theta_d = math.atan2(-a[0], a[1] + mdl.g)
        diff = (opt.ka * (theta_d - x[2]) - opt.kw * x[5]) / mdl.kappa
        u = np.array([(thrust + diff) / 2, (thrust - diff) / 2])
        return np.clip(u, self.region.inputs.lo, self.region.inputs.hi)

    def track(self, x0: np.ndarray, p_ref: np.ndarray, v_ref: np.ndarray,
              a_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Simulate ``System.f`` from x0 under ``control`` along a sampled reference ((L, 2)
        each), stopping after the first state outside the planning region; returns the states
        x_1..x_L' and the applied inputs u_0..u_{L'-1}."""
        steps = p_ref.shape[0]
        xs = np.empty((steps, x0.size))
        us = np.empty((steps, 2))
        x = x0
        for j in range(steps):
            us[j] = self.control(x, p_ref[j], v_ref[j], a_ref[j])
            x = self.system.f(x, us[j])
            xs[j] = x
            if not self.region.is_free(x):
                return xs[: j + 1], us[: j + 1]
        return xs, us

    def extend(self, tree: Tree, sample: np.ndarray, max_steps: int,
               rng: np.random.Generator) -> Extension | None:
        opt, tau = self.options, self.model.tau
        parent = int(np.argmin(np.abs(tree.x[:, :2] - sample).max(axis=1)))
        ref = tree.aux[parent]
        p0, v0, a0 = ref[:2], ref[2:4], ref[4:]
        delta = sample - p0
        dist = float(np.hypot(*delta))
        if dist < MIN_STEER_DISTANCE:
            return None
        step = min(dist, opt.speed * max_steps * tau)
        steps = int(min(max_steps, max(opt.min_steps, math.ceil(step / (opt.speed * tau)))))
        direction = delta / dist
        coef = quintic(p0, v0, a0, p0 + step * direction, opt.speed * direction, steps * tau)
        pos, vel, acc = eval_quintic(coef, tau * np.arange(steps + 1))
        xs, us = self.track(tree.x[parent], pos[:-1], vel[:-1], acc[:-1])
        aux = np.hstack([pos[1:], vel[1:], acc[1:]])[: xs.shape[0]]
        return Extension(parent, xs, us, aux)


#: steering laws by name
STEERING_LAWS: dict[str, type[SteeringLaw]] = {
    RandomInputSteering.name: RandomInputSteering,
    PlanarQuadrotorSteering.name: PlanarQuadrotorSteering,
}
