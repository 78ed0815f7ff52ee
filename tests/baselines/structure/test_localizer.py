"""sfm-sift end to end on the small rendered street (conftest.py)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from baselines.structure import SfmSiftLocalizer
from locbench.cameras import PinholeCamera
from locbench.datasets.base import Frame, Sequence
from locbench.errors import ConfigError, JobFailed, LocbenchError
from locbench.geometry import rotation_error_deg, translation_error_m
from locbench.localizer import RunContext, load_localizer_class

CONTEXT = RunContext(seed=0, environment="outdoor", scene="test/street")


def errors(predictions, sequence):
    out = []
    for prediction, frame in zip(predictions, sequence, strict=True):
        if prediction.localized:
            out.append(
                (
                    translation_error_m(prediction.cam_from_world, frame.cam_from_world),
                    rotation_error_deg(prediction.cam_from_world, frame.cam_from_world),
                )
            )
    return np.array(out).reshape(-1, 2)


@pytest.fixture(scope="module")
def fitted(pinhole_street, tmp_path_factory):
    localizer = SfmSiftLocalizer(context=CONTEXT)
    localizer.fit(pinhole_street.train, tmp_path_factory.mktemp("work"))
    return localizer


def test_round_trip_recovers_query_poses(fitted, pinhole_street):
    predictions = fitted.localize(pinhole_street.test)
    assert len(predictions) == len(pinhole_street.test)
    assert all(p.localized for p in predictions)
    err = errors(predictions, pinhole_street.test)
    assert np.median(err[:, 0]) < 0.05 and err[:, 0].max() < 0.15  # metres
    assert np.median(err[:, 1]) < 0.5 and err[:, 1].max() < 1.0  # degrees
    for p in predictions:
        assert p.info["inliers"] >= 12
        split = p.info["time_features_s"] + p.info["time_matching_s"] + p.info["time_ransac_s"]
        assert p.info["time_s"] == pytest.approx(split)
    info = fitted.runtime_info()
    assert info["points3D"] > 200 and info["registered_images"] == 16
    assert "the paper's 10,000 for outdoor, capped at 50 descriptors a word" in info["vocabulary"]


def test_dlt_solver_localizes_too(fitted, pinhole_street):
    dlt = SfmSiftLocalizer({"pose_solver": "dlt"}, context=CONTEXT)
    dlt.index = fitted.index  # a query option: the same map serves both solvers
    err = errors(dlt.localize(pinhole_street.test), pinhole_street.test)
    assert len(err) == len(pinhole_street.test)
    assert np.median(err[:, 0]) < 0.05 and np.median(err[:, 1]) < 0.5


def test_paper_preset_localizes_with_per_word_means_and_the_paper_vocabulary(
    pinhole_street, tmp_path
):
    conf = SfmSiftLocalizer.resolve_conf(preset="paper")
    assert conf["pose_solver"] == "dlt" and conf["ransac_max_error_px"] ** 2 == pytest.approx(10)
    assert conf["min_inliers"] == 12
    # N_t = 100 and the 0.7 ratio, whatever the defaults are.
    assert conf["max_correspondences"] == 100 and conf["ratio_test"] == 0.7
    assert conf["max_image_size"] == 1600  # SIFT's size as the preset first ran it
    indoor = RunContext(seed=0, environment="indoor", scene="test/street")
    localizer = SfmSiftLocalizer(conf, context=indoor)
    localizer.fit(pinhole_street.train, tmp_path)
    info = localizer.runtime_info()
    # The paper's 1k words indoors (uncapped: the small map has ~17 descriptors a word).
    assert info["vocabulary_words_target"] == 1_000
    assert 900 <= info["vocabulary_words"] <= 1_100  # realized: the tree rounds per branch
    assert info["vocabulary"].startswith(f"{info['vocabulary_words']:,} visual words on test/")
    assert "the paper's 1,000 for indoor" in info["vocabulary"]
    assert info["index_descriptors"] < info["map_descriptors"]  # one mean per (point, word)
    err = errors(localizer.localize(pinhole_street.test), pinhole_street.test)
    assert len(err) == len(pinhole_street.test)
    assert np.median(err[:, 0]) < 0.1 and np.median(err[:, 1]) < 1.0


def test_pycolmap_backend_builds_a_map_that_localizes(pinhole_street, tmp_path):
    localizer = SfmSiftLocalizer({"feature_backend": "pycolmap"}, context=CONTEXT)
    localizer.fit(pinhole_street.train, tmp_path)
    err = errors(localizer.localize(pinhole_street.test), pinhole_street.test)
    assert len(err) == len(pinhole_street.test)
    assert np.median(err[:, 0]) < 0.05 and np.median(err[:, 1]) < 0.5


def test_saved_map_reloads_and_bad_caches_raise(fitted, pinhole_street, tmp_path):
    fitted.save(tmp_path / "model")
    loaded = SfmSiftLocalizer(context=CONTEXT)
    loaded.load(tmp_path / "model")
    frame = pinhole_street.test[0]
    a, b = fitted.localize_frame(frame), loaded.localize_frame(frame)
    np.testing.assert_array_equal(a.cam_from_world.matrix(), b.cam_from_world.matrix())
    # Another mapping configuration must not reuse this map.
    with pytest.raises(LocbenchError, match="another configuration"):
        SfmSiftLocalizer({"spatial_pairs": 3}, context=CONTEXT).load(tmp_path / "model")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(LocbenchError):
        SfmSiftLocalizer(context=CONTEXT).load(empty)
    (tmp_path / "model" / "sfm_sift.npz").write_bytes(b"not a zip file")
    with pytest.raises(LocbenchError):
        SfmSiftLocalizer(context=CONTEXT).load(tmp_path / "model")


def test_fisheye_180_queries_localize_reading_the_shared_mask_once(
    fisheye_street, tmp_path, monkeypatch
):
    reads = []
    load_mask = Frame.load_mask
    monkeypatch.setattr(Frame, "load_mask", lambda frame: reads.append(1) or load_mask(frame))
    localizer = SfmSiftLocalizer(context=CONTEXT)
    localizer.fit(fisheye_street.train, tmp_path)
    predictions = localizer.localize(fisheye_street.test)
    err = errors(predictions, fisheye_street.test)
    assert len(err) == len(fisheye_street.test)
    assert np.median(err[:, 0]) < 0.05 and np.median(err[:, 1]) < 0.5
    assert len(reads) == 1  # every frame of the street shares one mask file


def test_untextured_training_images_raise_job_failed(tmp_path, pinhole_street):
    frames = []
    for i, frame in enumerate(pinhole_street.train[0].frames[:4]):
        path = tmp_path / f"flat{i}.png"
        cv2.imwrite(str(path), np.full((150, 200, 3), 128, np.uint8))
        frames.append(Frame(path.name, path, frame.cam_from_world, frame.camera))
    with pytest.raises(JobFailed, match="do not reconstruct"):
        SfmSiftLocalizer(context=CONTEXT).fit((Sequence("flat", tuple(frames)),), tmp_path / "w")


def test_registered_entry_point_and_bad_options():
    cls = load_localizer_class("sfm-sift")
    assert issubclass(cls, SfmSiftLocalizer) and cls.supports_caching()
    with pytest.raises(ConfigError):
        SfmSiftLocalizer({"pose_solver": "epnp"})
    with pytest.raises(ConfigError):
        SfmSiftLocalizer({"mapping": "exhaustive"})
    with pytest.raises(ConfigError, match="feature_backend"):
        SfmSiftLocalizer({"feature_backend": "orb"})
    with pytest.raises(ConfigError, match="point_descriptors"):
        SfmSiftLocalizer({"point_descriptors": "median"})
    with pytest.raises(ConfigError, match="triangulation_refinements"):
        SfmSiftLocalizer({"triangulation_refinements": 0})


@pytest.mark.slow
def test_incremental_mapping_aligns_to_training_poses(street_writer, tmp_path: Path):
    # Incremental SfM needs denser views than the shared scene (16 images 2 m apart
    # at 200x150 px give it too few matches to register every image correctly).
    camera = PinholeCamera.from_fov(240, 180, 90.0)
    street = street_writer(tmp_path / "street", camera, train_frames=15, step=1.5)
    localizer = SfmSiftLocalizer({"mapping": "incremental"}, context=CONTEXT)
    localizer.fit(street.train, tmp_path / "work")
    info = localizer.runtime_info()
    assert info["registered_images"] == 30
    assert info["alignment_residual_median_m"] < 0.05
    err = errors(localizer.localize(street.test), street.test)
    assert len(err) == len(street.test) and np.median(err[:, 0]) < 0.05


@pytest.mark.parametrize("key", ["vocabulary_top", "vocabulary_leaves", "points_world"])
def test_a_saved_map_holding_nan_is_refused(fitted, tmp_path, key):
    from locbench.store import read_model, write_model

    fitted.save(tmp_path / "good")
    meta, arrays = read_model(tmp_path / "good", "sfm_sift", "map")
    arrays[key] = arrays[key].copy()
    arrays[key].flat[0] = np.nan
    write_model(tmp_path / "bad", "sfm_sift", arrays, meta)
    with pytest.raises(LocbenchError, match=rf"{tmp_path / 'bad'}: .*'{key}' .*holds NaN or inf"):
        SfmSiftLocalizer(context=CONTEXT).load(tmp_path / "bad")


def test_a_query_option_change_reuses_the_cached_map(pinhole_street, tmp_path):
    """A second run that changes only query-time options (ratio test, inlier gate) is a
    new job that loads the first run's map: ``fit_cached`` in its record."""
    from locbench.datasets.cambridge import write_split_file
    from locbench.runner import RunConfig, Runner

    folder = pinhole_street.root
    split = {"train": pinhole_street.train, "test": (pinhole_street.test,)}
    for name, sequences in split.items():
        entries = [(f.name, f.cam_from_world) for s in sequences for f in s]
        write_split_file(folder / f"dataset_{name}.txt", entries)
    (folder / "cameras.txt").write_text(pinhole_street.camera.to_colmap_line() + "\n")

    def run(overrides: dict) -> dict:
        config = RunConfig(
            dataset="cambridge",
            root=folder.parent,
            scenes=(folder.name,),
            localizers=("sfm-sift",),
            overrides={"sfm-sift": overrides},
            out=tmp_path / "run",
            workdir=tmp_path / "cache",
        )
        (record,) = Runner(config).run().records
        assert record["status"] == "done", record.get("message")
        return record

    first = run({})
    assert not first["fit_cached"] and first["fit_s"] > 0
    second = run({"ratio_test": 0.8, "min_inliers": 10})
    assert second["fit_cached"] and second["fit_s"] == 0.0
    assert second["model_dir"] == first["model_dir"] and second["key"] != first["key"]
    assert second["metrics"]["localized_fraction"] == 1.0
    # a mapping option is another model
    third = run({"spatial_pairs": 3})
    assert not third["fit_cached"] and third["model_dir"] != first["model_dir"]
