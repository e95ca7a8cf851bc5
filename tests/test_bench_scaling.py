"""The scaling benchmark (setreps.bench_scaling): its family, its fits and its quick grid.
No timing is asserted: times are only checked to be finite and positive."""

import math

import numpy as np
import pytest

from setreps.bench_scaling import (QUICK_BACKENDS, ScalingConfig, chain_problem, chain_study, exponents_table,
                                   fit_exponent, local_exponents, main, run_scaling)
from setreps.recursion import backward_recursion
from setreps.run import backward_options, make_backend


@pytest.mark.parametrize("n, N", [(2, 20), (4, 40), (12, 3000)])
def test_the_family_nominal_satisfies_eq2(n, N):
    study, traj = chain_study(n, N)
    traj.validate(study.system, study.spec)  # raises NominalTrajectoryError otherwise
    assert (traj.n, traj.m, traj.N) == (n, n, N)
    np.testing.assert_array_equal(traj.x[1:], study.system.f(traj.x[:-1], traj.u))


@pytest.mark.parametrize("backend", QUICK_BACKENDS)
@pytest.mark.parametrize("n, N", [(2, 20), (4, 20), (2, 40)])
def test_the_recursion_reaches_k0_on_the_quick_grid(backend, n, N):
    study, problem = chain_problem(n, N)
    be = make_backend(study, backend)
    result = backward_recursion(problem, be, backward_options(study, progress=False))
    assert result.N == N and all(s is not None for s in result.sets)
    assert be.contains(result.sets[0], problem.traj.x[0])


def test_the_fit_recovers_a_known_exponent():
    sizes = np.array([2, 4, 6, 8, 10, 12])
    values = 0.03 * sizes**2.5 * np.exp(0.01 * np.sin(sizes))  # a power law with a little noise
    p, c = fit_exponent(sizes, values)
    assert p == pytest.approx(2.5, abs=0.02) and math.exp(c) == pytest.approx(0.03, rel=0.05)
    np.testing.assert_allclose(local_exponents(sizes, 7.0 * sizes**1.0), 1.0)
    assert math.isnan(fit_exponent([3], [1.0])[0])


@pytest.mark.slow  # every quick-grid run in its own process: an end-to-end `setreps bench --scaling --quick`
def test_the_quick_grid_runs_and_gives_finite_positive_times():
    table = run_scaling(ScalingConfig.quick_grid(), progress=False)
    assert set(table.backend) == set(QUICK_BACKENDS)
    assert sorted(set(table[table.sweep == "n"].n)) == [2, 4]
    assert sorted(set(table[table.sweep == "N"].N)) == [20, 40]
    assert (table.status == "ok").all(), table[["backend", "n", "N", "status", "error"]]
    for col in ("brs_seconds", "brs_cpu_seconds", "controller_ms_median", "peak_rss_mb"):
        assert np.isfinite(table[col]).all() and (table[col] > 0).all(), col
    assert table.lambda0_contains_x0.all()
    fits = exponents_table(table)
    assert len(fits) == 2 * len(QUICK_BACKENDS) and np.isfinite(fits.brs_exponent).all()


def test_the_command_writes_the_page(tmp_path):
    code = main(["--quick", "--scaling-backends", "box", "--scaling-n", "2", "--scaling-horizons", "20,40",
                 "--scaling-out", str(tmp_path), "--scaling-date", "2026-12-19"])
    assert code == 0
    page = (tmp_path / "scaling.md").read_text()
    assert "2026-12-19" in page
    assert "`setreps bench --scaling --quick --scaling-backends box --scaling-n 2`" in page
    assert (tmp_path / "scaling.png").stat().st_size > 0
    assert (tmp_path / "scaling.csv").read_text().count("\n") == 4  # a header line and 3 runs


class _Pipe:
    def __init__(self):
        self.sent = []

    def send(self, message):
        self.sent.append(message)

    def close(self):
        pass


def test_a_chain_that_empties_is_timed_over_its_steps(monkeypatch):
    import setreps.recursion

    from setreps.bench_scaling import EMPTIED, RunRequest, _worker
    from setreps.errors import EmptyBackwardSetError

    def empties(problem, backend, options):
        raise EmptyBackwardSetError("Theorem 8, step k=15: no candidate. Lambda_16 kept ...", step=15)

    monkeypatch.setattr(setreps.recursion, "backward_recursion", empties)
    pipe = _Pipe()
    _worker(RunRequest("n", "box", 2, 20), pipe, 6.0)
    (kind, values), = pipe.sent
    assert kind == EMPTIED and values["emptied_at"] == 15 and values["steps"] == 5
    assert values["brs_seconds_per_step"] == pytest.approx(values["brs_seconds"] / 5)
    assert values["error"] == "EmptyBackwardSetError: Theorem 8, step k=15: no candidate"


def test_the_sweep_goes_on_past_an_emptied_chain_and_fits_its_steps(monkeypatch):
    import setreps.bench_scaling as bs

    def fake(request, cap_seconds, context):
        per = 1e-3 * request.n ** 2  # seconds per step: an exponent of 2 in n
        emptied = request.n == 4
        steps = 50 if emptied else request.N
        return bs.RunRow(request.sweep, request.backend, request.n, request.N,
                         status=bs.EMPTIED if emptied else "ok", steps=steps, brs_seconds=per * steps,
                         brs_seconds_per_step=per, controller_ms_median=math.nan if emptied else 0.1 * request.n,
                         peak_rss_mb=200.0)

    monkeypatch.setattr(bs, "measure", fake)
    rows = bs.run_sweep("n", ["box"], [2, 4, 6, 8], 200, 120.0, context=None, progress=False)
    assert [r.status for r in rows] == ["ok", bs.EMPTIED, "ok", "ok"]
    import pandas as pd

    fits = exponents_table(pd.DataFrame([vars(r) for r in rows]))
    (fit,) = fits.to_dict("records")
    assert fit["runs_fitted"] == 4 and fit["emptied"] == "4"
    assert fit["brs_exponent"] == pytest.approx(2.0) and fit["controller_exponent"] == pytest.approx(1.0)
