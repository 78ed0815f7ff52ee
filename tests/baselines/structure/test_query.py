"""Query side: prioritized search, RANSAC solvers, and the 12-inlier gate."""

import numpy as np
import pytest

from baselines.structure import gate_prediction
from baselines.structure.index import MapIndex, VocabularyTree
from baselines.structure.query import (
    angular_errors,
    dlt_pose,
    estimate_pose_dlt,
    estimate_pose_p3p,
    passes_gate,
    prioritized_search,
    reprojection_errors,
)
from locbench.cameras import EquidistantFisheyeCamera, PinholeCamera
from locbench.geometry import Pose, look_at, rotation_error_deg, translation_error_m

CAMERA = PinholeCamera.from_fov(640, 480, 70.0)


def visible_points(pose: Pose, camera, count: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """``count`` world points (N, 3) in view and their exact pixels (N, 2)."""
    uv = rng.uniform([20, 20], [camera.width - 20, camera.height - 20], size=(count, 2))
    rays = camera.unproject(uv)
    points_cam = rays * rng.uniform(3.0, 15.0, size=(count, 1))
    return pose.inverse().transform(points_cam), uv


def with_outliers(points3d, uv, outliers: int, rng):
    """Append correspondences whose pixel is unrelated to their point (far off)."""
    fake3d = rng.uniform(-20, 20, size=(outliers, 3)) + [0, 0, 30]
    fake_uv = rng.uniform([0, 0], [CAMERA.width, CAMERA.height], size=(outliers, 2))
    return np.vstack([points3d, fake3d]), np.vstack([uv, fake_uv])


POSE = look_at([1.0, -2.0, 1.5], [3.0, 5.0, 1.0])


@pytest.mark.parametrize("solver", ["p3p", "dlt"])
@pytest.mark.parametrize("true_inliers, localized", [(11, False), (12, True)])
def test_gate_counts_true_inliers(solver, true_inliers, localized):
    rng = np.random.default_rng(true_inliers)
    points3d, uv = visible_points(POSE, CAMERA, true_inliers, rng)
    points3d, uv = with_outliers(points3d, uv, 40, rng)
    if solver == "p3p":
        estimate = estimate_pose_p3p(uv, points3d, CAMERA, 4.0, seed=0)
    else:
        estimate = estimate_pose_dlt(uv, points3d, CAMERA, 4.0, seed=0)
    assert estimate.cam_from_world is not None  # RANSAC found the pose either way ...
    assert translation_error_m(estimate.cam_from_world, POSE) < 1e-3
    assert estimate.inliers == true_inliers
    prediction = gate_prediction(estimate, 12, time_s=0.0)
    # ... but with 11 inliers the query is not localized, and no pose is given.
    assert prediction.localized is localized
    assert prediction.info["inliers"] == true_inliers
    if not localized:
        assert prediction.cam_from_world is None


def test_refinement_loss_scale_discounts_near_inliers():
    """Matches 2-3.5 px off, all the same way, pass the 4 px RANSAC threshold; the
    refinement's Cauchy loss at 0.25 px (the default) lets the exact ones set the pose,
    at 4 px the biased ones drag it along."""
    rng = np.random.default_rng(3)
    points3d, uv = visible_points(POSE, CAMERA, 120, rng)
    uv = uv + rng.normal(0.0, 0.1, uv.shape)
    uv[:40] += rng.uniform(2.0, 3.5, size=(40, 1)) * [0.8, 0.6]
    errors = {}
    for scale in (0.25, 4.0):
        estimate = estimate_pose_p3p(uv, points3d, CAMERA, 4.0, seed=0, refine_loss_scale_px=scale)
        assert estimate.inliers >= 110  # the biased matches are RANSAC inliers either way
        errors[scale] = translation_error_m(estimate.cam_from_world, POSE)
    assert errors[0.25] < 0.5 * errors[4.0]


def test_gate_function_directly():
    from baselines.structure.query import PoseEstimate

    mask = np.zeros(30, bool)
    mask[:11] = True
    assert not passes_gate(PoseEstimate(POSE, mask), 12)
    mask[11] = True
    assert passes_gate(PoseEstimate(POSE, mask), 12)
    assert not passes_gate(PoseEstimate(None, mask), 12)  # no model, no pose


def test_dlt_handles_rays_beyond_90_degrees():
    camera = EquidistantFisheyeCamera.from_fov(400, 400, 180.0)
    rng = np.random.default_rng(3)
    theta = np.radians(rng.uniform(0, 110, 40))  # some rays point backwards
    phi = rng.uniform(0, 2 * np.pi, 40)
    rays = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)
    points3d = POSE.inverse().transform(rays * rng.uniform(2, 10, (40, 1)))
    pose = dlt_pose(rays, points3d)
    assert translation_error_m(pose, POSE) < 1e-8
    assert rotation_error_deg(pose, POSE) < 1e-6
    assert angular_errors(pose, rays, points3d).max() < 1e-8
    uv, _ = camera.project(POSE.transform(points3d))
    estimate = estimate_pose_dlt(uv, points3d, camera, 2.0, seed=0)
    assert estimate.inliers == 40  # every ray, including those more than 90° off axis


