"""The training features' COLMAP database: the streamed map equals an in-memory one,
and a half-written database is detected and rebuilt."""

import numpy as np
import pytest

from baselines.structure import SfmSiftLocalizer
from baselines.structure.database import PARTIAL_SUFFIX, FeatureStore, write_cameras, write_image
from baselines.structure.index import MapIndex
from baselines.structure.localizer import vocabulary_size
from baselines.structure.mapping import (
    _model_from_reconstruction,
    _pipeline_options,
    _triangulate_known_poses,
    known_pose_reconstruction,
    pycolmap_cameras_of,
    select_pairs,
    verify_pairs,
)
from locbench.localizer import RunContext

CONTEXT = RunContext(seed=0, environment="outdoor", scene="test/street")


def poses_of(localizer, sequence):
    return [
        None if not p.localized else (p.cam_from_world.R.tobytes(), p.cam_from_world.t.tobytes())
        for p in localizer.localize(sequence)
    ]


def in_memory_index(localizer, frames, workdir):
    """The map as the pipeline built it with every image's features and every verified
    pair in memory, the database written at once before triangulation."""
    import pycolmap

    conf = localizer.conf
    features = [localizer._features(frame) for frame in frames]
    poses, lenses = [f.cam_from_world for f in frames], [f.camera for f in frames]
    sequences = np.array([0 if f.name.startswith("seq1") else 1 for f in frames])
    pairs = select_pairs(
        sequences,
        poses,
        conf["sequential_pairs"],
        conf["spatial_pairs"],
        conf["spatial_max_angle_deg"],
    )
    camera_ids, cameras = pycolmap_cameras_of(lenses)
    verified = list(
        verify_pairs(features, camera_ids, cameras, pairs, conf, 0, poses, lenses, len(frames))
    )
    database = workdir / "reference.db"
    with pycolmap.Database.open(database) as db:
        write_cameras(db, cameras)
        for i, frame in enumerate(frames):
            write_image(db, i + 1, frame.name, camera_ids[i], features[i])
        for i, j, geometry in verified:
            db.write_matches(i + 1, j + 1, geometry.inlier_matches)
            db.write_two_view_geometry(i + 1, j + 1, geometry)
    output = workdir / "reference"
    output.mkdir()
    images = ([f.name for f in frames], camera_ids, poses)
    options = _pipeline_options(conf, 0, localizer._thread_count())
    reconstruction = _triangulate_known_poses(images, cameras, database, output, options)
    model = _model_from_reconstruction(reconstruction, {i + 1: i for i in range(len(frames))})
    descriptors = np.stack(
        [
            features[i].descriptors[k]
            for i, k in zip(model.obs_image, model.obs_keypoint, strict=True)
        ]
    )
    words = vocabulary_size(0, "outdoor", len(descriptors), conf["min_descriptors_per_word"])
    rng = np.random.default_rng(0)
    return MapIndex.build(
        model.points_world, descriptors, model.obs_point, words, rng, conf["kmeans_iterations"]
    )


def assert_same_index(a: MapIndex, b: MapIndex):
    for key, value in a.state().items():
        np.testing.assert_array_equal(value, b.state()[key], err_msg=key)


@pytest.fixture(scope="module")
def streamed(pinhole_street, tmp_path_factory):
    """sfm-sift fitted through its database, with a matching cache of 2 images (every
    other pair reads its images back from disk)."""
    import baselines.structure.mapping as mapping

    workdir = tmp_path_factory.mktemp("streamed")
    localizer = SfmSiftLocalizer(context=CONTEXT)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(mapping, "MATCH_CACHE_IMAGES", 2)
        localizer.fit(pinhole_street.train, workdir)
    return localizer, workdir


def test_streamed_map_and_predictions_equal_the_in_memory_pipeline(
    streamed, pinhole_street, tmp_path
):
    localizer, _ = streamed
    frames = [frame for sequence in pinhole_street.train for frame in sequence]
    reference = SfmSiftLocalizer(context=CONTEXT)
    reference.index = in_memory_index(reference, frames, tmp_path)
    assert_same_index(localizer.index, reference.index)
    assert poses_of(localizer, pinhole_street.test) == poses_of(reference, pinhole_street.test)
    assert localizer.index.descriptor_point.dtype == np.int32


