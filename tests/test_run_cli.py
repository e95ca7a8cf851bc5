"""`setreps run` and `setreps backends` end to end, on someone else's trajectory."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from matplotlib.image import imread

from setreps.cli import main
from tests.conftest import EXTERNAL, STUDIES, needs_external

SUMMARY_KEYS = {"study", "backend", "N", "lambda0_contains_x0", "tubes_seconds", "brs_seconds",
                "controller_ms_median", "rollouts", "unsafe", "missed_target", "infeasible"}


@needs_external
def test_run_writes_summary_steps_and_figure(tmp_path, monkeypatch):
    study = (STUDIES / "external" / "dubins_xu_67_111_ll.toml").read_text()
    study = study.replace("../../../shared/external", str(EXTERNAL))
    path = tmp_path / "study.toml"
    path.write_text(study)
    out = tmp_path / "out"
    assert main(["run", str(path), "--backend", "zonotope", "--rollouts", "12", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["lambda0_contains_x0"] is True and summary["N"] == 67
    assert (summary["unsafe"], summary["missed_target"], summary["infeasible"]) == (0, 0, 0)
    steps = pd.read_csv(out / "steps.csv")
    assert len(steps) == 68 and {"k", "size", "generators", "seconds", "rx_3", "ru_1"} <= set(steps)
    assert (steps["size"].iloc[:-1] > 0).all()
    img = imread(out / "figure.png")
    assert img.shape[0] > 400 and img.shape[1] > 400 and img.std() > 0.05
    assert (out / "sets.npz").exists()


def test_backends_lists_tags(capsys):
    assert main(["backends"]) == 0
    text = capsys.readouterr().out
    assert "zonotope" in text and "difference               inner" in text


def test_bad_study_exits_with_2(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text((STUDIES / "dubins.toml").read_text().replace("[backward]", "[backward]\nfoo = 1"))
    assert main(["run", str(path)]) == 2
    assert "unknown key 'foo'" in capsys.readouterr().err


def test_unknown_backend_exits_with_2(capsys):
    assert main(["run", "dubins", "--backend", "no_such_sets"]) == 2
    assert "UnknownBackendError" in capsys.readouterr().err


@pytest.mark.slow  # a whole `setreps bench --quick`, with a `setreps run` of 1000 rollouts in it
def test_bench_quick_smoke(tmp_path, capsys):
    assert main(["bench", "--quick", "--out", str(tmp_path)]) == 0
    table = pd.read_csv(tmp_path / "bench.csv")
    assert {"workload", "seconds", "baseline_seconds", "speedup_vs_baseline", "peak_rss_mb"} <= set(table)
    brs = table[table["workload"] == "dubins zonotope BRS"].iloc[0]
    assert brs["seconds"] > 0 and brs["baseline_seconds"] > 0
    assert (tmp_path / "bench.md").read_text().startswith("Machine:")


def test_first_run_says_that_it_compiles(monkeypatch, capsys, tmp_path):
    """Before the kernels are in Numba's cache, `setreps run` says what the wait is."""
    import setreps.cli as cli

    monkeypatch.setattr(cli, "KERNELS", (("setreps/dense_simplex.py", "no_such_kernel"),))
    assert not cli.kernels_cached()
    cli.main(["run", "dubins", "--backend", "box", "--rollouts", "1", "--out", str(tmp_path)])
    assert "compiling the numerical kernels" in capsys.readouterr().err


def test_workers_default_to_the_usable_cores(monkeypatch, capsys):
    """`--workers auto` (the default) is the cores this process may use, capped; a count below
    1 or a word other than auto exits with the argument's error."""
    import os

    from setreps.cli import build_parser
    from setreps.simulate import AUTO_WORKERS_MAX

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(3)), raising=False)
    assert build_parser().parse_args(["run", "dubins"]).workers == 3
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(64)), raising=False)
    assert build_parser().parse_args(["run", "dubins", "--workers", "auto"]).workers == AUTO_WORKERS_MAX
    assert build_parser().parse_args(["run", "dubins", "--workers", "2"]).workers == 2
    for bad in ("0", "many"):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["run", "dubins", "--workers", bad])
        assert "--workers" in capsys.readouterr().err
