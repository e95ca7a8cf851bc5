"""A seeded kinodynamic RRT (LaValle and Kuffner 2001) with a pluggable steering law.

Section V of the paper makes its nominal trajectories "using a sampling-based planning approach
with steering", planning against *deflated* safe and target sets and *inflated* unsafe sets so
that the result satisfies eq. (2) with margin. ``kinodynamic_rrt`` is that planner, generic in
the system: how the tree is extended towards a sample (open-loop random inputs, a closed-loop
tracking law, ...) is a ``SteeringLaw`` (``setreps.planning.steering``).

One iteration: draw a sample (in the deflated target with the goal-bias probability, or once
the tree holds ``goal_switch * max_nodes`` nodes; otherwise in Xo), ask the steering law for an
extension (a parent node and a sequence of states and inputs obeying x_{j+1} = f(x_j, u_j)),
keep its longest prefix with states inside the planning region and inputs in the deflated U,
add every state of that prefix as a node, and stop at the first node inside the deflated
target. The path is read off by parent pointers and replayed through ``System.f``.

Determinism: all randomness comes from one ``numpy.random.Generator``; every choice among nodes
is an ``argmin`` (first minimiser), nothing iterates over a set or a dict of nodes, and no
result depends on parallelism. The same seed gives the same trajectory on the same numpy;
across platforms, last-bit differences of libm's sin/cos could in principle flip a decision
at a safety boundary, which is why the studies use the committed trajectories.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..boxes import Box
from ..errors import PlanningError, StudyFileError
from ..expressions import parse_expression
from ..spec import ReachAvoidSpec
from ..system import System

if TYPE_CHECKING:  # pragma: no cover
    from .steering import SteeringLaw

#: Replaying the recorded inputs through f must reproduce the tree's states to this absolute
#: tolerance (a larger gap means a steering law returned states that f does not produce).
REPLAY_TOL = 1e-9


# ---------------------------------------------------------------------------------------------
# The planning region: deflated Xo and Xt, inflated Xu, deflated U
# ---------------------------------------------------------------------------------------------


def _deflate(box: Box, margin: np.ndarray, label: str, option: str) -> Box:
    lo, hi = box.lo + margin, box.hi - margin
    if np.any(lo >= hi):
        i = int(np.flatnonzero(lo >= hi)[0])
        raise StudyFileError(
            f"planner option {option}: deflating {label} = {box} by {margin.tolist()} leaves "
            f"nothing in coordinate {i + 1}")
    return Box(lo, hi, name=f"deflated {label}")


def _number(value: object, option: str) -> float:
    """A number, or a constant expression string such as ``"pi/10"`` (whitelist parser)."""
    if isinstance(value, str):
        expr = parse_expression(value, {}, where=f"planner option {option}")
        if expr.free_symbols:
            raise StudyFileError(f"planner option {option}: {value!r} is not a constant")
        return float(expr)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise StudyFileError(f"planner option {option}: expected a number, got {value!r}")
    return float(value)


def _margin(value: object, default: np.ndarray, option: str) -> np.ndarray:
    """A margin per coordinate: None (the default), one number for all, or one per coordinate."""
    if value is None:
        return default
    if isinstance(value, (list, tuple, np.ndarray)):
        arr = np.array([_number(v, option) for v in value], dtype=float)
    else:
        arr = np.full(default.shape, _number(value, option))
    if arr.shape != default.shape:
        raise StudyFileError(
            f"planner option {option}: expected a number or {default.size} numbers, got {value!r}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise StudyFileError(f"planner option {option}: margins must be finite and >= 0, got {value!r}")
    return arr


@dataclass(frozen=True, eq=False)
class PlanningRegion:
    """The sets the planner works in (Section V: "deflated versions of the safe and target
    sets and an inflated version of the unsafe set").

    ``operating`` = Xo deflated by ``state_margin``, ``unsafe`` = each Xu box inflated by it,
    ``target`` = Xt deflated by it, ``inputs`` = U deflated by ``input_margin``. A state is
    *free* if it lies in ``operating`` and in no inflated unsafe box; every free state is in the
    interior of Xo and outside Xu, and every state of ``target`` is in the interior of Xt, so a
    path through free states ending in ``target`` meets eq. (2).
    """

    operating: Box
    unsafe: tuple[Box, ...]
    target: Box
    inputs: Box
    state_margin: np.ndarray
    input_margin: np.ndarray

    @classmethod
    def from_spec(cls, spec: ReachAvoidSpec, state_margin: object = None,
                  input_margin: object = None) -> "PlanningRegion":
        """Build from the spec. Defaults: ``state_margin`` = 5 % of the radius of Xo per
        coordinate, ``input_margin`` = 2.5 % of the radius of U (strictly positive, so that the
        input tubes H(u~_k, U) of Theorem 4 have positive radius)."""
        sm = _margin(state_margin, 0.05 * spec.operating.radius, "state_margin")
        um = _margin(input_margin, 0.025 * spec.inputs.radius, "input_margin")
        operating = _deflate(spec.operating, sm, "Xo", "state_margin")
        target = _deflate(spec.target, sm, "Xt", "state_margin")
        inputs = _deflate(spec.inputs, um, "U", "input_margin")
        unsafe = tuple(Box(b.lo - sm, b.hi + sm, name=f"inflated Xu{i + 1}")
                       for i, b in enumerate(spec.unsafe))
        return cls(operating, unsafe, target, inputs, sm, um)

    def is_free(self, x: np.ndarray) -> np.ndarray:
        """Batched: x (..., n) -> bool (...): in the deflated Xo and in no inflated Xu box."""
        ok = np.asarray(self.operating.contains(x))
        for box in self.unsafe:
            ok = ok & ~np.asarray(box.contains(x))
        return ok

    def in_target(self, x: np.ndarray) -> np.ndarray:
        """Batched membership in the deflated target."""
        return np.asarray(self.target.contains(x))

    def target_distance(self, x: np.ndarray) -> np.ndarray:
        """Max-norm distance of points (..., n) to the deflated target box."""
        gap = np.maximum(self.target.lo - x, x - self.target.hi)
        return np.maximum(gap, 0.0).max(axis=-1)


# ---------------------------------------------------------------------------------------------
# Extensions and the tree
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Extension:
    """What a steering law proposes: from node ``parent``, states x (L, n) reached by inputs
    u (L, m) (x[0] = f(parent's state, u[0]), x[j] = f(x[j-1], u[j])), and optional per-state
    data ``aux`` (L, d_aux) of the law, stored with the nodes."""

    parent: int
    x: np.ndarray
    u: np.ndarray
    aux: np.ndarray | None = None

    def aux_or_empty(self) -> np.ndarray:
        return np.empty((self.x.shape[0], 0)) if self.aux is None else self.aux


class Tree:
    """Nodes in preallocated arrays: states ``x``, the input ``u`` that led to each node from its
    ``parent`` (the root has parent -1 and input NaN), and ``aux``, per-node data of the steering
    law (e.g. the state of its reference; zero columns if it keeps none)."""

    def __init__(self, root: np.ndarray, m: int, capacity: int, root_aux: np.ndarray) -> None:
        n = root.size
        self._x = np.empty((capacity, n))
        self._u = np.full((capacity, m), np.nan)
        self._aux = np.empty((capacity, root_aux.size))
        self._parent = np.full(capacity, -1, dtype=np.int64)
        self._x[0] = root
        self._aux[0] = root_aux
        self.count = 1

    @property
    def x(self) -> np.ndarray:
        """States of the nodes so far, (count, n) (a view: do not keep across additions)."""
        return self._x[: self.count]

    @property
    def u(self) -> np.ndarray:
        """Incoming inputs of the nodes so far, (count, m); row 0 (the root) is NaN."""
        return self._u[: self.count]

    @property
    def aux(self) -> np.ndarray:
        """Steering-law data of the nodes so far, (count, d_aux)."""
        return self._aux[: self.count]

    def add_chain(self, parent: int, xs: np.ndarray, us: np.ndarray, aux: np.ndarray) -> None:
        """Append states xs (L, n) reached from node ``parent`` by inputs us (L, m), with the
        steering law's data aux (L, d_aux)."""
        length = xs.shape[0]
        if self.count + length > self._x.shape[0]:
            raise ValueError("tree capacity exceeded")  # guarded by the caller's budget
        idx = np.arange(self.count, self.count + length)
        self._x[idx] = xs
        self._u[idx] = us
        self._aux[idx] = aux
        self._parent[idx] = np.concatenate(([parent], idx[:-1]))
        self.count += length

    def path_to(self, node: int) -> tuple[np.ndarray, np.ndarray]:
        """States (N+1, n) and inputs (N, m) from the root to ``node``."""
        chain = []
        while node >= 0:
            chain.append(node)
            node = int(self._parent[node])
        order = np.array(chain[::-1])
        return self._x[order].copy(), self._u[order[1:]].copy()


# ---------------------------------------------------------------------------------------------
# The RRT
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RRTOptions:
    """Options of ``kinodynamic_rrt`` (the names used in ``[nominal.planner_options]``).

    max_nodes:
        node budget (the authors' N_v = N_iter (1 + N_ext), 300 x 41 = 12300). The search also
        stops after ``max_nodes`` iterations (an iteration may add no node).
    extend_steps:
        the longest extension, in steps of the system (the authors' 1 + N_ext).
    goal_bias:
        probability of sampling in the deflated target rather than in Xo.
    goal_switch:
        once the tree holds ``goal_switch * max_nodes`` nodes, sample only in the deflated
        target (the authors' scheme: 0.75); 1 disables the switch.
    state_margin, input_margin:
        deflation of Xo and Xt and inflation of Xu (per state coordinate), deflation of U (per
        input); a number or one per coordinate, numbers or constant expressions such as "pi/10"
        (defaults in ``PlanningRegion.from_spec``).
    progress:
        show a tqdm bar; None (default) shows it only when stderr is a terminal.
    """

    max_nodes: int = 12300
    extend_steps: int = 41
    goal_bias: float = 0.0
    goal_switch: float = 0.75
    state_margin: float | tuple[float, ...] | None = None
    input_margin: float | tuple[float, ...] | None = None
    progress: bool | None = None

    def __post_init__(self) -> None:
        for key in ("max_nodes", "extend_steps"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise StudyFileError(f"planner option {key} must be an integer >= 1, got {value!r}")
        for key in ("goal_bias", "goal_switch"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
                raise StudyFileError(f"planner option {key} must be a number in [0, 1], got {value!r}")
        if self.progress is not None and not isinstance(self.progress, bool):
            raise StudyFileError(f"planner option progress must be true or false, got {self.progress!r}")


@dataclass(frozen=True)
class RRTResult:
    """The path found (states (N+1, n), inputs (N, m), replayed through f) and search counts."""

    x: np.ndarray
    u: np.ndarray
    nodes: int
    iterations: int


def _progress_bar(total: int, show: bool | None, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="node", leave=False,
                disable=not (sys.stderr.isatty() if show is None else show))


def replay(system: System, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """x_{k+1} = f(x_k, u_k) from x0: the states eq. (2) asks for, exactly as ``System.f``
    computes them."""
    x = np.empty((u.shape[0] + 1, x0.size))
    x[0] = x0
    for k in range(u.shape[0]):
        x[k + 1] = system.f(x[k], u[k])
    return x


def kinodynamic_rrt(system: System, spec: ReachAvoidSpec, steering: "SteeringLaw",
                    region: PlanningRegion, options: RRTOptions,
                    rng: np.random.Generator) -> RRTResult:
    """Grow a tree from x~_0 = centre of Xi until a node lies in the deflated target.

    Raises ``PlanningError`` (budget, nodes grown, iterations, closest max-norm distance of a
    node to the deflated target) when the budget runs out; never returns a partial path.
    """
    root = spec.initial.center
    capacity = options.max_nodes + options.extend_steps + 1
    tree = Tree(root, system.m, capacity, steering.root_aux(root))
    dims = np.arange(system.n) if steering.sample_dims is None else np.asarray(steering.sample_dims)
    space = Box(spec.operating.lo[dims], spec.operating.hi[dims])
    goal = Box(region.target.lo[dims], region.target.hi[dims])
    switch = options.goal_switch * options.max_nodes
    goal_node = -1  # a path has at least one step (eq. (2) needs N >= 1), even from inside Xt
    iterations = 0
    with _progress_bar(options.max_nodes, options.progress, f"{steering.name} RRT") as bar:
        while goal_node < 0 and iterations < options.max_nodes and tree.count < options.max_nodes:
            iterations += 1
            coin = rng.random()
            box = goal if (coin < options.goal_bias or tree.count >= switch) else space
            sample = rng.uniform(box.lo, box.hi)
            ext = steering.extend(tree, sample, options.extend_steps, rng)
            if ext is None:
                continue
            parent, xs, us, aux = ext.parent, ext.x, ext.u, ext.aux_or_empty()
            ok = region.is_free(xs) & np.asarray(region.inputs.contains(us))
            keep = xs.shape[0] if ok.all() else int(np.argmin(ok))
            hit = region.in_target(xs[:keep])
            if hit.any():
                keep = int(np.argmax(hit)) + 1
            keep = min(keep, options.max_nodes - tree.count)
            if keep == 0:
                continue
            tree.add_chain(parent, xs[:keep], us[:keep], aux[:keep])
            bar.update(keep)
            if hit[:keep].any():
                goal_node = tree.count - 1
    if goal_node < 0:
        dist = region.target_distance(tree.x)
        best = int(np.argmin(dist))
        raise PlanningError(
            f"{steering.name} RRT: no path into the deflated target {region.target} within the "
            f"budget of {options.max_nodes} nodes: grew {tree.count} nodes in {iterations} "
            f"iterations (extend_steps {options.extend_steps}, goal_bias {options.goal_bias}, "
            f"goal_switch {options.goal_switch}, state_margin {region.state_margin.tolist()}); "
            f"the closest node {np.round(tree.x[best], 4).tolist()} is at max-norm distance "
            f"{dist[best]:.4g} from it")
    x_tree, u = tree.path_to(goal_node)
    x = replay(system, root, u)
    gap = float(np.abs(x - x_tree).max())
    if gap > REPLAY_TOL:
        raise PlanningError(
            f"{steering.name} RRT: replaying the planned inputs through f departs from the tree's "
            f"states by {gap:.3g} (the steering law returned states f does not produce)")
    return RRTResult(x, u, tree.count, iterations)
