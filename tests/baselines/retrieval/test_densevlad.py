"""Retrieval baseline (DenseVLAD): hand-built scenes of small generated images."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from baselines.retrieval import RetrievalLocalizer, weighted_mean_pose
from baselines.retrieval.densevlad import (
    DenseVlad,
    dense_root_sift,
    kmeans,
    prepare_image,
    vlad,
)
from locbench.cameras import PinholeCamera
from locbench.datasets.base import Frame, Sequence
from locbench.errors import ConfigError, DatasetError, LocbenchError
from locbench.geometry import Pose, look_at
from locbench.localizer import RunContext, load_localizer_class

WIDTH, HEIGHT = 160, 120
CAMERA = PinholeCamera.from_fov(WIDTH, HEIGHT, 60.0)
# Small enough for a few tiny images; every other option keeps its default.
CONF = {"image_size": 160, "vocabulary_size": 8, "vocabulary_descriptors": 3000}


def texture(seed: int, width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """A distinct RGB image: smooth random blobs plus a few random rectangles."""
    rng = np.random.default_rng(seed)
    coarse = rng.random((height // 8, width // 8, 3)).astype(np.float32)
    image = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC) * 255
    for _ in range(6):
        x0, y0 = rng.integers(0, width - 20), rng.integers(0, height - 20)
        w, h = rng.integers(8, 30, size=2)
        colour = rng.integers(0, 256, size=3).tolist()
        cv2.rectangle(image, (int(x0), int(y0)), (int(x0 + w), int(y0 + h)), colour, -1)
    return np.clip(image, 0, 255).astype(np.uint8)


def perturbed(image: np.ndarray, seed: int) -> np.ndarray:
    """The same view with sensor noise and a brightness change."""
    rng = np.random.default_rng(1000 + seed)
    noisy = image.astype(np.float32) * 0.9 + 12 + rng.normal(0, 4, image.shape)
    return np.clip(noisy, 0, 255).astype(np.uint8)


def write_frame(folder: Path, name: str, rgb: np.ndarray, pose: Pose, mask=None) -> Frame:
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    mask_path = None
    if mask is not None:
        mask_path = path.with_suffix(".mask.png")
        cv2.imwrite(str(mask_path), mask.astype(np.uint8) * 255)
    return Frame(name, path, pose, CAMERA, mask_path)


def pose_for(i: int) -> Pose:
    return look_at([2.0 * i, -5.0, 1.0 + 0.1 * i], [2.0 * i + 0.5, 0.0, 1.0])


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """Six training views (two sequences) and noisy copies of three of them as queries."""
    root = tmp_path_factory.mktemp("scene")
    images = [texture(i) for i in range(6)]
    train_frames = [
        write_frame(root, f"seq{1 + i // 3}/frame{i:05d}.png", images[i], pose_for(i))
        for i in range(6)
    ]
    train = (Sequence("seq1", tuple(train_frames[:3])), Sequence("seq2", tuple(train_frames[3:])))
    order = [4, 0, 2]
    queries = tuple(
        write_frame(root, f"seq9/frame{j:05d}.png", perturbed(images[i], j), pose_for(i))
        for j, i in enumerate(order)
    )
    return train, Sequence("seq9", queries), order, train_frames


@pytest.fixture(scope="module")
def fitted(scene, tmp_path_factory):
    train, *_ = scene
    localizer = RetrievalLocalizer(conf=CONF, context=RunContext(seed=3))
    localizer.fit(train, tmp_path_factory.mktemp("work"))
    return localizer


def test_noisy_copy_retrieves_exactly_its_training_pose(scene, fitted):
    _, queries, order, train_frames = scene
    predictions = fitted.localize(queries)
    assert len(predictions) == len(queries)
    for prediction, i in zip(predictions, order, strict=True):
        truth = train_frames[i].cam_from_world
        assert prediction.localized
        assert np.array_equal(prediction.cam_from_world.matrix(), truth.matrix())
        assert prediction.info["matched_frame"] == train_frames[i].name
        assert 0.5 < prediction.info["similarity"] <= 1.0 + 1e-6
        assert prediction.info["descriptors"] > 100
        assert prediction.info["time_s"] > 0
    info = fitted.runtime_info()
    assert info["database_images"] == 6 and info["descriptor_dim"] == 8 * 128


def test_save_load_round_trip_gives_identical_predictions(scene, fitted, tmp_path):
    _, queries, *_ = scene
    fitted.save(tmp_path)
    loaded = RetrievalLocalizer(conf=CONF, context=RunContext(seed=3))
    loaded.load(tmp_path)
    for a, b in zip(fitted.localize(queries), loaded.localize(queries), strict=True):
        assert np.array_equal(a.cam_from_world.matrix(), b.cam_from_world.matrix())
        assert a.info["matched_frame"] == b.info["matched_frame"]
        assert a.info["similarity"] == b.info["similarity"]
    assert RetrievalLocalizer.supports_caching()
    # A model fitted under another configuration is refused, not silently reused.
    other = RetrievalLocalizer(conf={**CONF, "grid_step": 7})
    with pytest.raises(LocbenchError, match="another configuration"):
        other.load(tmp_path)
    # Query-time options do not change the fitted model.
    RetrievalLocalizer(conf={**CONF, "interpolate_top_k": 2}).load(tmp_path)


def test_fit_is_deterministic_for_a_seed(scene, fitted, tmp_path):
    train, *_ = scene
    again = RetrievalLocalizer(conf=CONF, context=RunContext(seed=3))
    again.fit(train, tmp_path)
    assert np.array_equal(again.descriptor.vocabulary, fitted.descriptor.vocabulary)
    assert np.array_equal(again.database, fitted.database)
    other = RetrievalLocalizer(conf=CONF, context=RunContext(seed=4))
    other.fit(train, tmp_path)
    assert not np.array_equal(other.descriptor.vocabulary, fitted.descriptor.vocabulary)


def test_database_rows_are_the_training_images_described_one_at_a_time(scene, fitted):
    """The database, filled row by row and normalized in place, holds what describing
    each training image alone (the query path) gives."""
    _, _, _, train_frames = scene
    rows = [fitted.descriptor.describe(f.load_image(), f.load_mask())[0] for f in train_frames]
    assert fitted.database.dtype == np.float32
    assert np.array_equal(fitted.database, np.stack(rows))


def test_configuration_errors():
    with pytest.raises(ConfigError, match="unknown option"):
        RetrievalLocalizer(conf={"vocab_size": 8})
    with pytest.raises(ConfigError, match="vocabulary_size"):
        RetrievalLocalizer(conf={"vocabulary_size": 0})
    with pytest.raises(ConfigError, match="bin_sizes"):
        RetrievalLocalizer(conf={"bin_sizes": []})
    with pytest.raises(ConfigError):
        RetrievalLocalizer(conf={"grid_step": "five"})


def test_descriptors_ignore_masked_pixels():
    grey = cv2.cvtColor(texture(7), cv2.COLOR_RGB2GRAY)
    valid = np.ones_like(grey, dtype=bool)
    valid[:, 100:] = False
    valid[:25, :] = False
    other = grey.copy()
    other[~valid] = np.random.default_rng(0).integers(0, 256, size=int((~valid).sum()))
    a, kp_a = dense_root_sift(grey, valid, 4, [2, 3], min_gradient=0.5)
    b, kp_b = dense_root_sift(other, valid, 4, [2, 3], min_gradient=0.5)
    assert len(a) > 50
    np.testing.assert_array_equal(kp_a, kp_b)
    np.testing.assert_array_equal(a, b)  # invalid content never reaches a descriptor
    # Every kept keypoint's support (2.5 bins each side) lies on valid pixels.
    assert np.all(kp_a[:, 0] + 2.5 * kp_a[:, 2] < 100)
    assert np.all(kp_a[:, 1] - 2.5 * kp_a[:, 2] >= 25)
    unmasked, _ = dense_root_sift(other, None, 4, [2, 3], min_gradient=0.5)
    assert len(unmasked) > len(a)
    # RootSIFT rows have unit L2 norm.
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-5)


def test_frame_mask_is_applied_through_load_mask(tmp_path):
    # Half-resolution masks: the valid map is resized conservatively, so a query whose
    # masked-out half is garbage describes exactly like the clean image.
    rgb = texture(11, 320, 240)
    mask = np.zeros((240, 320), dtype=bool)
    cv2.circle(mask.view(np.uint8), (160, 120), 100, 1, -1)
    garbage = rgb.copy()
    garbage[~mask] = 255
    grey_a, valid_a = prepare_image(rgb, mask, 160)
    assert valid_a is not None and valid_a.shape == (120, 160)
    descriptor = DenseVlad({**RetrievalLocalizer.default_conf, **CONF})
    local = descriptor.local_descriptors(rgb, mask)
    descriptor.fit_vocabulary(local, np.random.default_rng(0))
    fa = write_frame(tmp_path, "a.png", rgb, pose_for(0), mask)
    fb = write_frame(tmp_path, "b.png", garbage, pose_for(0), mask)
    va, na = descriptor.describe(fa.load_image(), fa.load_mask())
    vb, nb = descriptor.describe(fb.load_image(), fb.load_mask())
    assert na == nb == len(local) > 0
    np.testing.assert_array_equal(va, vb)
    unmasked, _ = descriptor.describe(fb.load_image(), None)
    assert not np.array_equal(unmasked, vb)


def test_flat_query_is_a_failure_not_a_fallback(fitted, tmp_path):
    flat = np.full((HEIGHT, WIDTH, 3), 128, np.uint8)
    query = Sequence("flat", (write_frame(tmp_path, "flat.png", flat, pose_for(0)),))
    (prediction,) = fitted.localize(query)
    assert not prediction.localized
    assert prediction.info["descriptors"] == 0


def test_top_k_interpolation_averages_neighbour_poses(scene, tmp_path):
    train, queries, order, train_frames = scene
    localizer = RetrievalLocalizer(conf={**CONF, "interpolate_top_k": 6})
    localizer.fit(train, tmp_path)
    prediction = localizer.localize(queries)[0]
    centre = prediction.cam_from_world.centre
    # A weighted mean of all six training centres: inside their bounding box, not one of them.
    centres = np.array([f.cam_from_world.centre for f in train_frames])
    assert np.all(centre >= centres.min(0) - 1e-9) and np.all(centre <= centres.max(0) + 1e-9)
    assert np.min(np.linalg.norm(centres - centre, axis=1)) > 1e-3
    assert prediction.info["matched_frame"] == train_frames[order[0]].name


def test_weighted_mean_pose_by_hand():
    a = look_at([0, 0, 0], [0, 1, 0])
    b = look_at([4, 0, 0], [4, 1, 0])
    mean = weighted_mean_pose([a, b], np.array([3.0, 1.0]))
    np.testing.assert_allclose(mean.centre, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(mean.R, a.R, atol=1e-12)


def test_kmeans_and_vlad_basics():
    rng = np.random.default_rng(0)
    truth = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]], np.float32)
    points = np.concatenate([c + rng.normal(0, 0.3, (200, 2)) for c in truth]).astype(np.float32)
    centres = kmeans(points, 3, np.random.default_rng(1), 20)
    order = np.lexsort((centres[:, 1], centres[:, 0]))
    np.testing.assert_allclose(centres[order], truth[[0, 2, 1]], atol=0.1)
    # VLAD: unit norm; a word no descriptor falls into contributes zeros.
    descriptors = points[:50]  # all near the first centre (not its whole cluster: sum 0)
    v = vlad(descriptors, centres).reshape(3, 2)
    assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-6)
    words_used = np.unique(np.argmin(((descriptors[:, None] - centres) ** 2).sum(-1), 1))
    for word in set(range(3)) - set(words_used.tolist()):
        assert np.all(v[word] == 0)
    assert np.all(vlad(np.zeros((0, 2), np.float32), centres) == 0)


def test_pca_whitening_option(scene, tmp_path):
    train, queries, order, train_frames = scene
    localizer = RetrievalLocalizer(conf={**CONF, "pca_dim": 64})
    localizer.fit(train, tmp_path)
    # Capped at the rank of the centred training set (6 images -> 5 dimensions).
    assert localizer.database.shape == (6, 5)
    names = [p.info["matched_frame"] for p in localizer.localize(queries)]
    assert names == [train_frames[i].name for i in order]
    localizer.save(tmp_path / "model")
    loaded = RetrievalLocalizer(conf={**CONF, "pca_dim": 64})
    loaded.load(tmp_path / "model")
    assert np.array_equal(loaded.database, localizer.database)


def test_mask_of_the_wrong_size_names_the_file(fitted, tmp_path):
    frame = write_frame(tmp_path, "q.png", texture(5), pose_for(0), np.ones((10, 10), bool))
    with pytest.raises(DatasetError, match="q.mask.png"):
        fitted.localize(Sequence("q", (frame,)))


def test_registered_under_its_entry_point():
    cls = load_localizer_class("retrieval")
    assert issubclass(cls, RetrievalLocalizer) and cls.name == "retrieval"
    assert cls.description


def tampered(arrays: dict, key: str, change) -> dict:
    out = dict(arrays)
    out[key] = change(out[key].copy())
    return out


def set_nan(array):
    array.flat[1] = np.nan
    return array


def not_a_rotation(array):
    array[2] *= 1.03
    return array


@pytest.mark.parametrize(
    "key, change, message",
    [
        ("database", set_nan, r"retrieval.npz: array 'database' of the retrieval model holds NaN"),
        ("vocabulary", set_nan, "array 'vocabulary' of the retrieval model holds NaN or inf"),
        ("cam_from_world_t", set_nan, "array 'cam_from_world_t' of the retrieval model holds NaN"),
        ("database", lambda a: a[:-1], r"'database' .* shape \(5, 1024\), expected \(6, 1024\)"),
        ("database", lambda a: a[:, :-1], r"has shape \(6, 1023\), expected \(6, 1024\)"),
        ("vocabulary", lambda a: a[:, :64], r"'vocabulary' .* \(8, 64\), expected \(\*, 128\)"),
        ("cam_from_world_R", not_a_rotation, r"pose 2 \(seq1/frame00002.png\) is not a rotation"),
    ],
)  # fmt: skip
def test_a_cached_model_with_bad_arrays_is_refused_naming_the_folder(
    fitted, tmp_path, key, change, message
):
    from locbench.store import read_model, write_model

    fitted.save(tmp_path / "good")
    meta, arrays = read_model(tmp_path / "good", "retrieval", "retrieval model")
    write_model(tmp_path / "bad", "retrieval", tampered(arrays, key, change), meta)
    with pytest.raises(LocbenchError, match=rf"{tmp_path / 'bad'}.*{message}"):
        RetrievalLocalizer(conf=CONF, context=RunContext(seed=3)).load(tmp_path / "bad")
