"""One scene as a Cambridge layout, a COLMAP project and a kapture rig: the same map and
predictions to the bit (issue 37: the map depended on the order and grouping of frames).

Here beside sfm-sift's tests for the rendered street (conftest.py), the one small scene
it maps; retrieval and mean-pose, the other localizers that must not depend on the
order, run on the same copies.
"""

import shutil
from pathlib import Path

import numpy as np
import pytest
from colmapdata import write_colmap_project
from kapturedata import label_quaternions, write_kapture

from baselines.reference import MeanPoseLocalizer
from baselines.retrieval import RetrievalLocalizer
from baselines.structure import SfmSiftLocalizer
from locbench.datasets import get_dataset
from locbench.datasets.base import Scene, Sequence
from locbench.datasets.cambridge import write_split_file
from locbench.testing import assert_same_predictions, fit

# Smaller images and vocabulary than the defaults: the fit's order is under test.
RETRIEVAL_CONF = {"image_size": 160, "vocabulary_size": 16, "vocabulary_descriptors": 2000}


@pytest.fixture(scope="module")
def formats(pinhole_street, tmp_path_factory) -> dict[str, Scene]:
    """The street loaded from three formats: ``cambridge`` (split files written from its
    poses), ``colmap`` and ``kapture rig`` (written from the Cambridge scene by the test
    writers; the rig records the frames of both walks alternately by two cameras)."""
    street, root = pinhole_street, tmp_path_factory.mktemp("formats")
    folder = root / "cambridge" / "Street"
    for frame in [*street.train[0], *street.train[1], *street.test]:
        (folder / frame.name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(frame.image_path, folder / frame.name)
    entries = [(f.name, f.cam_from_world) for s in street.train for f in s]
    write_split_file(folder / "dataset_train.txt", entries)
    write_split_file(folder / "dataset_test.txt", [(f.name, f.cam_from_world) for f in street.test])
    (folder / "cameras.txt").write_text(street.camera.to_colmap_line() + "\n")
    cambridge = get_dataset("cambridge").load_scene(root / "cambridge", "Street")
    write_colmap_project(cambridge, root / "colmap" / "Street")
    frames = cambridge.train_frames
    rig = (Sequence("left", tuple(frames[0::2])), Sequence("right", tuple(frames[1::2])))
    quats = label_quaternions(cambridge)
    write_kapture(root / "kapture" / "Street" / "mapping", rig, quats=quats)
    write_kapture(root / "kapture" / "Street" / "query", cambridge.test, 10_000, quats)
    return {
        "cambridge": cambridge,
        "colmap": get_dataset("colmap").load_scene(root / "colmap", "Street"),
        "kapture rig": get_dataset("kapture").load_scene(root / "kapture", "Street"),
    }


def test_the_formats_carry_the_same_frames_in_other_orders(formats):
    """The inputs are the same to the bit (names, poses, cameras); only their order and
    grouping differ, so any difference below is the fit's."""
    reference = {f.name: f for f in formats["cambridge"].train_frames}
    for label, scene in formats.items():
        frames = scene.train_frames
        assert sorted(f.name for f in frames) == sorted(reference), label
        for frame in frames:
            given = reference[frame.name]
            assert np.array_equal(frame.cam_from_world.matrix(), given.cam_from_world.matrix())
            assert frame.camera == given.camera, label
    assert [s.name for s in formats["kapture rig"].train] == ["left", "right"]


@pytest.mark.parametrize(
    ("cls", "conf"),
    [(SfmSiftLocalizer, {}), (RetrievalLocalizer, RETRIEVAL_CONF), (MeanPoseLocalizer, {})],
    ids=["sfm-sift", "retrieval", "mean-pose"],
)
def test_every_format_gives_the_same_predictions(formats, cls, conf, tmp_path: Path):
    predictions = {}
    for label, scene in formats.items():
        fitted = fit(cls, scene, tmp_path / label.replace(" ", "-"), conf)
        predictions[label] = fitted.localize(scene.test[0])
    assert any(p.localized for p in predictions["cambridge"])
    for label, got in predictions.items():
        assert_same_predictions(predictions["cambridge"], got, 0.0, label)
