"""Scoring (locbench.evaluation): a scene's scale applied where ground truth and
estimates meet."""

from __future__ import annotations

import dataclasses

import numpy as np

from locbench import evaluation
from locbench.geometry import Pose
from locbench.metrics import recall_key
from locbench.results import PoseLine
from locbench.testing import tiny_scene


def _offset_poses(scene) -> dict[str, PoseLine]:
    """Each test frame's pose moved off its ground truth by a rotation about the camera
    axis and a camera-centre offset of its own, as a results file gives them."""
    out = {}
    for i, frame in enumerate(scene.test_frames):
        angle = 0.05 * (i + 1)
        spin = Pose.from_quat_t(np.array([np.cos(angle), 0, 0, np.sin(angle)]), np.zeros(3))
        gt = frame.cam_from_world
        # an estimate whose centre is the truth's plus (0.25 (i + 1), -0.5, 0.125)
        moved = spin @ gt
        centre = gt.centre + np.array([0.25 * (i + 1), -0.5, 0.125])
        estimate = Pose(moved.R, -moved.R @ centre)
        out[frame.name] = PoseLine(frame.name, estimate.quat, estimate.t, i + 1)
    return out


def test_metres_per_unit_scales_the_translation_errors_exactly(tmp_path):
    """Ground truth and estimates both multiplied by the scene's scale: every translation
    error scales by the factor exactly (a power of two), rotations do not change."""
    scene = tiny_scene(tmp_path / "Cambridge")
    poses = _offset_poses(scene)
    plain = evaluation.results_table(scene, poses)
    for factor in (4.0, 0.125):
        scaled_scene = dataclasses.replace(scene, metres_per_unit=factor)
        scaled = evaluation.results_table(scaled_scene, poses)
        np.testing.assert_array_equal(
            scaled["translation_error_m"], factor * plain["translation_error_m"]
        )
        np.testing.assert_array_equal(scaled["rotation_error_deg"], plain["rotation_error_deg"])
        # the poses stay the scene's own (poses.txt and the kapture export are in its frame)
        columns = ["tx", "ty", "tz", "cx", "cy", "cz", "gt_tx", "gt_ty", "gt_tz"]
        np.testing.assert_array_equal(scaled[columns], plain[columns])
        summary, before = evaluation.score(scaled), evaluation.score(plain)
        assert summary["median_translation_m"] == factor * before["median_translation_m"]
        assert summary["median_rotation_deg"] == before["median_rotation_deg"]


def test_a_non_metric_score_recalls_only_the_thresholds_given(tmp_path):
    scene = tiny_scene(tmp_path / "Cambridge")
    table = evaluation.results_table(scene, _offset_poses(scene))
    metric = evaluation.score(table, [(1.0, 10.0)])
    assert recall_key(0.25, 2.0) in metric and recall_key(1.0, 10.0) in metric
    model_units = evaluation.score(table, [(1.0, 10.0)], metric=False)
    assert [k for k in model_units if k.startswith("recall_")] == [recall_key(1.0, 10.0)]
    assert model_units[recall_key(1.0, 10.0)] == metric[recall_key(1.0, 10.0)]
