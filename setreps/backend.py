"""The backend contract: what a set representation must provide to run Theorem 8.

The backward recursion (``setreps.recursion``) talks to a set class only through a
``SetBackend``. One step of eq. (13),

    R_k(T_x, T_u, S) = (A_k^{-1} (S minus W(T_x, T_u) + (-(c_k + B_k T_u)))) intersect T_x,

is assembled from the operators below. Each operator declares a ``Tag``; the recursion
accepts only the tags in ``ALLOWED_TAGS`` (exact, or inner = a SUBSET of the exact result).
That is the invariant behind Theorem 8's guarantee, and ``check_contract`` refuses a backend
that declares anything else (an outer approximation, or no tag at all).

Every hook a backend may provide (docs/plugins.md, sections 1 and 3, says the same):

- the operators of eq. (13) and eq. (14), each with its tag: ``from_box``, ``difference`` (tag
  "difference"; it returns a ``StepDifference``, whose ``empty``, all False by
  default, is the batched emptiness test of Algorithm 1), ``affine_map``, ``minkowski_sum``,
  ``intersect_box``, ``reduce``;
- the fused operator ``candidate`` (tag "candidate", declared only by a backend that overrides
  it): all of eq. (13) for one candidate of Algorithm 1; the default is the composition of
  the operators above; and ``candidate_size``, the size of that candidate's R_k without
  building it (None by default: unknown), by which Algorithm 1 ranks candidates;
- ``size`` (size~ of Algorithm 1) and the class flags ``refines_final`` and
  ``exact_inscribed``;
- geometry and reporting: ``contains``, ``interval_hull``, ``inscribed_radius``,
  ``complexity``, ``project``, ``sample``, ``to_arrays`` / ``from_arrays``, and the defaults
  ``support``, ``exact_inscribed_radius``, ``volume``, ``center``;
- the controller of eq. (15): ``linear_encoding`` (polyhedral sets) or ``step_solver``.

Sets are immutable values; a backend is the policy object that owns the approximation
parameters (epsilon of eq. (12), the order o, the size function, ...). Work shared between
the candidates of one step lives in the ``StepDifference`` (made once per step) and is used by
``candidate``; never in a set value.
"""

from __future__ import annotations

import abc
import enum
from dataclasses import dataclass
from typing import (Any, Callable, ClassVar, Collection, Generic, Mapping, NamedTuple, Protocol, TypeVar,
                    runtime_checkable)

import numpy as np

from .boxes import Box
from .errors import ContractError
from .options import checked


class Tag(str, enum.Enum):
    """How an operator's result relates to the exact result."""

    EXACT = "exact"
    INNER = "inner"  # a subset of the exact result
    OUTER = "outer"  # a superset: never allowed in the recursion


#: The operators of the recursion and the tags each may carry (the table in section 1 of
#: docs/plugins.md). The tag of "candidate" is relative to the composition of the other
#: operators (which their own tags relate to the exact result): exact = the same set as the
#: composition, inner = a subset of it.
ALLOWED_TAGS: dict[str, frozenset[Tag]] = {
    "from_box": frozenset({Tag.EXACT}),
    "difference": frozenset({Tag.EXACT, Tag.INNER}),
    "affine_map": frozenset({Tag.EXACT}),
    "minkowski_sum": frozenset({Tag.EXACT, Tag.INNER}),
    "intersect_box": frozenset({Tag.EXACT, Tag.INNER}),
    "reduce": frozenset({Tag.EXACT, Tag.INNER}),
    "candidate": frozenset({Tag.EXACT, Tag.INNER}),
}
#: Tag keys a backend declares only if it overrides the ``SetBackend`` method of that name
#: (the default is a composition of tagged operators).
OPTIONAL_TAGS: frozenset[str] = frozenset({"candidate"})

S = TypeVar("S")
S_co = TypeVar("S_co", covariant=True)

#: ``exact_inscribed_radius`` by LP only up to this dimension (2^(n-1) vertex groups).
EXACT_INSCRIBED_MAX_DIM = 4


