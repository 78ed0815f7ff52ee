"""Mapping pieces: pair selection, descriptor matching, the pycolmap pose convention."""

import numpy as np
import pycolmap

from baselines.structure.mapping import match_descriptors, select_pairs
from locbench.geometry import Pose, look_at


def test_pose_round_trip_through_pycolmap():
    pose = look_at([1.0, 2.0, 3.0], [4.0, -1.0, 2.5])
    rigid = pose.to_pycolmap()
    w, x, y, z = pose.quat
    np.testing.assert_allclose(np.asarray(rigid.rotation.quat), [x, y, z, w], atol=1e-12)
    np.testing.assert_allclose(np.asarray(rigid.matrix()), pose.matrix()[:3], atol=1e-12)
    back = Pose.from_pycolmap(rigid)
    np.testing.assert_allclose(back.R, pose.R, atol=1e-12)
    np.testing.assert_allclose(back.t, pose.t, atol=1e-12)
    # pycolmap maps a world point into the camera exactly as Pose.transform does.
    point = np.array([0.3, -0.7, 5.0])
    np.testing.assert_allclose(rigid * point, pose.transform(point[None])[0], atol=1e-12)
    # And an image registered with this pose reports the same camera centre.
    image = pycolmap.Image(name="a.png", camera_id=1, image_id=1)
    reconstruction = pycolmap.Reconstruction()
    camera = pycolmap.Camera(model="PINHOLE", width=10, height=10, params=[5, 5, 5, 5])
    camera.camera_id = 1
    reconstruction.add_camera_with_trivial_rig(camera)
    reconstruction.add_image_with_trivial_frame(image, rigid)
    np.testing.assert_allclose(
        np.asarray(reconstruction.image(1).projection_center()), pose.centre, atol=1e-12
    )


def test_select_pairs_sequential_and_spatial():
    poses = [look_at([i, 0.0, 0.0], [i, 1.0, 0.0]) for i in range(6)]
    poses.append(look_at([0.1, 0.0, 0.0], [0.1, -1.0, 0.0]))  # near image 0, facing away
    sequences = np.array([0, 0, 0, 1, 1, 1, 1])
    pairs = select_pairs(sequences, poses, sequential=1, spatial=0, max_angle_deg=90)
    assert pairs.tolist() == [[0, 1], [1, 2], [3, 4], [4, 5], [5, 6]]  # never across sequences
    pairs = select_pairs(sequences, poses, sequential=0, spatial=1, max_angle_deg=90)
    assert [2, 3] in pairs.tolist()  # nearest camera, other sequence
    assert not any(6 in p and 0 in p for p in pairs.tolist())  # opposite view direction
    assert len({tuple(p) for p in pairs.tolist()}) == len(pairs)


def test_match_descriptors_recovers_a_permutation():
    rng = np.random.default_rng(0)
    d1 = rng.random((50, 128)).astype(np.float32) ** 4
    permutation = rng.permutation(50)
    d2 = d1[permutation] + 0.01 * rng.random((50, 128)).astype(np.float32)
    matches = match_descriptors(d1 * 255, d2 * 255)
    assert len(matches) == 50
    assert np.all(permutation[matches[:, 1]] == matches[:, 0])
    # A descriptor with two equal candidates fails the ratio test.
    ambiguous = match_descriptors(d1[:1], np.vstack([d1[:1], d1[:1]]))
    assert len(ambiguous) == 0
