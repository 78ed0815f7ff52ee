import numpy as np
import pycolmap
import pytest
from scipy.spatial.transform import Rotation

from locbench.geometry import (
    Pose,
    look_at,
    mean_pose,
    normalize_quat,
    quat_to_rotmat,
    quat_wxyz_to_xyzw,
    quat_xyzw_to_wxyz,
    rotation_angle_deg,
    rotation_error_deg,
    rotmat_to_quat,
    translation_error_m,
)


def random_pose(rng) -> Pose:
    return Pose(Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(), rng.normal(size=3))


def test_quaternion_matches_scipy_and_round_trips():
    rng = np.random.default_rng(0)
    for _ in range(50):
        rot = Rotation.random(random_state=rng.integers(1 << 31))
        q_wxyz = quat_xyzw_to_wxyz(rot.as_quat())
        np.testing.assert_allclose(quat_to_rotmat(q_wxyz), rot.as_matrix(), atol=1e-12)
        back = rotmat_to_quat(rot.as_matrix())
        assert back[0] >= 0
        np.testing.assert_allclose(back, normalize_quat(q_wxyz), atol=1e-12)


def test_rotmat_to_quat_is_stable_at_180_degrees():
    for axis in np.eye(3):
        rotation = Rotation.from_rotvec(np.pi * axis).as_matrix()
        q = rotmat_to_quat(rotation)
        np.testing.assert_allclose(quat_to_rotmat(q), rotation, atol=1e-12)
        assert abs(q[0]) < 1e-12


def test_zero_quaternion_is_rejected():
    with pytest.raises(ValueError):
        normalize_quat([0, 0, 0, 0])


def test_centre_inverse_and_composition():
    rng = np.random.default_rng(1)
    a, b = random_pose(rng), random_pose(rng)
    np.testing.assert_allclose(a.transform(a.centre[None])[0], 0, atol=1e-12)
    np.testing.assert_allclose((a @ a.inverse()).matrix(), np.eye(4), atol=1e-12)
    np.testing.assert_allclose((a @ b).matrix(), a.matrix() @ b.matrix(), atol=1e-12)
    np.testing.assert_allclose(a.inverse().matrix(), np.linalg.inv(a.matrix()), atol=1e-12)


def test_cambridge_and_camera_to_world_constructors_agree():
    rng = np.random.default_rng(2)
    pose = random_pose(rng)
    from_label = Pose.from_centre_quat(pose.centre, pose.quat)
    from_matrix = Pose.from_world_from_cam_matrix(pose.inverse().matrix())
    for other in (from_label, from_matrix):
        np.testing.assert_allclose(other.matrix(), pose.matrix(), atol=1e-12)


def test_pycolmap_round_trip_converts_quaternion_order():
    rng = np.random.default_rng(3)
    pose = random_pose(rng)
    rigid = pose.to_pycolmap()
    # pycolmap stores (x, y, z, w); ours is (w, x, y, z).
    np.testing.assert_allclose(np.asarray(rigid.rotation.quat), quat_wxyz_to_xyzw(pose.quat))
    point = rng.normal(size=3)
    np.testing.assert_allclose(rigid * point, pose.transform(point[None])[0], atol=1e-12)
    np.testing.assert_allclose(Pose.from_pycolmap(rigid).matrix(), pose.matrix(), atol=1e-12)
    assert isinstance(rigid, pycolmap.Rigid3d)


def test_pose_errors_hand_built_cases():
    identity = Pose.identity()
    assert translation_error_m(identity, identity) == 0
    assert rotation_error_deg(identity, identity) == 0
    quarter = Pose(Rotation.from_euler("z", 90, degrees=True).as_matrix(), np.zeros(3))
    assert rotation_error_deg(quarter, identity) == pytest.approx(90, abs=1e-12)
    shifted = Pose(np.eye(3), [0, 0, -2.0])  # centre at (0, 0, 2)
    assert translation_error_m(shifted, identity) == pytest.approx(2.0)
    # A quaternion and its negation are the same rotation.
    q = np.array([0.5, 0.5, -0.5, 0.5])
    assert (
        rotation_error_deg(Pose.from_quat_t(q, np.zeros(3)), Pose.from_quat_t(-q, np.zeros(3))) == 0
    )


@pytest.mark.parametrize("angle_deg", [1e-6, 1e-3, 0.5, 90.0, 179.9, 179.9999, 180.0])
def test_rotation_angle_is_accurate_near_0_and_180(angle_deg):
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    rotation = Rotation.from_rotvec(np.radians(angle_deg) * axis).as_matrix()
    assert rotation_angle_deg(rotation) == pytest.approx(angle_deg, rel=1e-6, abs=1e-9)


def test_mean_pose_of_symmetric_poses():
    yaw = [Rotation.from_euler("z", a, degrees=True).as_matrix() for a in (-20, 20)]
    poses = [Pose(r, -r @ c) for r, c in zip(yaw, ([0, 0, 0], [2, 0, 0]), strict=True)]
    mean = mean_pose(poses)
    np.testing.assert_allclose(mean.centre, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(mean.R, np.eye(3), atol=1e-12)


def test_look_at_points_the_optical_axis():
    pose = look_at([1, 2, 3], [1, 5, 3])
    target_cam = pose.transform(np.array([[1, 5, 3.0]]))[0]
    np.testing.assert_allclose(target_cam, [0, 0, 3], atol=1e-12)
    up_cam = pose.R @ np.array([0, 0, 1.0])
    assert up_cam[1] < 0  # world up is image up (camera y points down)
