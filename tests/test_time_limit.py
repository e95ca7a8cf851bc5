"""A time limit on the backward recursion: the run stops after the step that passes it, keeps
every Lambda_k computed so far and says so; comparisons and the command line pass it on."""

from __future__ import annotations

import json
import signal
import threading
import time

import pytest

from setreps_backends.box import BoxBackend
from setreps.cli import main
from setreps.errors import StudyFileError, TimeLimitError
from setreps.recursion import BackwardOptions, backward_recursion
from setreps.run import backward_options, build_problem, make_backend, run_study
from setreps.study import load_comparison
from setreps.studyfile import load_study
from tests.conftest import STUDIES


@pytest.fixture(scope="module")
def dubins():
    return load_study("dubins")


def _limited(study, limit: float) -> BackwardOptions:
    opts = backward_options(study, progress=False)
    return BackwardOptions(opts.nsc_max, opts.delta_sc, False, time_limit=limit)


def test_the_recursion_stops_at_its_limit_and_keeps_the_chain(dubins):
    problem = build_problem(dubins)
    with pytest.raises(TimeLimitError, match=f"step k={problem.N - 1}: the time limit of 0 s passed") as info:
        backward_recursion(problem, make_backend(dubins, "box"), _limited(dubins, 0.0))
    exc = info.value
    assert exc.step == problem.N - 1
    assert exc.partial.sets[problem.N] is not None
    assert all(s is None for s in exc.partial.sets[:problem.N])


class _SlowReduction(BoxBackend):
    """A box backend whose reduction (inside a step) takes 30 s in Python, in chunks, half of
    each inside ``except Exception`` (as wrappers of C libraries have), then fails the test."""

    name = "slow_box"
    swallowed = 0

    def reduce(self, s):
        end = time.monotonic() + 30.0
        while time.monotonic() < end:
            try:
                time.sleep(0.05)
            except Exception:  # noqa: BLE001 (the point of the test)
                type(self).swallowed += 1
            time.sleep(0.05)
        raise AssertionError("the time limit did not interrupt the step")


def test_the_limit_interrupts_a_long_step(dubins):
    problem = build_problem(dubins)
    with pytest.raises(TimeLimitError, match="during this step") as info:
        backward_recursion(problem, _SlowReduction(), _limited(dubins, 0.2))
    assert info.value.step == problem.N - 1 and info.value.partial is not None
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)  # disarmed
    assert signal.getsignal(signal.SIGALRM) is signal.SIG_DFL


def test_off_the_main_thread_it_checks_between_steps(dubins):
    problem = build_problem(dubins)
    caught: list[BaseException] = []

    def run() -> None:
        try:
            backward_recursion(problem, make_backend(dubins, "box"), _limited(dubins, 0.0))
        except TimeLimitError as exc:
            caught.append(exc)

    worker = threading.Thread(target=run)
    worker.start()
    worker.join()
    assert len(caught) == 1 and caught[0].step == problem.N - 1


def test_a_generous_limit_changes_nothing(dubins):
    problem = build_problem(dubins)
    opts = backward_options(dubins, progress=False)
    free = backward_recursion(problem, make_backend(dubins, "zonotope"), opts)
    limited = backward_recursion(problem, make_backend(dubins, "zonotope"),
                                 BackwardOptions(opts.nsc_max, opts.delta_sc, False, time_limit=1e6))
    assert all((a.c == b.c).all() and (a.G == b.G).all() for a, b in zip(free.sets, limited.sets))


def test_a_run_records_the_stop_and_keeps_the_steps(dubins, tmp_path):
    run = run_study(dubins, "zonotope", rollouts_count=2, out=tmp_path, on_error="record", figure=False,
                    time_limit=0.0)
    assert isinstance(run.error, TimeLimitError)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["error"].startswith("TimeLimitError") and summary["ok"] is False
    assert summary["failed_step"] == run.problem.N - 1
    assert len(run.steps) == 1  # Lambda_N
    assert "time_limit" not in dubins.backward  # the caller's study is not changed


def test_the_command_line_and_the_study_file_take_it(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "dubins", "--backend", "box", "--rollouts", "1", "--time-limit", "0", "--out",
                 str(out)]) == 1
    assert json.loads((out / "summary.json").read_text())["error"].startswith("TimeLimitError")
    study = tmp_path / "limited.toml"
    study.write_text(f'extends = "{STUDIES / "dubins.toml"}"\n[backward]\ntime_limit = 0\n')
    assert backward_options(load_study(study)).time_limit == 0.0


def _comparison(tmp_path, body: str):
    path = tmp_path / "c.toml"
    path.write_text('name = "c"\nstudy = "dubins"\n' + body)
    return load_comparison(path)


def test_comparison_time_limits(tmp_path):
    comp = _comparison(tmp_path, 'time_limit = 60\n[[runs]]\nbackend = "box"\n'
                                 '[[runs]]\nbackend = "zonotope"\ntime_limit = 5\n')
    assert [s.time_limit for s in comp.specs(tmp_path)] == [60, 5]
    for bad in ("0", "-1", '"soon"', "true"):
        with pytest.raises(StudyFileError, match="time_limit"):
            _comparison(tmp_path, f'time_limit = {bad}\n[[runs]]\nbackend = "box"\n')
