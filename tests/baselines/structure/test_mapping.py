"""Mapping pieces: pair selection, descriptor matching, the pycolmap pose convention."""

import numpy as np
import pycolmap

from baselines.structure.features import normalized_descriptors
from baselines.structure.mapping import (
    MAPPING_DEFAULTS,
    _pipeline_options,
    match_descriptors,
    match_unit_descriptors,
    select_pairs,
)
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


def _reference_matches(d1, d2, max_ratio, max_distance, cross_check):
    """The rule written plainly: argmax both ways over the whole similarity matrix."""
    s = normalized_descriptors(d1) @ normalized_descriptors(d2).T
    rows = np.arange(len(s))
    best12 = np.argmax(s, axis=1)
    first = s[rows, best12]
    second = np.where(np.arange(s.shape[1]) == best12[:, None], -np.inf, s).max(axis=1)
    d_first, d_second = (np.arccos(np.clip(x, -1.0, 1.0)) for x in (first, second))
    keep = (d_first < max_distance) & (d_first < max_ratio * d_second)
    if cross_check:
        keep &= np.argmax(s, axis=0)[best12] == rows
    idx = np.flatnonzero(keep)
    return np.stack([idx, best12[idx]], axis=1).astype(np.uint32)


def test_matching_equals_the_plain_rule_with_ties_and_both_checks():
    rng = np.random.default_rng(3)
    for trial in range(20):
        n1, n2 = rng.integers(2, 120, size=2)
        d1 = rng.integers(0, 256, size=(n1, 128)).astype(np.uint8)
        d2 = np.vstack(
            [d1[rng.integers(0, n1, size=n2 // 2)], rng.integers(0, 256, (n2 - n2 // 2, 128))]
        )
        d2 = d2.astype(np.uint8)
        d2[rng.random(d2.shape) < 0.05] //= 2  # near duplicates, and exact duplicates (ties)
        d1[: n1 // 4] = d1[0]  # equal rows in image 1: column ties for the back check
        for cross_check in (True, False):
            for ratio, distance in ((0.8, 0.7), (1.0, 4.0)):
                ours = match_descriptors(d1, d2, ratio, distance, cross_check)
                plain = _reference_matches(d1, d2, ratio, distance, cross_check)
                np.testing.assert_array_equal(ours, plain, err_msg=f"trial {trial}")
    unit = normalized_descriptors(d1), normalized_descriptors(d2)
    np.testing.assert_array_equal(match_unit_descriptors(*unit), match_descriptors(d1, d2))


def test_triangulation_refinements_reach_pycolmap_only_when_triangulating():
    conf = {**MAPPING_DEFAULTS, "triangulation_refinements": 2}
    assert _pipeline_options(conf, seed=0, threads=1).ba_global_max_refinements == 2
    incremental = _pipeline_options({**conf, "mapping": "incremental"}, seed=0, threads=1)
    default = pycolmap.IncrementalPipelineOptions().ba_global_max_refinements
    assert incremental.ba_global_max_refinements == default