def test_dlt_recovers_the_pose_exactly_from_six_pinhole_points():
    rng = np.random.default_rng(7)
    points3d, uv = visible_points(POSE, CAMERA, 6, rng)  # the minimal sample
    pose = dlt_pose(CAMERA.unproject(uv), points3d)
    assert translation_error_m(pose, POSE) < 1e-8
    assert rotation_error_deg(pose, POSE) < 1e-6
    assert reprojection_errors(pose, uv, points3d, CAMERA).max() < 1e-6
    # Far from the origin (Hartley normalization keeps the system conditioned).
    shift = np.array([500.0, -300.0, 40.0])
    moved = Pose(POSE.R, POSE.t - POSE.R @ shift)
    pose = dlt_pose(CAMERA.unproject(uv), points3d + shift)
    assert translation_error_m(pose, moved) < 1e-6


def test_dlt_ransac_with_the_paper_threshold_rejects_outliers():
    rng = np.random.default_rng(8)
    points3d, uv = visible_points(POSE, CAMERA, 40, rng)
    uv = uv + rng.normal(0, 0.5, uv.shape)  # half-pixel noise on the true matches
    points3d, uv = with_outliers(points3d, uv, 60, rng)  # 60 % outliers
    estimate = estimate_pose_dlt(uv, points3d, CAMERA, np.sqrt(10.0), seed=0, refine=False)
    assert translation_error_m(estimate.cam_from_world, POSE) < 0.05
    assert rotation_error_deg(estimate.cam_from_world, POSE) < 0.5
    assert estimate.inlier_mask[:40].sum() >= 38  # nearly every true match ...
    assert estimate.inlier_mask[40:].sum() <= 1  # ... and (almost) no outlier
    error = reprojection_errors(estimate.cam_from_world, uv, points3d, CAMERA)
    np.testing.assert_array_equal(estimate.inlier_mask, error**2 < 10.0)  # ACG's rule


def test_reprojection_errors_reject_points_behind_a_pinhole():
    points3d, uv = visible_points(POSE, CAMERA, 5, np.random.default_rng(9))
    behind = POSE.inverse().transform(-POSE.transform(points3d))  # mirrored through the centre
    error = reprojection_errors(POSE, np.vstack([uv, uv]), np.vstack([points3d, behind]), CAMERA)
    assert error[:5].max() < 1e-6 and np.all(np.isinf(error[5:]))


def test_prioritized_search_ratio_test_uniqueness_and_early_stop():
    rng = np.random.default_rng(0)
    base = rng.normal(size=(6, 128)).astype(np.float32)
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    # Points 0..5, one descriptor each, all in one word; point 5 duplicates point 4's
    # descriptor, so a query for 4 is ambiguous and must fail the ratio test.
    descriptors = base.copy()
    descriptors[5] = descriptors[4]
    uint8 = np.clip(np.round((descriptors + 1) * 100), 0, 255).astype(np.uint8)
    vocabulary = VocabularyTree(
        np.zeros((1, 128), np.float32), np.zeros((1, 128), np.float32), np.array([0, 1])
    )
    index = MapIndex.from_vocabulary(np.zeros((6, 3)), uint8, np.arange(6), vocabulary)
    unit_rows = index.unit_slice(0, len(index.descriptors))
    queries = unit_rows[np.argsort(index.descriptor_point)]  # exact copies
    near = queries[0] + 0.02 * rng.normal(size=128).astype(np.float32)
    near /= np.linalg.norm(near)
    unit = np.vstack([near, queries[:5]]).astype(np.float32)  # features 0 and 1 both match point 0
    words = np.zeros(len(unit), np.int64)
    found = prioritized_search(unit, words, index, ratio=0.7, max_correspondences=0)
    by_point = dict(zip(found.point.tolist(), found.feature.tolist(), strict=True))
    assert 4 not in by_point  # ambiguous: nearest other point is as close
    assert by_point[0] == 1  # the exact copy is closer than the perturbed one
    assert set(by_point) == {0, 1, 2, 3}
    stopped = prioritized_search(unit, words, index, ratio=0.7, max_correspondences=2)
    assert len(stopped) == 2