@dataclass(frozen=True)
class LinearEncoding:
    """A polyhedral set as the projection of linear constraints (for the controller LP):

        S = {x : exists lam in R^q with  Ex x + El lam = e,
                                         Px x + Pl lam <= p0 + s p1  for some s <= 1}.

    s is the gauge: s = 0 at the set's centre, s = 1 on its boundary. The controller's
    "interior" objective minimises it. Zonotope <c, G>: Ex = I, El = -G, e = c, Px = 0,
    Pl = [I; -I], p0 = 0, p1 = 1. H-polytope {H x <= h} about an interior c0: Px = H, Pl empty,
    p0 = H c0, p1 = h - H c0.
    """

    Ex: np.ndarray
    El: np.ndarray
    e: np.ndarray
    Px: np.ndarray
    Pl: np.ndarray
    p0: np.ndarray
    p1: np.ndarray

    @property
    def n(self) -> int:
        return self.Ex.shape[1] if self.Ex.size else self.Px.shape[1]

    @property
    def q(self) -> int:
        return self.El.shape[1] if self.El.size else self.Pl.shape[1]


class StepSolution(NamedTuple):
    """A control u, whose next state lies in the target, and that next state's gauge in the
    target where the solver computed it (the interior objective; NaN otherwise). A named
    tuple: one is made per controller call."""

    u: np.ndarray
    gauge: float


class StepSolver(Protocol):
    """Solves, for one k, min objective over u in the input box s.t. y + M u in target.

    ``solve`` returns None when no such u exists (the caller decides what that means).
    ``gauge`` returns the smallest scaling of the target about its centre that admits some u;
    ``solve_scaled`` solves with the target scaled by ``s_max`` about its centre.
    """

    def solve(self, y: np.ndarray, M: np.ndarray) -> StepSolution | None: ...

    def gauge(self, y: np.ndarray, M: np.ndarray) -> float: ...

    def solve_scaled(self, y: np.ndarray, M: np.ndarray, s_max: float) -> StepSolution | None: ...


@runtime_checkable
class StepDifference(Protocol[S_co]):
    """Phi = S minus [[-w_bar, w_bar]] of eq. (13) for one minuend S = Lambda_{k+1}, as a map
    of w_bar: what ``SetBackend.difference(S)`` returns, once per step of the recursion.

    Everything that depends only on S (a pseudo-inverse, LP models shared by the candidates of
    Algorithm 1) is computed by ``difference`` or kept here, never in a set value. A class that
    subclasses this protocol inherits the default ``empty``; a plain callable of
    ``(w_bar, final=False)`` is accepted too (``as_step_difference``).
    """

    def __call__(self, w_bar: np.ndarray, *, final: bool = False) -> S_co | None:
        """S minus [[-w_bar, w_bar]] for w_bar (n,), or None if it is empty. ``final``: the
        candidate Algorithm 1 chose, evaluated once more (``SetBackend.refines_final``)."""
        ...

    def empty(self, w_bars: np.ndarray) -> np.ndarray:
        """(K, n) -> (K,) bool: True where the call would return None, exactly (Algorithm 1
        skips the leading empty candidates without building them: their size is 0 either way).
        The default says False everywhere (no batched test: every candidate is built)."""
        return np.zeros(len(w_bars), dtype=bool)


