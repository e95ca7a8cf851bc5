"""``smoke_chain``: the last steps of a real study through Algorithm 1, with the size ratio of
each operator of eq. (13) per step, failing with the step and the operator when the chain
collapses."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..backend import SetBackend, check_contract
from ..boxes import Box
from ..errors import ContractError, EmptyBackwardSetError

if TYPE_CHECKING:
    from ..problem import TrackingProblem
    from ..studyfile import Study

#: The built-in study of ``smoke_chain`` (a name ``setreps.studyfile.load_study`` resolves).
SMOKE_STUDY = "dubins"

SMOKE_STAGES = ("difference", "minkowski_sum", "intersect_box", "reduce")


@dataclass
class SmokeStep:
    """One step k of ``smoke_chain``: Algorithm 1's candidate (-1 if none was non-empty), the
    size of Lambda_{k+1} and, per stage of eq. (13), size after / size before (0 where the
    stage came out empty; missing after it)."""

    k: int
    candidate: int
    size_before: float
    ratios: dict[str, float]


@dataclass
class SmokeReport:
    """What ``smoke_chain`` saw: one ``SmokeStep`` per step, from k = N-1 down."""

    backend: str
    study: str
    steps: list[SmokeStep]

    def worst(self) -> tuple[int, str, float]:
        """(k, stage, ratio) of the stage that shrank the set most over the chain (of the stages
        that did not come out empty; (-1, "", 1.0) if there are none)."""
        shrunk = [(st.k, op, r) for st in self.steps for op, r in st.ratios.items() if r > 0]
        return min(shrunk, key=lambda t: t[2]) if shrunk else (-1, "", 1.0)

    def message(self) -> str:
        """A line per step (the ratio of every stage) and the stage that shrank the set most."""
        lines = [f"smoke_chain({self.backend!r}) on {self.study}: size ratio after/before each operator of eq. (13)"]
        for st in self.steps:
            ratios = ", ".join(f"{op} {r:.3g}" for op, r in st.ratios.items())
            lines.append(f"  k={st.k}: size(Lambda_k+1) {st.size_before:.4g}; candidate {st.candidate}; {ratios}")
        k, op, r = self.worst()
        if op:
            lines.append(f"  the set shrank most at k={k}, in {op} (x{r:.3g})")
        return "\n".join(lines)


def _stage_ratios(be: SetBackend, problem: "TrackingProblem", k: int, lambda_next: Any, w_bar: np.ndarray,
                  rx: np.ndarray, ru: np.ndarray, final: bool) -> tuple[dict[str, float], Any]:
    """The stages of eq. (13) (the composition that is ``SetBackend.candidate``'s default,
    then the reduction), with size after / size before of each; stops at the first empty stage (ratio 0). Returns the
    ratios and Lambda_k (None if a stage was empty)."""
    ratios: dict[str, float] = {}
    before = be.size(lambda_next)

    def record(op: str, value: Any) -> bool:
        nonlocal before
        after = 0.0 if value is None else be.size(value)
        ratios[op] = after / before if before > 0 else 0.0
        before = after
        return value is not None

    phi = be.difference(lambda_next)(w_bar, final=final)
    if not record("difference", phi):
        return ratios, None
    A_inv, t, a_inv_b = problem.lin.preimage(k)
    pre = be.minkowski_sum(be.affine_map(phi, A_inv, t), np.zeros(problem.system.n), a_inv_b * ru)
    record("minkowski_sum", pre)
    x = problem.traj.x[k]
    out = be.intersect_box(pre, Box(x - rx, x + rx), final=final)
    if not record("intersect_box", out):
        return ratios, None
    reduced = be.reduce(out)
    record("reduce", reduced)
    return ratios, reduced


def smoke_chain(backend: SetBackend | str, study: "str | Path | Study" = SMOKE_STUDY,
                steps: int = 12) -> SmokeReport:
    """The last ``steps`` steps of a real study's backward recursion (Theorem 8 with
    Algorithm 1 and the study's N_sc,max and delta_sc), one step at a time. ``backend`` is an
    instance (used as it is) or a registered name (built with the study's options for it).

    A backend can pass ``check_backend`` (every operator sound) and still collapse to an empty
    set on a real problem, when an inner operator gives away too much. This reports, per step,
    the ratio size after / size before of each stage of eq. (13) (``SMOKE_STAGES``); if a step
    has no non-empty candidate it raises AssertionError naming the step, the stage that came
    out empty (tried with Algorithm 1's first candidate, the full tubes) and the stage that
    shrank the set most before that.
    """
    from ..recursion import CandidateErrorBoxes, optimized_boxes
    from ..run import backward_options, build_problem, make_backend
    from ..studyfile import Study, load_study

    study = study if isinstance(study, Study) else load_study(study)
    be = make_backend(study, backend) if isinstance(backend, str) else check_contract(backend)
    problem = build_problem(study)
    n, N = problem.system.n, problem.N
    factors = backward_options(study, progress=False).factors(n + problem.system.m)
    errors = CandidateErrorBoxes(problem, factors, steps=steps)
    report = SmokeReport(be.name, study.name, [])
    lam = be.from_box(problem.tubes.state_box(N))
    for k in range(N - 1, max(N - 1 - steps, -1), -1):
        try:
            i, _, _, w_bar, radii, _, _, final, _failed = optimized_boxes(be, problem, k, lam, factors, errors)
        except EmptyBackwardSetError:
            radii = errors.radii(k, 0, 1)[0]
            ratios, _ = _stage_ratios(be, problem, k, lam, errors.rows(k, 1)[0], radii[:n], radii[n:], False)
            report.steps.append(SmokeStep(k, -1, be.size(lam), ratios))
            emptied = next((op for op, r in ratios.items() if r == 0.0), None)
            what = f"{emptied} came out empty" if emptied else "every stage is non-empty, but of size 0"
            raise AssertionError(
                f"smoke_chain({be.name!r}): the backward set collapsed at step k={k} of {study.name} "
                f"({N - k} steps from the end): no candidate of Algorithm 1 is non-empty; with the full tubes "
                f"(candidate 0), {what}.\n{report.message()}") from None
        ratios, reduced = _stage_ratios(be, problem, k, lam, w_bar, radii[:n], radii[n:], final)
        if reduced is None:
            raise ContractError(f"{be.name}: step k={k} re-evaluated with Algorithm 1's choice is empty "
                                "(the operators are not deterministic)")
        report.steps.append(SmokeStep(k, i, be.size(lam), ratios))
        lam = reduced
    return report
