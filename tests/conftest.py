"""Shared fixtures: the paper's Dubins system, and the external trajectories of the authors'
group (read in place from shared/external; tests that need them skip where it is absent)."""

from __future__ import annotations

import os
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # as the CLI does
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from setreps.studyfile import load_study  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
STUDIES = ROOT / "studies"
EXTERNAL_FILES = {
    "dubins_xu_61": "Trajectory_Dubin_Car.mat",
    "dubins_xu_67_111_ll": "Trajectory_Dubin_Car_111_ll.mat",
    "dubins_xu_73_222_lu": "Trajectory_Dubin_Car_222_lu.mat",
}


def find_external() -> Path | None:
    """shared/external: $SETREPS_EXTERNAL, else a shared/external beside an ancestor of the
    repository (the layout of this workplace and of CI), else None."""
    env = os.environ.get("SETREPS_EXTERNAL")
    if env:
        return Path(env) if Path(env).is_dir() else None
    for parent in [ROOT, *ROOT.parents]:
        candidate = parent / "shared" / "external"
        if candidate.is_dir():
            return candidate
    return None


EXTERNAL = find_external()
needs_external = pytest.mark.skipif(
    EXTERNAL is None, reason="shared/external (someone else's trajectories) is not beside this checkout")


def external_study(name: str):
    """The study file studies/external/NAME.toml, with its trajectory read from wherever
    shared/external was found (skips the test where it was not)."""
    if EXTERNAL is None:
        pytest.skip("shared/external (someone else's trajectories) is not beside this checkout")
    study = load_study(STUDIES / "external" / f"{name}.toml")
    study.nominal["file"] = EXTERNAL / EXTERNAL_FILES[name]
    return study


@pytest.fixture(scope="session")
def dubins_study():
    return load_study(STUDIES / "dubins.toml")


@pytest.fixture(scope="session")
def dubins_system(dubins_study):
    return dubins_study.system


@pytest.fixture(scope="session")
def ext_problem():
    """The 61-step external Dubins problem (tubes and linearization)."""
    if EXTERNAL is None:
        pytest.skip("shared/external is not beside this checkout")
    from setreps.run import build_problem

    return build_problem(external_study("dubins_xu_61"))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