class CallableDifference(StepDifference[S_co]):
    """A ``StepDifference`` made of functions: ``call(w_bar, final=...)`` and, optionally,
    the batched ``empty(w_bars)`` (else the protocol's default)."""

    __slots__ = ("_call", "_empty")

    def __init__(self, call: Callable[..., S_co | None],
                 empty: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self._call = call
        self._empty = empty

    def __call__(self, w_bar: np.ndarray, *, final: bool = False) -> S_co | None:
        return self._call(w_bar, final=final)

    def empty(self, w_bars: np.ndarray) -> np.ndarray:
        if self._empty is None:
            return super().empty(w_bars)
        return self._empty(w_bars)


def as_step_difference(difference: StepDifference[S] | Callable[..., S | None]) -> StepDifference[S]:
    """What ``SetBackend.difference`` returned, as a ``StepDifference``: itself if it has the
    protocol's methods, else (a plain callable of w_bar) a ``CallableDifference`` with the
    default ``empty``."""
    if isinstance(difference, StepDifference):
        return difference
    return CallableDifference(difference)


class SetBackend(abc.ABC, Generic[S]):
    """Base class of set backends. Subclasses set ``name``, ``tags`` and ``options`` and
    implement the abstract methods; ``setreps.testing.check_backend`` is their conformance kit.

    ``options`` maps each option name to an ``Option`` (its default and what it accepts; a bare
    value is a default that accepts anything, ``setreps.options.declared``). The constructor
    accepts exactly those names, checks every value (``setreps.options.checked``) and keeps
    the values, name -> value, in ``params``.
    Options named in ``SHARED_OPTIONS`` (epsilon of eq. (12), the order o) may come from a study
    file's ``[backward]`` table and are passed only to backends that declare them.
    """

    name: ClassVar[str]
    description: ClassVar[str] = ""
    tags: ClassVar[Mapping[str, Tag]]
    options: ClassVar[Mapping[str, Any]] = {}
    #: If True, the recursion re-evaluates the candidate chosen by Algorithm 1 with
    #: ``final=True`` (the backend may then spend more effort, e.g. an SDP). A class flag, or
    #: set per instance from an option (the zonotope backend's ``difference="lp"``).
    refines_final: bool = False
    #: True if ``inscribed_radius`` is the exact largest inscribed box (not only a bound).
    exact_inscribed: ClassVar[bool] = False
    SHARED_OPTIONS: ClassVar[tuple[str, ...]] = ("epsilon", "order")

    def __init__(self, **options: Any) -> None:
        self.params: dict[str, Any] = checked(f"backend {self.name!r}", self.options, options)

    # -- the operators of the recursion (eq. (13)) -----------------------------------------------
    @abc.abstractmethod
    def from_box(self, box: Box) -> S:
        """Lambda_N = T_x,N (exact)."""

    @abc.abstractmethod
    def difference(self, minuend: S) -> StepDifference[S]:
        """The map ``w_bar -> minuend minus [[-w_bar, w_bar]]`` ("difference").

        Called once per step on Lambda_{k+1}; everything that depends only on it (e.g. a
        pseudo-inverse) is computed here, not per candidate. The returned ``StepDifference``
        takes ``w_bar`` (n,) and a keyword ``final`` and returns the set, or None if it is
        empty; its ``empty(w_bars)`` is the batched test of Algorithm 1, True exactly where the
        call returns None (``check_backend`` compares them on w_bars from small to wider than
        the set). ``CallableDifference`` makes one of functions; a plain callable is taken as
        one without a batched test (``as_step_difference``).
        """

    @abc.abstractmethod
    def affine_map(self, s: S, M: np.ndarray, t: np.ndarray) -> Any:
        """{M x + t : x in s} for invertible M (exact). Usually an S; it may be an intermediate
        value that this backend's ``minkowski_sum`` (and ``contains``, ``interval_hull``)
        accepts instead (the box backend's ``AffineBox``, docs/plugins.md)."""

    @abc.abstractmethod
    def minkowski_sum(self, s: S, center: np.ndarray, generators: np.ndarray) -> S:
        """s + <center, generators> (a zonotope; here the input term of eq. (13))."""

    @abc.abstractmethod
    def intersect_box(self, s: S, box: Box, *, final: bool = False) -> S | None:
        """s intersected with a box centred at s's centre (eq. (12) for zonotopes); None if empty."""

    def candidate(self, difference: StepDifference[S], w_bar: np.ndarray, A_inv: np.ndarray, t: np.ndarray,
                  input_generators: np.ndarray, box: Box, *, final: bool = False) -> tuple[S, S] | tuple[None, None]:
        """All of eq. (13) for one candidate (T_x, T_u) of Algorithm 1 ("candidate"):

            Phi = S minus W(T_x, T_u) = difference(w_bar, final=final),
            R_k = (A_k^{-1} Phi + t + <0, input_generators>) intersect T_x,

        with ``difference`` this step's ``as_step_difference(self.difference(S))``,
        ``A_inv`` = A_k^{-1}, t = -A_k^{-1}(c_k + B_k u~_k), ``input_generators`` =
        A_k^{-1} B_k diag(r_u) (so A_k^{-1} Psi = t + <0, input_generators>) and ``box`` = T_x.
        Returns (R_k, Phi), or (None, None) if a stage is empty. Phi must be the set
        ``difference(w_bar, final=final)`` returns (the controller of eq. (15) recomputes its
        target that way).

        The default is the composition of ``affine_map``, ``minkowski_sum`` and
        ``intersect_box``. A backend overrides it to share work between the stages and between
        the candidates of a step (keeping that state in its ``StepDifference``, never in a set
        value), and then declares the tag "candidate": exact if the result is the composition's
        set, inner if it is a subset of it (``check_backend`` compares the two).
        """
        phi = difference(w_bar, final=final)
        if phi is None:
            return None, None
        pre = self.minkowski_sum(self.affine_map(phi, A_inv, t), np.zeros(len(t)), input_generators)
        rset = self.intersect_box(pre, box, final=final)
        if rset is None:
            return None, None
        return rset, phi

    def candidate_size(self, difference: StepDifference[S], w_bar: np.ndarray, A_inv: np.ndarray, t: np.ndarray,
                       input_generators: np.ndarray, box: Box) -> float | None:
        """size(R_k) of the set ``candidate`` returns for these arguments (0.0 if it returns
        none), computed without building R_k (up to the backend's rounding: a certified set
        may be smaller by its certificate's tolerance); None if this backend cannot tell (the
        default).

        Algorithm 1 (``setreps.recursion.optimized_boxes``) ranks candidates by this where it
        is given and builds only the chosen candidate with ``candidate``, whose set and size
        are what the recursion keeps: the value decides the choice, never a set, so it cannot
        make a set larger than the operators' (``check_backend`` compares it with
        size(candidate))."""
        return None

    @abc.abstractmethod
    def reduce(self, s: S) -> S:
        """OrderReduction of Theorem 8: a subset of s of bounded complexity."""

    @abc.abstractmethod
    def size(self, s: S) -> float:
        """size~ of Algorithm 1 (larger is bigger): >= 0, monotone under inclusion, and
        vanishing as s shrinks to a point (Algorithm 1 scores an empty candidate 0). Each
        backend's own heuristic: not comparable across backends (``exact_inscribed_radius`` is)."""

    # -- geometry and reporting -----------------------------------------------------------------
    @abc.abstractmethod
    def contains(self, s: S, x: np.ndarray, tol: float = 1e-9) -> bool:
        """Exact point membership up to ``tol``, relative and on the gauge: True for every x in
        the set scaled by 1 + tol about its centre, False for points beyond it (up to a small
        multiple of tol; docs/plugins.md, section 1, states each built-in backend's form)."""

    @abc.abstractmethod
    def interval_hull(self, s: S) -> Box:
        """The smallest box containing s."""

    @abc.abstractmethod
    def inscribed_radius(self, s: S, x: np.ndarray) -> float:
        """A certified radius rho with x + rho B_n inside s (the cross-backend common size)."""

    @abc.abstractmethod
    def complexity(self, s: S) -> dict[str, int]:
        """Representation size, e.g. {"generators": 90} or {"facets": 40, "vertices": 70}."""

    @abc.abstractmethod
    def project(self, s: S, dims: tuple[int, int]) -> np.ndarray:
        """Vertices (k, 2), in order, of the polygon that is the projection of s on ``dims``."""

    @abc.abstractmethod
    def sample(self, s: S, rng: np.random.Generator, count: int) -> np.ndarray:
        """``count`` points of s (not necessarily uniform), shape (count, n)."""

    @abc.abstractmethod
    def to_arrays(self, s: S) -> dict[str, np.ndarray]:
        """Serialize a set to named arrays (inverse: ``from_arrays``)."""

    @abc.abstractmethod
    def from_arrays(self, arrays: Mapping[str, np.ndarray]) -> S:
        """Rebuild a set from ``to_arrays`` output."""

    def support(self, s: S, direction: np.ndarray) -> float:
        """h_s(l) = max over x in s of l^T x. The default solves an LP on ``linear_encoding``."""
        from .geometry import support_point

        d = np.asarray(direction, float)
        return float(d @ support_point(self.linear_encoding(s), d))

    def exact_inscribed_radius(self, s: S, x: np.ndarray) -> float | None:
        """The largest rho with x + rho B_n inside s: ``inscribed_radius`` where that is exact,
        else one LP on ``linear_encoding`` over the box's vertices (2^(n-1) of them: only up to
        EXACT_INSCRIBED_MAX_DIM dimensions), else None. The common size of cross-backend
        comparisons."""
        if self.exact_inscribed:
            return self.inscribed_radius(s, x)
        x = np.asarray(x, float)
        if x.size > EXACT_INSCRIBED_MAX_DIM:
            return None
        from .geometry import exact_inscribed_radius

        try:
            enc = self.linear_encoding(s)
        except ContractError:
            return None
        symmetric = bool(np.allclose(self.center(s), x, rtol=0, atol=1e-12 * (1 + np.abs(x).max())))
        return exact_inscribed_radius(enc, x, symmetric=symmetric)

    def volume(self, s: S) -> float | None:
        """Exact volume where cheap, else None (``check_backend`` compares it with a Monte
        Carlo estimate in the interval hull)."""
        return None

    def center(self, s: S) -> np.ndarray:
        """A point of s about which it is symmetric (the nominal state in the recursion)."""
        return self.interval_hull(s).center

    def conditioning_note(self, s: S, hull_radius: np.ndarray) -> str | None:
        """A sentence for a failure report if s's representation has lost precision that its
        operators rely on (given its interval-hull radius), else None (the default)."""
        return None

    # -- the controller (eq. (15)) ------------------------------------------------------------
    def linear_encoding(self, s: S) -> LinearEncoding:
        """Linear constraints for the controller LP (polyhedral backends)."""
        raise ContractError(f"backend {self.name!r} has no linear encoding; override step_solver")

    def step_solver(self, target: S, input_box: Box, objective: str,
                    u_nominal: np.ndarray) -> StepSolver:
        """A solver of the controller problem for one k. The default builds the HiGHS LP of
        ``setreps.tracking_lp`` from ``linear_encoding``, in coordinates scaled to the target's
        interval hull; non-polyhedral backends override."""
        from .tracking_lp import LinearStepSolver

        hull = self.interval_hull(target)
        return LinearStepSolver(self.linear_encoding(target), input_box, objective, u_nominal,
                                center=hull.center, scale=hull.radius)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description,
                "tags": {op: Tag(t).value for op, t in self.tags.items()}, "params": self.params}