def test_a_half_written_database_is_rebuilt_and_a_complete_one_reused(
    streamed, pinhole_street, tmp_path, monkeypatch
):
    fitted, workdir = streamed
    (database,) = workdir.glob("features-*.db")
    store = FeatureStore.open_complete(database, [f.name for s in pinhole_street.train for f in s])
    assert store is not None and len(store) == 16 and store.counts.min() > 0
    # An extraction interrupted after 5 images: a partial file, no database.
    frames = [frame for sequence in pinhole_street.train for frame in sequence]
    work = tmp_path / "work"
    localizer = SfmSiftLocalizer(context=CONTEXT)
    extract = localizer._features

    def interrupted(frame):
        if frame is frames[5]:
            raise KeyboardInterrupt
        return extract(frame)

    monkeypatch.setattr(localizer, "_features", interrupted)
    with pytest.raises(KeyboardInterrupt):
        localizer.fit(pinhole_street.train, work)
    assert not list(work.glob("features-*.db")) and list(work.glob(f"*{PARTIAL_SUFFIX}"))
    # A file under the final name missing images (copied before it was complete) is
    # detected as well.
    next(work.glob(f"*{PARTIAL_SUFFIX}")).rename(work / database.name)
    assert FeatureStore.open_complete(work / database.name, [f.name for f in frames]) is None
    monkeypatch.setattr(localizer, "_features", extract)
    localizer.fit(pinhole_street.train, work)
    assert_same_index(localizer.index, fitted.index)
    assert poses_of(localizer, pinhole_street.test) == poses_of(fitted, pinhole_street.test)
    # Complete features are reused (none extracted), the earlier pairs replaced.
    again = SfmSiftLocalizer(context=CONTEXT)
    monkeypatch.setattr(again, "_features", lambda frame: pytest.fail("features extracted"))
    again.fit(pinhole_street.train, work)
    assert_same_index(again.index, fitted.index)
    assert again.runtime_info()["verified_pairs"] == fitted.runtime_info()["verified_pairs"]


def triangulated(images, cameras, database, output, options, replica=True):
    """(sorted point ids' xyz (P, 3), their tracks) of one triangulation."""
    import pycolmap

    if replica:
        reconstruction = _triangulate_known_poses(images, cameras, database, output, options)
    else:  # COLMAP's point triangulator in one call
        reconstruction = pycolmap.triangulate_points(
            known_pose_reconstruction(images, cameras), database, output, output, options=options
        )
    ids = sorted(reconstruction.point3D_ids())
    points = [reconstruction.points3D[i] for i in ids]
    tracks = [sorted((e.image_id, e.point2D_idx) for e in p.track.elements) for p in points]
    return np.array([p.xyz for p in points]), tracks


def test_the_triangulation_is_colmaps_and_its_chunked_adjustment_moves_no_track(
    streamed, pinhole_street, tmp_path, monkeypatch
):
    import pycolmap

    import baselines.structure.mapping as mapping

    localizer, workdir = streamed
    frames = [frame for sequence in pinhole_street.train for frame in sequence]
    (database,) = workdir.glob("features-*.db")
    camera_ids, cameras = pycolmap_cameras_of([f.camera for f in frames])
    images = ([f.name for f in frames], camera_ids, [f.cam_from_world for f in frames])
    options = _pipeline_options(localizer.conf, 0, 1)
    runs = {}
    for name, replica in (("colmap", False), ("one", True)):
        (tmp_path / name).mkdir()
        runs[name] = triangulated(images, cameras, database, tmp_path / name, options, replica)
    # one problem: exactly COLMAP's point triangulator
    np.testing.assert_array_equal(runs["one"][0], runs["colmap"][0])
    assert runs["one"][1] == runs["colmap"][1]
    observations = sum(len(track) for track in runs["one"][1])
    adjusters = []
    create = pycolmap.create_default_bundle_adjuster

    def counted(ba_options, config, reconstruction):
        adjusters.append(config.num_variable_points())
        return create(ba_options, config, reconstruction)

    monkeypatch.setattr(mapping, "BA_CHUNK_OBSERVATIONS", observations // 3)
    monkeypatch.setattr(pycolmap, "create_default_bundle_adjuster", counted)
    (tmp_path / "chunks").mkdir()
    xyz, tracks = triangulated(images, cameras, database, tmp_path / "chunks", options)
    # every point adjusted once (the filter after it removes a few)
    assert len(adjusters) >= 3 and len(xyz) <= sum(adjusters) < 1.01 * len(xyz)
    assert tracks == runs["one"][1]  # the same points seen in the same keypoints
    moved = np.linalg.norm(xyz - runs["one"][0], axis=1)
    assert np.median(moved) < 1e-9 and np.percentile(moved, 95) < 1e-5, np.percentile(moved, 99)
