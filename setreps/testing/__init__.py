"""The conformance kit for set backends: ``check_backend(backend)``, and its checks one by one.

A plugin author runs it in their own tests, the way scikit-learn's ``check_estimator`` serves
third-party estimators::

    from setreps.testing import check_backend
    def test_my_backend():
        check_backend(MyBackend())

``check_backend`` runs every check and raises one AssertionError listing each check that
failed. ``backend_checks(backend)`` yields the checks as (name, run) pairs, and the pytest
decorator ``parametrize_with_checks([MyBackend()])`` makes one test per check (as
scikit-learn's ``parametrize_with_checks``), so that pytest reports each failing check on its
own::

    from setreps.testing import parametrize_with_checks
    @parametrize_with_checks([MyBackend()])
    def test_my_backend(check):
        check()

It checks the contract (declared tags, shapes), soundness of every inner operator and
exactness of every exact one on random cases (drawn by hypothesis with a fixed seed, so runs
are reproducible), the controller constraints and serialization round trips. Every built-in
backend passes it in the test suite. A failure names the check, the dimension and the case
seed.

Checks use only the public contract: ``sample`` (points of a set), ``contains`` and
``support`` (exact), so they hold the operators to their declared tags:

- inner ``op``: every sampled point of the result is in the exact result, and
  h_result(l) <= h_exact(l) for random directions l (a necessary condition of containment);
- exact ``op``: additionally the exact result's points (or support values) are reproduced.

``contains`` itself is held to the support function: a support point stepped outward by the
factor 1 + ``OUTSIDE_STEP`` about the centre is certified outside (its l^T x exceeds h(l)) and
must be refused, the point stepped inward by the same factor must be accepted, and where the
backend has a ``linear_encoding`` its answers agree with the exact membership LP
(``setreps.geometry.gauge``) away from the boundary. The claims ``exact_inscribed_radius``,
``volume`` and ``size`` and the batched ``empty(w_bars)`` of the ``StepDifference`` are checked
against the same oracles, and a fused ``candidate`` operator (where the backend overrides it)
against the composition of the backend's own operators, by its "candidate" tag; a
``candidate_size`` (where given) against the size of the candidate's set.

``smoke_chain(backend)`` is a different test: the last steps of a real study (the built-in
Dubins car by default) through Algorithm 1, reporting per step how much each operator of
eq. (13) shrank the set, and failing with the step and the operator when the chain collapses.

The kit's modules: ``harness`` (the random case, the report, the tolerances and oracles),
``operators`` (the per-operator checks), ``claims`` (the fused candidate and the claims),
``chain`` (``smoke_chain``); this module runs them.
"""

from __future__ import annotations

from typing import Any, Callable, Iterator

from ..backend import SetBackend, check_contract
from .chain import SMOKE_STAGES, SMOKE_STUDY, SmokeReport, SmokeStep, smoke_chain
from .claims import CANDIDATE_SCALES, _check_candidate, _check_candidate_size, _check_claims
from .harness import (
    BOUNDARY_BAND,
    INSCRIBED_STEP,
    OUTSIDE_STEP,
    TOL,
    VOLUME_POINTS,
    VOLUME_SIGMAS,
    CheckReport,
    _Case,
)
from .operators import (
    _check_affine_map,
    _check_contains,
    _check_controller,
    _check_difference,
    _check_difference_empty,
    _check_from_box,
    _check_geometry,
    _check_intersect_box,
    _check_minkowski_sum,
    _check_reduce,
)

__all__ = [
    "BOUNDARY_BAND", "CANDIDATE_SCALES", "CHECKS", "INSCRIBED_STEP", "OUTSIDE_STEP", "SMOKE_STAGES", "SMOKE_STUDY",
    "TOL", "VOLUME_POINTS", "VOLUME_SIGMAS", "BackendSpec", "CheckReport", "SmokeReport", "SmokeStep",
    "backend_checks", "check_backend", "parametrize_with_checks", "smoke_chain",
]

CHECKS: dict[str, Callable[[_Case], None]] = {
    "from_box": _check_from_box,
    "difference": _check_difference,
    "affine_map": _check_affine_map,
    "minkowski_sum": _check_minkowski_sum,
    "intersect_box": _check_intersect_box,
    "reduce": _check_reduce,
    "geometry": _check_geometry,
    "controller": _check_controller,
    "contains": _check_contains,
    "difference_empty": _check_difference_empty,
    "claims": _check_claims,
    "candidate": _check_candidate,
    "candidate_size": _check_candidate_size,
}

#: A backend for the kit: an instance (shared by every check), or a factory of no arguments (a
#: ``SetBackend`` class, a function) that builds a fresh instance for each check.
BackendSpec = SetBackend | Callable[[], SetBackend]


def _instance(backend: BackendSpec) -> SetBackend:
    """The instance ``backend`` stands for, refused with ContractError if its tags are not allowed."""
    return check_contract(backend if isinstance(backend, SetBackend) else backend())


