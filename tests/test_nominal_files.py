"""Nominal trajectory files as a study reads them: a MATLAB file's own boxes against the study
file's [spec], and missing files."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
from scipy.io import savemat

from setreps.errors import InputError, SpecError, StudyFileError
from setreps.run import load_nominal
from setreps.spec import ReachAvoidSpec
from setreps.studyfile import parse_study
from setreps.trajectory import FILE_SPEC_RTOL, NominalTrajectory, load_mat, spec_differences

from .conftest import EXTERNAL_FILES, external_study, needs_external

# A 2-state integrator x+ = x + u walking from (1, 1) to (4, 4) below an obstacle.
STUDY = {
    "name": "integrator_mat",
    "system": {"states": ["x1", "x2"], "inputs": ["u1", "u2"], "dynamics": ["x1 + u1", "x2 + u2"]},
    "spec": {"operating": [[0, 5], [0, 5]], "unsafe": [[[0, 1], [3, 5]]], "target": [[3.5, 5], [3.5, 5]],
             "initial": [[1, 1], [1, 1]], "inputs": [[-1, 1], [-0.5, 0.5]]},
    "nominal": {"file": "nominal.mat"},
}
MAT = {
    "X": np.array([[1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0], [1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0]]),
    "Trajectory_input": np.full((2, 6), 0.5),
    "X0": np.array([[1.0], [1.0]]), "Xsl": np.array([[0.0], [0.0]]), "Xsu": np.array([[5.0], [5.0]]),
    "Xtl": np.array([[3.5], [3.5]]), "Xtu": np.array([[5.0], [5.0]]),
    "XulArray": np.array([[0.0], [3.0]]), "XuuArray": np.array([[1.0], [5.0]]),
    "Ul": np.array([[-1.0], [-0.5]]), "Uu": np.array([[1.0], [0.5]]),
}


def _study(tmp_path: Path, spec_edit: dict | None = None, nominal_edit: dict | None = None,
           mat_edit: dict | None = None):
    """The integrator study with its nominal written to tmp_path/nominal.mat; ``spec_edit``
    replaces [spec] entries, ``nominal_edit`` [nominal] entries, ``mat_edit`` file variables."""
    data = copy.deepcopy(STUDY)
    data["spec"].update(spec_edit or {})
    data["nominal"].update(nominal_edit or {})
    savemat(tmp_path / "nominal.mat", {**MAT, **(mat_edit or {})})
    return parse_study(data, tmp_path / "study.toml")


def test_agreeing_file_loads(tmp_path):
    traj = load_nominal(_study(tmp_path))
    assert traj.N == 6 and np.array_equal(traj.x[-1], [4.0, 4.0])


def test_differing_input_box_is_named_with_both_values(tmp_path):
    study = _study(tmp_path, spec_edit={"inputs": [[-1, 1], [-0.5, 0.4]]})
    with pytest.raises(SpecError) as info:
        load_nominal(study)
    text = str(info.value)
    assert str((tmp_path / "nominal.mat").resolve()) in text
    assert ("U (inputs): upper bound of coordinate 2 is 0.5 in the file and 0.4 in the spec "
            "(differs by 0.1)") in text
    assert 'spec_from_file = "ignore"' in text
    assert "Xo" not in text and "unsafe" not in text  # only what differs


def test_every_differing_box_is_listed(tmp_path):
    study = _study(tmp_path, spec_edit={"operating": [[0, 6], [0, 5]], "initial": [[1, 1.2], [1, 1]],
                                        "unsafe": [[[0, 1], [3, 4.5]], [[4.5, 5], [0, 1]]]})
    lines = str(pytest.raises(SpecError, load_nominal, study).value).splitlines()[1:-1]
    assert [line.strip().split(":")[0] for line in lines] == [
        "Xo (operating)", "Xi (initial, the file's X0)", "unsafe boxes", "unsafe box 1"]
    assert "upper bound of coordinate 1 is 5.0 in the file and 6.0 in the spec" in lines[0]
    assert "upper bound of coordinate 1 is 1.0 in the file and 1.2 in the spec" in lines[1]
    assert "1 in the file, 2 in the spec" in lines[2]
    assert "upper bound of coordinate 2 is 5.0 in the file and 4.5 in the spec" in lines[3]


def test_rounding_below_the_tolerance_agrees(tmp_path):
    bump = 0.1 * FILE_SPEC_RTOL
    study = _study(tmp_path, mat_edit={"Xsu": np.array([[5.0 * (1 + bump)], [5.0]]),
                                       "Ul": np.array([[-1.0 - bump], [-0.5]])})
    assert load_nominal(study).N == 6
    study = _study(tmp_path, mat_edit={"Xsu": np.array([[5.0 * (1 + 10 * FILE_SPEC_RTOL)], [5.0]])})
    with pytest.raises(SpecError, match=r"Xo \(operating\): upper bound of coordinate 1"):
        load_nominal(study)


def test_ignore_runs_with_the_study_files_spec(tmp_path):
    study = _study(tmp_path, spec_edit={"inputs": [[-2, 2], [-1, 1]]}, nominal_edit={"spec_from_file": "ignore"})
    assert load_nominal(study).N == 6
    assert np.array_equal(study.spec.inputs.hi, [2.0, 1.0])


def test_unknown_spec_from_file_value(tmp_path):
    study = _study(tmp_path, nominal_edit={"spec_from_file": "accept"})
    with pytest.raises(StudyFileError, match=r"spec_from_file 'accept': expected one of \['check', 'ignore'\]"):
        load_nominal(study)


def test_npz_nominal_has_no_boxes_to_compare(tmp_path):
    traj = NominalTrajectory(MAT["X"].T, MAT["Trajectory_input"].T)
    traj.save(tmp_path / "nominal.npz")
    study = _study(tmp_path, spec_edit={"inputs": [[-2, 2], [-1, 1]]}, nominal_edit={"file": "nominal.npz"})
    assert np.array_equal(load_nominal(study).x, traj.x)


@needs_external
@pytest.mark.parametrize("name", sorted(EXTERNAL_FILES))
def test_external_studies_agree_with_their_files(name):
    """The three studies of someone else's trajectories state the boxes their files store."""
    study = external_study(name)
    _, boxes = load_mat(study.nominal["file"])
    assert spec_differences(boxes, study.spec) == []
    assert load_nominal(study).N == {"dubins_xu_61": 61, "dubins_xu_67_111_ll": 67,
                                     "dubins_xu_73_222_lu": 73}[name]


