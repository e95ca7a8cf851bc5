"""A time limit on the backward recursion: the run stops after the step that passes it, keeps
every Lambda_k computed so far and says so; comparisons and the command line pass it on."""

from __future__ import annotations

import json

import pytest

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


def test_the_recursion_stops_after_the_step_past_its_limit(dubins):
    problem = build_problem(dubins)
    be = make_backend(dubins, "box")
    with pytest.raises(TimeLimitError, match="time limit of 0 s passed after step k=") as info:
        backward_recursion(problem, be, BackwardOptions(nsc_max=int(dubins.backward["nsc_max"]),
                                                        delta_sc=dubins.backward.get("delta_sc"),
                                                        progress=False, time_limit=0.0))
    exc = info.value
    assert exc.step == problem.N - 1  # one step computed, then stopped
    sets = exc.partial.sets
    assert sets[problem.N] is not None and sets[problem.N - 1] is not None
    assert all(s is None for s in sets[:problem.N - 1])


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
    assert len(run.steps) == 2  # Lambda_N and Lambda_{N-1}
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
