"""The study runner: a study x backends x grid, on a local process pool and on Dask."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from setreps.errors import StudyFileError
from setreps.study import add_fraction_of_exact, dask_executor, load_comparison, run_comparison
from tests.conftest import EXTERNAL, STUDIES, needs_external

TIMING = ["wall_seconds", "tubes_seconds", "brs_seconds", "controller_ms_median", "peak_rss_mb", "seconds"]


def _comparison(tmp_path, grid: str = '"backward.epsilon" = [0.1, 0.2]') -> str:
    study = (STUDIES / "external" / "dubins_xu_61.toml").read_text()
    (tmp_path / "study.toml").write_text(study.replace("../../../shared/external", str(EXTERNAL)))
    spec = tmp_path / "cmp.toml"
    spec.write_text(f'''name = "mini"
study = "study.toml"
rollouts = 4
seed = 3
volume_every = 30
volume_samples = 40
[[runs]]
label = "zonotope"
backend = "zonotope"
[[runs]]
label = "zonotope merge"
backend = "zonotope"
options = {{ reduction = "merge" }}
[grid]
{grid}
''')
    return str(spec)


def _stable(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=[c for c in TIMING if c in df]).sort_values(list(df.columns[:2])).reset_index(drop=True)


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    if EXTERNAL is None:
        pytest.skip("shared/external is not beside this checkout")
    tmp = tmp_path_factory.mktemp("sweep")
    spec = _comparison(tmp)
    return spec, tmp, run_comparison(spec, tmp / "a", jobs=2, progress=False)


def test_local_sweep_tables_and_reproducibility(local_sweep):
    spec, tmp_path, a = local_sweep
    assert len(a.runs) == 4 and a.runs["ok"].all()
    assert {"label", "backend", "param:backward.epsilon", "N", "lambda0_contains_x0", "brs_seconds",
            "peak_rss_mb", "controller_ms_median", "rollouts", "unsafe", "missed_target",
            "infeasible"} <= set(a.runs)
    assert len(a.steps) == 4 * 62
    assert {"run", "k", "size", "inscribed_radius", "generators", "projection_area", "volume",
            "volume_kind", "seconds"} <= set(a.steps)
    assert set(a.steps["volume_kind"].dropna()) >= {"exact", ""}
    for name in ("runs.csv", "runs.md", "steps.csv", "steps.md", "manifest.json"):
        assert (tmp_path / "a" / name).exists()
    manifest = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert manifest["seed"] == 3 and "numpy" in manifest["versions"]
    b = run_comparison(spec, tmp_path / "b", jobs=2, progress=False)
    pd.testing.assert_frame_equal(_stable(a.runs.drop(columns=["backend_params"])),
                                  _stable(b.runs.drop(columns=["backend_params"])))
    pd.testing.assert_frame_equal(_stable(a.steps), _stable(b.steps))


@needs_external
def test_a_failing_run_is_a_row(tmp_path):
    spec = _comparison(tmp_path, grid='"disturbance_scale" = [1.0, 400.0]')
    res = run_comparison(spec, tmp_path / "out", jobs=2, progress=False)
    assert len(res.runs) == 4
    failed = res.runs[res.runs["param:disturbance_scale"] == 400.0]
    assert (~failed["ok"].astype(bool)).all() and failed["error"].str.contains("EmptyBackwardSetError").all()
    assert res.runs[res.runs["param:disturbance_scale"] == 1.0]["ok"].all()


def test_dask_local_cluster_gives_the_same_tables(local_sweep):
    spec, tmp_path, local = local_sweep
    executor, client = dask_executor(n_workers=2, threads_per_worker=1, processes=True,
                                     dashboard_address=None)
    try:
        remote = run_comparison(spec, tmp_path / "dask", executor=executor, progress=False)
    finally:
        client.close()
    pd.testing.assert_frame_equal(_stable(local.runs.drop(columns=["backend_params"])),
                                  _stable(remote.runs.drop(columns=["backend_params"])))
    pd.testing.assert_frame_equal(_stable(local.steps), _stable(remote.steps))


def test_comparison_files_are_checked(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nstudy = "dubins"\nrunz = 1\n')
    with pytest.raises(StudyFileError, match="unknown key"):
        load_comparison(bad)
    bad.write_text('name = "x"\nstudy = "dubins"\n[[runs]]\nbackend = "zonotope"\n[grid]\n"spec.W" = [1]\n')
    with pytest.raises(StudyFileError, match="grid key"):
        load_comparison(bad)
    for shipped in ("zono_vs_cz", "all_backends"):
        comp = load_comparison(STUDIES / f"{shipped}.toml")
        assert comp.runs and comp.study_path.name == "dubins.toml"


def test_fraction_of_exact_divides_by_the_yardstick_per_k_and_grid_point():
    steps = pd.DataFrame({
        "run": ["e1", "e1", "z1", "z1", "e2", "e2", "z2", "z2"],
        "label": ["exact", "exact", "zono", "zono"] * 2,
        "param:disturbance_scale": [1.0] * 4 + [2.0] * 4,
        "k": [0, 1] * 4,
        "inscribed_radius_exact": [0.4, 0.5, 0.2, 0.25, 0.1, 0.2, 0.05, 0.2],
        "volume": [2.0, float("nan"), 1.0, float("nan"), 1.0, float("nan"), 0.25, float("nan")],
    })
    runs = pd.DataFrame({"run": ["e1", "z1", "e2", "z2"], "label": ["exact", "zono"] * 2})
    add_fraction_of_exact(runs, steps, "exact")
    assert steps["fraction_of_exact_radius"].tolist() == [1.0, 1.0, 0.5, 0.5, 1.0, 1.0, 0.5, 1.0]
    assert runs["fraction_of_exact_radius"].tolist() == [1.0, 0.5, 1.0, 0.5]
    assert runs["fraction_of_exact_volume"].tolist() == [1.0, 0.5, 1.0, 0.25]


def test_the_yardstick_is_the_exact_backend_or_a_named_run(tmp_path):
    # dubins.toml caps its H-polytopes: the all_backends run is inner, not a yardstick
    assert load_comparison(STUDIES / "all_backends.toml").exact is None
    assert load_comparison(STUDIES / "zono_vs_cz.toml").exact is None  # no exact backend in it
    uncapped = tmp_path / "uncapped.toml"
    uncapped.write_text(f'name = "u"\nstudy = "{(STUDIES / "dubins.toml").as_posix()}"\n'
                        '[[runs]]\nbackend = "zonotope"\n[[runs]]\nlabel = "capped"\nbackend = "hpolytope"\n'
                        '[[runs]]\nlabel = "exact"\nbackend = "hpolytope"\n'
                        'options = { max_facets = 0, max_vertices = 0 }\n')
    assert load_comparison(uncapped).exact == "exact"
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nstudy = "dubins"\nexact = "nope"\n[[runs]]\nbackend = "zonotope"\n')
    with pytest.raises(StudyFileError, match="not the label of a run"):
        load_comparison(bad)


def test_the_memory_cap_turns_a_runaway_allocation_into_a_memory_error():
    import numpy as np
    import resource

    from setreps.study import address_space_cap

    before = resource.getrlimit(resource.RLIMIT_AS)
    with open("/proc/self/statm") as f:
        used = int(f.read().split()[0]) * resource.getpagesize()
    with address_space_cap(used + 2**30):
        with pytest.raises(MemoryError):
            np.empty(2**31, dtype=np.uint8)
    assert resource.getrlimit(resource.RLIMIT_AS) == before
    np.empty(2**31, dtype=np.uint8)  # restored: the same allocation succeeds


class _OneWorkerDies:
    """An executor whose first submission dies like a worker killed by the OOM killer."""

    def __init__(self):
        from concurrent.futures import ThreadPoolExecutor

        self.pool, self.count = ThreadPoolExecutor(1), 0

    def submit(self, fn, *args):
        from concurrent.futures import Future
        from concurrent.futures.process import BrokenProcessPool

        self.count += 1
        if self.count == 1:
            future = Future()
            future.set_exception(BrokenProcessPool("a process in the pool was terminated abruptly"))
            return future
        return self.pool.submit(fn, *args)


@needs_external
def test_a_dead_worker_is_a_row_and_the_sweep_goes_on(tmp_path):
    spec = _comparison(tmp_path, grid='"backward.epsilon" = [0.2]')
    res = run_comparison(spec, tmp_path / "out", executor=_OneWorkerDies(), progress=False)
    assert len(res.runs) == 2
    dead, alive = res.runs.iloc[0], res.runs.iloc[1]
    assert not dead["ok"] and "worker process died" in dead["error"] and "BrokenProcessPool" in dead["error"]
    assert alive["ok"] and alive["unsafe"] == 0
    assert set(res.steps["label"]) == {alive["label"]}


def test_memory_limit_key_is_checked(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nstudy = "dubins"\nmemory_limit_gb = "lots"\n[[runs]]\nbackend = "zonotope"\n')
    with pytest.raises(StudyFileError, match="memory_limit_gb"):
        load_comparison(bad)
    bad.write_text('name = "x"\nstudy = "dubins"\nmemory_limit_gb = 0\n[[runs]]\nbackend = "zonotope"\n')
    assert load_comparison(bad).memory_limit_gb is None
    assert load_comparison(STUDIES / "zono_vs_cz.toml").memory_limit_gb > 0


def test_runs_on_several_studies_in_one_comparison(tmp_path):
    """A run may name its own study (the library's six studies in one file); the tables say
    which study each row is, and fraction of exact, which compares runs k by k, needs one study."""
    from setreps.study import load_comparison, run_comparison

    library = load_comparison(STUDIES / "library.toml")
    specs = library.specs(tmp_path)
    assert len(specs) == 30 and library.exact is None
    assert {Path(s.study_path).stem for s in specs} == {"arm2", "kinematic_car", "laub_loomis", "platoon",
                                                         "quadrotor12", "unicycle"}
    spec = tmp_path / "two.toml"
    spec.write_text(f'name = "two"\nstudy = "{STUDIES / "dubins.toml"}"\nrollouts = 2\n'
                    '[[runs]]\nlabel = "dubins zonotope"\nbackend = "zonotope"\n'
                    '[[runs]]\nlabel = "car box"\nbackend = "box"\n'
                    f'study = "{STUDIES / "library" / "kinematic_car.toml"}"\n')
    res = run_comparison(spec, tmp_path / "out", jobs=1)
    rows = res.runs.set_index("label")
    assert rows.loc["dubins zonotope", "study"] == "dubins" and rows.loc["car box", "study"] == "kinematic_car"
    assert rows.loc["dubins zonotope", "N"] == 259 and rows.loc["car box", "N"] == 300
    assert set(res.steps["study"]) == {"dubins", "kinematic_car"}
    spec.write_text(spec.read_text().replace('rollouts = 2\n', 'rollouts = 2\nexact = "car box"\n'))
    with pytest.raises(StudyFileError, match="same study"):
        load_comparison(spec)