@needs_external
def test_external_study_with_another_input_box_fails():
    """dubins_xu_61's file stores U = [-0.5, 0.5] x [-0.3, 0.3]; in its [spec], the U of the
    other two files, [-0.4, 0.4] x [-0.25, 0.25], is refused at each of its four bounds."""
    study = external_study("dubins_xu_61")
    s = study.spec
    study.spec = ReachAvoidSpec(s.operating, s.unsafe, s.target, s.initial,
                                external_study("dubins_xu_67_111_ll").spec.inputs, s.disturbance)
    with pytest.raises(SpecError) as info:
        load_nominal(study)
    lines = str(info.value).splitlines()[1:-1]
    assert len(lines) == 4 and all(line.strip().startswith("U (inputs)") for line in lines)


@pytest.mark.parametrize("name, doing", [("gone.mat", "cannot read MATLAB file"),
                                         ("gone.npz", "cannot read a nominal trajectory from")])
def test_missing_file_says_so_with_its_absolute_path(tmp_path, monkeypatch, name, doing):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError) as info:
        NominalTrajectory.load(Path("sub") / name)
    assert str(info.value) == f"{doing} {tmp_path.resolve() / 'sub' / name}: the file does not exist"


def test_missing_study_nominal_file(tmp_path):
    study = _study(tmp_path, nominal_edit={"file": "elsewhere/nominal.mat"})
    with pytest.raises(InputError, match="the file does not exist") as info:
        load_nominal(study)
    assert str((tmp_path / "elsewhere" / "nominal.mat").resolve()) in str(info.value)
    assert "Reader needs file name" not in str(info.value)
