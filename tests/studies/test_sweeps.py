"""A study's swept and listed options are checked before anything runs: a value that is
not a number of the option's kind, out of range or repeated is a one-line option error."""

import pytest
from runfolders import assert_one_error, call


@pytest.mark.parametrize(
    ("study", "assignment", "needle"),
    [
        ("delta", "deltas=[0,0]", "0.0 is listed twice"),
        ("delta", "deltas=[0.02, 2e-2]", "0.02 is listed twice"),
        ("delta", "deltas=[1e-7, 1.0000001e-7]", "runs/delta1e-07"),
        ("delta", "deltas=['a']", "expected a list of finite numbers"),
        ("delta", "deltas=[-1]", "got -1"),
        ("delta", "deltas=[True]", "expected a list of finite numbers"),
        ("delta", "deltas=[]", "needs a list"),
        ("seq-length", "windows=[3,3]", "3 is listed twice"),
        ("seq-length", "windows=[2.5]", "whole numbers >= 1"),
        ("seq-length", "windows=[0]", "got 0"),
        ("seq-length", "localizers=['lstm', 'lstm']", "'lstm' is listed twice"),
        ("fov", "cameras=['fisheye-180', 'fisheye-180']", "'fisheye-180' is listed twice"),
        ("fov", "worlds=['indoor', 'indoor']", "'indoor' is listed twice"),
        ("fov", "localizers=['posenet', 'posenet']", "'posenet' is listed twice"),
        ("occlusion", "localizers=['lstm', 'lstm']", "'lstm' is listed twice"),
    ],
)
def test_bad_sweep_values_are_one_option_error_and_leave_no_folder(
    tmp_path, capsys, study, assignment, needle
):
    out = tmp_path / "study"
    code, _, err = call(
        capsys, "study", study, "--out", out, "--workdir", tmp_path / "cache", "--set", assignment
    )
    option = assignment.split("=")[0]
    assert_one_error(code, err, f"option --set {option}:", needle)
    assert not out.exists() and not (tmp_path / "cache").exists()
