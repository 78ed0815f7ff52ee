"""SIFT extraction: both backends, COLMAP's pixel convention, RootSIFT, downscaling."""

import numpy as np
import pytest

from baselines.structure.features import (
    DESCRIPTOR_SCALE,
    FEATURE_DEFAULTS,
    SiftExtractor,
    downscale,
    normalized_descriptors,
    root_sift_uint8,
)

# A 1200 x 301 image: at max_image_size 400 the width scales by exactly 1/3 but the
# height by 100/301, so one nominal factor would misplace the lowest blobs by ~0.8 px.
WIDTH, HEIGHT = 1200, 301
CENTRES = np.array(
    [(x + 0.3, y) for x in range(150, 1150, 200) for y in (70.3, 150.6, 240.2)], np.float64
)


def blob_image() -> np.ndarray:
    """Dark Gaussian blobs (sigma 9 px) at CENTRES, in COLMAP pixels, on a grey field."""
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH] + 0.5  # pixel centres in COLMAP coordinates
    image = np.full((HEIGHT, WIDTH), 200.0)
    for x, y in CENTRES:
        image -= 150 * np.exp(-((cols - x) ** 2 + (rows - y) ** 2) / (2 * 9.0**2))
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def nearest_errors(xy: np.ndarray) -> np.ndarray:
    """(len(CENTRES), 2) offset of the keypoint nearest each blob centre."""
    distance = np.linalg.norm(xy[None] - CENTRES[:, None], axis=2)
    return xy[distance.argmin(1)] - CENTRES


def test_downscale_reports_the_factor_applied_to_each_axis():
    image = np.zeros((HEIGHT, WIDTH), np.uint8)
    small, (sx, sy) = downscale(image, 400)
    assert small.shape == (100, 400)
    assert sx == pytest.approx(1 / 3) and sy == pytest.approx(100 / 301)
    same, factors = downscale(image, 1600)
    assert same is image and factors == (1.0, 1.0)


def test_the_default_size_keeps_vga_and_shrinks_hd():
    """640x480 (the default scene, 7-Scenes) is SIFTed as it is; 1280x720 at 720x405, so
    OpenCV's upsampled first octave is 1440x810, near the image's own size."""
    size = FEATURE_DEFAULTS["max_image_size"]
    vga = np.zeros((480, 640), np.uint8)
    assert downscale(vga, size)[0] is vga
    small, factors = downscale(np.zeros((720, 1280), np.uint8), size)
    assert small.shape == (405, 720) and factors == (720 / 1280, 405 / 720)


@pytest.mark.parametrize("backend", ["opencv", "pycolmap"])
@pytest.mark.parametrize("max_image_size", [1600, 400])
def test_keypoints_land_on_blob_centres_in_colmap_pixels(backend, max_image_size):
    extractor = SiftExtractor(
        {**FEATURE_DEFAULTS, "feature_backend": backend, "max_image_size": max_image_size}
    )
    features = extractor(blob_image())
    # Exact per-axis factors and the pixel-edge convention: within a tenth of a pixel
    # (a nominal factor is off by up to 0.8 px in y; OpenCV's pixel-centre convention
    # would be off by 0.5 px, its imprecise upscale by 0.25 px).
    assert np.abs(nearest_errors(features.xy)).max() < 0.15
    assert features.descriptors.dtype == np.uint8 and features.descriptors.shape[1] == 128


def test_backends_agree_on_keypoint_scale():
    image = blob_image()
    scales = []
    for backend in ("opencv", "pycolmap"):
        features = SiftExtractor({**FEATURE_DEFAULTS, "feature_backend": backend})(image)
        distance = np.linalg.norm(features.xy[None] - CENTRES[:, None], axis=2)
        scales.append(features.keypoints[distance.argmin(1), 2])
    np.testing.assert_allclose(scales[0], scales[1], rtol=0.05)


def test_root_sift_is_colmaps_quantized_unit_vector():
    rng = np.random.default_rng(0)
    raw = rng.uniform(0, 0.3, (50, 128)).astype(np.float32)
    raw[:, :64] = 0  # sparse rows, as real SIFT histograms are
    quantized = root_sift_uint8(raw)
    expected = np.sqrt(raw / raw.sum(1, keepdims=True))  # Arandjelovic & Zisserman
    np.testing.assert_allclose(normalized_descriptors(quantized), expected, atol=2e-3)
    norms = np.linalg.norm(quantized.astype(np.float64), axis=1)
    np.testing.assert_allclose(norms, DESCRIPTOR_SCALE, rtol=0.01)
    # Scaling a histogram does not change its RootSIFT descriptor.
    np.testing.assert_array_equal(root_sift_uint8(7 * raw), quantized)


def test_mask_drops_keypoints_whose_support_leaves_the_valid_pixels():
    image = blob_image()
    mask = np.ones(image.shape, bool)
    mask[:, : WIDTH // 2] = False
    extractor = SiftExtractor(FEATURE_DEFAULTS)
    kept = extractor(image, mask)
    assert len(kept) > 0
    margin = extractor.mask_margin_scale * kept.keypoints[:, 2] + 2.0
    assert np.all(kept.xy[:, 0] - WIDTH // 2 > margin - 1)
    with pytest.raises(ValueError, match="mask"):
        extractor(image, mask[:-1])


def test_a_read_only_mask_keeps_its_distance_map_and_an_edited_one_is_seen(monkeypatch):
    import cv2

    from baselines.structure import features

    calls = []
    transform = cv2.distanceTransform
    monkeypatch.setattr(
        features.cv2, "distanceTransform", lambda *a: calls.append(1) or transform(*a)
    )
    image = blob_image()
    mask = np.ones(image.shape, bool)
    mask[:, : WIDTH // 2] = False
    extractor = SiftExtractor(FEATURE_DEFAULTS)
    left = extractor(image, mask).keypoints
    mask[:, :] = True  # a writable mask edited in place: the next call must see it
    mask[:, WIDTH // 2 :] = False
    right = extractor(image, mask).keypoints
    assert np.all(left[:, 0] > WIDTH // 2) and np.all(right[:, 0] < WIDTH // 2)
    assert len(calls) == 2
    mask.setflags(write=False)  # a camera's shared mask: one distance map for its frames
    for _ in range(3):
        np.testing.assert_array_equal(extractor(image, mask).keypoints, right)
    assert len(calls) == 3


def test_unknown_backend_is_an_error():
    with pytest.raises(ValueError, match="feature_backend"):
        SiftExtractor({**FEATURE_DEFAULTS, "feature_backend": "orb"})