def _run_cases(selected: dict[str, Callable[[_Case], None]], backend: SetBackend, dims: tuple[int, ...],
               cases: int, seed: int, report: CheckReport) -> None:
    """The ``selected`` checks on ``cases`` random cases per dimension of ``dims``, drawn by
    hypothesis with ``seed`` (the same cases on every run: hypothesis derives its derandomized
    draws from the source of ``run``, so editing ``run`` changes every case)."""
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st

    def cases_in(n: int) -> Callable[[], None]:
        @settings(max_examples=cases, derandomize=True, database=None, deadline=None,
                  suppress_health_check=list(HealthCheck), phases=(Phase.generate,))
        @given(st.integers(min_value=0, max_value=2**31 - 1))
        def run(case_seed: int) -> None:
            for check in selected.values():
                check(_Case(backend, n, (seed * 1_000_003 + case_seed) % 2**32, report))

        return run

    for n in dims:
        cases_in(n)()


def backend_checks(backend: BackendSpec, *, dims: tuple[int, ...] = (2, 3), cases: int = 12, seed: int = 0,
                   checks: tuple[str, ...] | None = None,
                   report: CheckReport | None = None) -> Iterator[tuple[str, Callable[[], None]]]:
    """The checks of ``check_backend``, one at a time: (name, run) for each name of ``CHECKS``
    (those in ``checks`` only, if given), where ``run()`` runs that check on ``cases`` random
    cases per dimension and raises AssertionError naming the check, the dimension and the case
    seed at its first failure (ContractError if the backend's tags are not allowed). Nothing
    runs until ``run`` is called. ``report`` (if given) counts what ran."""
    if checks is not None and set(checks) - set(CHECKS):
        raise ValueError(f"unknown check(s) {sorted(set(checks) - set(CHECKS))}; known: {list(CHECKS)}")
    for name, check in CHECKS.items():
        if checks is None or name in checks:
            yield name, _bound_check(name, check, backend, dims, cases, seed, report)


def _bound_check(name: str, check: Callable[[_Case], None], backend: BackendSpec, dims: tuple[int, ...],
                 cases: int, seed: int, report: CheckReport | None) -> Callable[[], None]:
    """The check ``name`` on the instance ``backend`` stands for, as a function of no arguments."""
    def run() -> None:
        be = _instance(backend)
        _run_cases({name: check}, be, dims, cases, seed, report if report is not None else CheckReport(be.name))

    run.__name__ = run.__qualname__ = f"check_{name}"
    return run


def _describe(exc: BaseException) -> str:
    """An exception as report lines: an AssertionError of the kit by its message, anything else
    with its type; an exception group by its members."""
    if isinstance(exc, BaseExceptionGroup):
        return "\n".join(_describe(e) for e in exc.exceptions)
    return str(exc) if isinstance(exc, AssertionError) else f"{type(exc).__name__}: {exc}"


def check_backend(backend: BackendSpec, *, dims: tuple[int, ...] = (2, 3), cases: int = 12,
                  seed: int = 0, checks: tuple[str, ...] | None = None) -> CheckReport:
    """Run every conformance check on ``backend`` (``backend_checks``) and return which checks
    ran how often; if any failed, raise one AssertionError listing every failed check (each
    with its first failure: the check, the dimension and the case seed), chained to the first.

    ``cases`` random cases per check and dimension, drawn by hypothesis with ``seed`` (the same
    cases on every run). A backend whose tags are not allowed is refused with ContractError
    before any check runs.
    """
    be = _instance(backend)
    report = CheckReport(be.name)
    failures: list[tuple[str, Exception]] = []
    ran = 0
    for name, run in backend_checks(backend, dims=dims, cases=cases, seed=seed, checks=checks, report=report):
        ran += 1
        try:
            run()
        except Exception as exc:  # every failing check is reported, not only the first
            failures.append((name, exc))
    if failures:
        lines = [f"check_backend({be.name!r}): {len(failures)} of {ran} checks failed "
                 f"({', '.join(name for name, _ in failures)}):"]
        lines += [f"- {name}: " + _describe(exc).replace("\n", "\n  ") for name, exc in failures]
        raise AssertionError("\n".join(lines)) from failures[0][1]
    return report


def parametrize_with_checks(backends: "list[BackendSpec] | tuple[BackendSpec, ...]", **options: Any) -> Any:
    """A pytest decorator (as scikit-learn's ``parametrize_with_checks``): the decorated test,
    whose one argument is ``check``, runs once per backend and check of ``backend_checks``
    (``options``: its keywords), with ids ``BACKEND-CHECK``, so that pytest reports each failing
    check on its own::

        @parametrize_with_checks([MyBackend()])
        def test_my_backend(check):
            check()
    """
    import pytest

    params = []
    for backend in backends:
        name = (backend if isinstance(backend, SetBackend) else backend()).name
        params += [pytest.param(run, id=f"{name}-{check}") for check, run in backend_checks(backend, **options)]
    return pytest.mark.parametrize("check", params)


#: The stages of eq. (13) in ``smoke_chain``'s ratios. ``affine_map`` is exact and its value