def overridden_operators(backend: SetBackend | type[SetBackend]) -> frozenset[str]:
    """The keys of ``OPTIONAL_TAGS`` whose method the backend (or class) overrides."""
    cls = backend if isinstance(backend, type) else type(backend)
    return frozenset(op for op in OPTIONAL_TAGS if getattr(cls, op) is not getattr(SetBackend, op))


def check_tags(name: str, tags: object, overridden: Collection[str] = ()) -> None:
    """Refuse declared tags that are missing or not allowed for the recursion (exact or inner).
    A key of ``OPTIONAL_TAGS`` is required only if it is in ``overridden``; if declared, its tag
    must be allowed all the same."""
    if not isinstance(tags, Mapping):
        raise ContractError(f"backend {name!r} declares no operator tags")
    for op, allowed in ALLOWED_TAGS.items():
        if op not in tags:
            if op in OPTIONAL_TAGS and op not in overridden:
                continue
            what = "overrides the fused operator but declares" if op in OPTIONAL_TAGS else "declares"
            raise ContractError(f"backend {name!r} {what} no tag for {op!r}")
        try:
            tag = Tag(tags[op])
        except ValueError:
            raise ContractError(f"backend {name!r}: tag {tags[op]!r} of {op!r} is not a Tag") from None
        if tag not in allowed:
            raise ContractError(
                f"backend {name!r}: {op!r} is declared {tag.value}; the recursion accepts "
                f"only {sorted(t.value for t in allowed)} (an outer step voids Theorem 8)")


def check_contract(backend: object) -> SetBackend:
    """Refuse a backend whose declared tags are missing or not allowed (exact or inner),
    including the tag of a fused operator it overrides (``overridden_operators``)."""
    if not isinstance(backend, SetBackend):
        raise ContractError(f"{backend!r} is not a setreps.backend.SetBackend")
    check_tags(getattr(backend, "name", repr(backend)), getattr(backend, "tags", None),
               overridden_operators(backend))
    return backend
