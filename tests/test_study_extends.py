"""``extends``: a study file as a variant of another (setreps.studyfile.read_study_data)."""
from __future__ import annotations

import numpy as np
import pytest

from setreps.errors import StudyFileError
from setreps.studyfile import load_study
from setreps.trajectory import NominalTrajectory

from .conftest import STUDIES


def _variant(tmp_path, text: str, name: str = "variant.toml"):
    path = tmp_path / name
    path.write_text(f'extends = "{STUDIES / "dubins.toml"}"\n' + text)
    return path


def test_a_variant_replaces_key_by_key_and_keeps_the_rest(tmp_path):
    base = load_study("dubins")
    variant = load_study(_variant(tmp_path, 'name = "dubins_slow"\n[backward]\nepsilon = 0.05\n'
                                            '[system.parameters]\ntau = 0.02\n'))
    assert variant.name == "dubins_slow"
    assert variant.backward["epsilon"] == 0.05
    assert variant.backward["order"] == base.backward["order"]  # kept from the base
    assert variant.backward["delta_sc"] == base.backward["delta_sc"]
    # tau enters the disturbance expressions of the base's [spec]
    np.testing.assert_allclose(variant.spec.w, 2 * base.spec.w)
    # the base's nominal file stays relative to the base file
    assert variant.nominal["file"] == base.nominal["file"]


def test_a_nominal_file_is_relative_to_the_file_that_names_it(tmp_path):
    variant = load_study(_variant(tmp_path, '[nominal]\nfile = "mine.npz"\n'))
    assert variant.nominal["file"] == (tmp_path / "mine.npz").resolve()


def test_circular_and_missing_bases_are_named(tmp_path):
    (tmp_path / "a.toml").write_text('extends = "b.toml"\nname = "a"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\nname = "b"\n')
    with pytest.raises(StudyFileError, match="circular"):
        load_study(tmp_path / "a.toml")
    (tmp_path / "c.toml").write_text('extends = "nowhere.toml"\nname = "c"\n')
    with pytest.raises(StudyFileError, match="nowhere.toml.*does not exist"):
        load_study(tmp_path / "c.toml")


def test_the_long_horizon_benchmark_study_is_the_library_quadrotor_in_1000_steps():
    long = load_study(STUDIES / "bench" / "quadrotor12_n1000.toml")
    short = load_study(STUDIES / "library" / "quadrotor12.toml")
    assert long.system.n == short.system.n == 12
    assert long.spec.target.lo.tolist() == short.spec.target.lo.tolist()
    traj = NominalTrajectory.load(long.nominal["file"])
    assert traj.N == 1000
    traj.validate(long.system, long.spec)  # eq. (2) for the variant's own f (tau = 0.006)
