"""SIFT keypoints and descriptors, for the map and for queries alike.

One SIFT implementation serves the whole pipeline (map and queries must agree), chosen
by ``backend``: ``opencv`` (default; RootSIFT, quantized as COLMAP does) or ``pycolmap``
(COLMAP's CPU SIFT): docs/methods/baselines.md, "sfm-sift". Descriptors are RootSIFT
unit vectors stored as uint8; keypoints are in COLMAP pixel coordinates (the centre of
the top-left pixel is (0.5, 0.5)), the convention of :mod:`locbench.cameras`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

SIFT_DIM = 128
# COLMAP stores RootSIFT unit vectors as round(512 * x) clipped to 255: a descriptor
# of uint8 values has (approximately) this L2 norm.
DESCRIPTOR_SCALE = 512.0

FEATURE_DEFAULTS: Mapping[str, Any] = {
    "feature_backend": "opencv",  # "opencv" (RootSIFT from cv2.SIFT) | "pycolmap"
    "max_num_features": 4096,  # SIFT features per image (COLMAP keeps the larger scales)
    # Longer side, pixels; larger images are downscaled for SIFT, whose first octave is
    # the image upsampled twice (OpenCV always upsamples): at 720 a 1280x720 image is
    # SIFTed from 1440x810, not 2560x1440. Chosen on the tuning panel (1600, 960, 800,
    # 720, 640 tried): the most accurate value meeting the mapping and query time
    # targets against hloc there; docs/benchmarks.md, "Defaults chosen on the tuning
    # panel". Images up to 720 px (the default scene, 7-Scenes) are not resized.
    "max_image_size": 720,
    # DoG peak threshold (image in [0, 1]); OpenCV's contrastThreshold is the same test
    # times its 3 layers per octave (0.025 here). COLMAP's default, 0.0066667, found 17%
    # more keypoints at 1.15-1.23x the query time, and medians the paired rule could not
    # tell from these on the default scene and its fisheye variants.
    "peak_threshold": 0.0083333,
    "first_octave": -1,  # pycolmap only: -1 upsamples once (OpenCV always does)
    # A keypoint is kept only when every pixel within mask_margin_scale * scale + 2 px of
    # it is valid in the frame's mask: its descriptor must not see the fisheye border.
    "mask_margin_scale": 3.0,
    # A job's threads, and so its declared CPUs: executors run jobs side by side (on
    # this 2-core machine a second thread did not make one job faster).
    "num_threads": 1,
}


@dataclass(frozen=True, eq=False)
class ImageFeatures:
    """SIFT features of one image.

    Attributes:
        keypoints: (N, 4) float32 ``x, y, scale, orientation``; x, y in COLMAP pixels of
            the original image, scale in pixels, orientation in radians.
        descriptors: (N, 128) uint8 RootSIFT, COLMAP's quantization (norm ~512).
    """

    keypoints: np.ndarray
    descriptors: np.ndarray

    def __len__(self) -> int:
        return len(self.keypoints)

    @property
    def xy(self) -> np.ndarray:
        """(N, 2) float64 pixel coordinates."""
        return self.keypoints[:, :2].astype(np.float64)

    @classmethod
    def empty(cls) -> ImageFeatures:
        return cls(np.zeros((0, 4), np.float32), np.zeros((0, SIFT_DIM), np.uint8))


def normalized_descriptors(descriptors: np.ndarray) -> np.ndarray:
    """uint8 descriptors (N, 128) as float32 unit rows (for dot products and k-means)."""
    d = np.asarray(descriptors, dtype=np.float32)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)


OPENCV_LAYERS = 3  # SIFT scales per octave (COLMAP's octave_resolution, OpenCV's default)


def root_sift_uint8(descriptors: np.ndarray) -> np.ndarray:
    """(N, 128) float SIFT descriptors as RootSIFT, quantized as COLMAP stores it.

    RootSIFT (Arandjelovic and Zisserman, 2012): L1-normalize, then the element-wise
    square root, a unit L2 vector; COLMAP's uint8 is ``min(255, round(512 x))``.
    """
    d = np.asarray(descriptors, dtype=np.float32).reshape(-1, SIFT_DIM)
    d = np.sqrt(d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12))
    return np.minimum(np.rint(DESCRIPTOR_SCALE * d), 255).astype(np.uint8)


def downscale(grey: np.ndarray, max_size: int) -> tuple[np.ndarray, tuple[float, float]]:
    """The (H, W) image with its longer side at most ``max_size``, and the factors applied.

    Width and height are rounded separately, so the factors differ per axis:
    ``(new_width / W, new_height / H)``; (1, 1) when the image is small enough.
    """
    height, width = grey.shape[:2]
    scale = max_size / max(height, width)
    if scale >= 1.0:
        return grey, (1.0, 1.0)
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    resized = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    return resized, (size[0] / width, size[1] / height)


class SiftExtractor:
    """SIFT (OpenCV or pycolmap, ``feature_backend``) on an RGB image, honouring a mask.

    Args:
        conf: the keys of :data:`FEATURE_DEFAULTS`.
    """

    def __init__(self, conf: Mapping[str, Any]):
        self.backend = str(conf["feature_backend"])
        self.max_image_size = int(conf["max_image_size"])
        self.mask_margin_scale = float(conf["mask_margin_scale"])
        self.num_threads = int(conf["num_threads"])
        # The last mask's distance map: a camera's frames share one (read-only) mask.
        self._support: tuple[np.ndarray, np.ndarray] | None = None
        if self.backend == "opencv":
            self._sift = cv2.SIFT_create(
                nfeatures=int(conf["max_num_features"]),
                nOctaveLayers=OPENCV_LAYERS,
                contrastThreshold=OPENCV_LAYERS * float(conf["peak_threshold"]),
                # Without it the upsampled octave shifts keypoints by a quarter pixel.
                enable_precise_upscale=True,
            )
        elif self.backend == "pycolmap":
            import pycolmap

            options = pycolmap.FeatureExtractionOptions()
            options.num_threads = self.num_threads
            options.max_image_size = self.max_image_size
            options.sift.max_num_features = int(conf["max_num_features"])
            options.sift.peak_threshold = float(conf["peak_threshold"])
            options.sift.first_octave = int(conf["first_octave"])
            self._extractor = pycolmap.FeatureExtractor.create(options, pycolmap.Device.cpu)
        else:
            raise ValueError(f"feature_backend must be 'opencv' or 'pycolmap', got {self.backend}")

    def __call__(self, rgb: np.ndarray, mask: np.ndarray | None = None) -> ImageFeatures:
        """Features (N keypoints) of an (H, W, 3) or (H, W) uint8 image; mask (H, W) bool."""
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
        height, width = grey.shape
        small, (sx, sy) = downscale(grey, self.max_image_size)
        kp, desc = self._extract(np.ascontiguousarray(small))
        if (sx, sy) != (1.0, 1.0):
            # COLMAP coordinates put pixel edges at integers, so resizing is a pure
            # scale per axis; the keypoint's scale takes their geometric mean.
            kp[:, 0] /= sx
            kp[:, 1] /= sy
            kp[:, 2] /= np.sqrt(sx * sy)
        if mask is not None and not mask.all():
            if mask.shape != (height, width):
                raise ValueError(f"mask is {mask.shape[::-1]} but the image is {width}x{height}")
            keep = self._inside(mask, kp)
            kp, desc = kp[keep], desc[keep]
        return ImageFeatures(np.ascontiguousarray(kp), np.ascontiguousarray(desc))

    def _extract(self, grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 4) float32 keypoints (COLMAP pixels of ``grey``) and (N, 128) uint8."""
        if self.backend == "pycolmap":
            import pycolmap

            keypoints, descriptors = self._extractor.extract_from_uint8_array(grey)
            kp = pycolmap.keypoints_to_matrix(keypoints).astype(np.float32).reshape(-1, 4)
            desc = np.asarray(descriptors.data, dtype=np.uint8).reshape(-1, SIFT_DIM)
            return kp, desc
        threads = cv2.getNumThreads()
        # The job's CPUs bound OpenCV's pool too (it is process-wide: restored after).
        cv2.setNumThreads(max(1, self.num_threads))
        try:
            keypoints, descriptors = self._sift.detectAndCompute(grey, None)
        finally:
            cv2.setNumThreads(threads)
        if not keypoints:
            return np.zeros((0, 4), np.float32), np.zeros((0, SIFT_DIM), np.uint8)
        kp = np.array(
            [(k.pt[0], k.pt[1], k.size, k.angle) for k in keypoints], dtype=np.float32
        ).reshape(-1, 4)
        kp[:, :2] += 0.5  # OpenCV puts the top-left pixel's centre at (0, 0), COLMAP at 0.5
        kp[:, 2] /= 2.0  # OpenCV's size is twice the scale (sigma) COLMAP reports
        # OpenCV's angle is degrees counter-clockwise in the y-down image; COLMAP's is
        # radians of atan2(dy, dx) in image coordinates, the opposite sense.
        kp[:, 3] = np.mod(-np.radians(kp[:, 3]), 2 * np.pi)
        return kp, root_sift_uint8(descriptors)

    def _inside(self, mask: np.ndarray, keypoints: np.ndarray) -> np.ndarray:
        """(N,) bool: the keypoint's support lies inside the valid pixels."""
        h, w = mask.shape
        distance = self._distance_to_invalid(mask)
        cols = np.clip(keypoints[:, 0].astype(int), 0, w - 1)
        rows = np.clip(keypoints[:, 1].astype(int), 0, h - 1)
        margin = self.mask_margin_scale * keypoints[:, 2] + 2.0
        return distance[rows, cols] > margin

    def _distance_to_invalid(self, mask: np.ndarray) -> np.ndarray:
        """(H, W) float32 distance (px) from each valid pixel to the nearest invalid one
        (2 ms at VGA), kept for the next call when ``mask`` is a read-only array (it
        cannot change under the cache): then the same object gets the same map."""
        if self._support is not None and self._support[0] is mask:
            return self._support[1]
        distance = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
        if not mask.flags.writeable:
            self._support = (mask, distance)
        return distance
