"""DenseVLAD global image descriptors (Torii et al., CVPR 2015), without learned weights.

The pipeline, its steps and their references: docs/methods/baselines.md, "retrieval".
Two descriptors are compared by their dot product (cosine similarity); numpy + OpenCV,
deterministic given the ``rng`` passed in.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import cv2
import numpy as np
from scipy import sparse

SIFT_DIM = 128
# OpenCV's SIFT descriptor bin is SIFT_DESCR_SCL_FCTR * KeyPoint.size / 2 = 1.5 * size pixels.
_BIN_PER_KEYPOINT_SIZE = 1.5
# Pixels with weight reach 2.5 bins from the keypoint along each axis (4 x 4 bins,
# trilinear interpolation adds half a bin on each side).
_SUPPORT_HALF_WIDTH_BINS = 2.5
# SIFT computes gradients on the image blurred by sqrt(1.6^2 - 0.5^2) = 1.52 px, a kernel
# of half-width 6 (OpenCV: round(4 * 2 * sigma + 1) | 1 = 13 taps), plus one pixel for
# the central difference: a pixel this far outside the support still changes a descriptor.
_BLUR_AND_GRADIENT_MARGIN_PX = 7

DESCRIPTOR_DEFAULTS: Mapping[str, Any] = {
    "image_size": 320,  # longer image side after resizing, pixels
    "grid_step": 5,  # pixels between dense keypoints, at image_size
    "bin_sizes": [2, 3, 4],  # SIFT spatial bin widths, pixels at image_size (4x4 bins/patch)
    "min_gradient": 1.0,  # drop patches whose mean |gradient| is below this (grey levels/px)
    "vocabulary_size": 64,  # k-means words; VLAD has vocabulary_size * 128 dimensions
    "vocabulary_images": 50,  # training images (drawn by seed) that feed k-means
    "vocabulary_descriptors": 50_000,  # descriptors sampled from those for k-means
    "kmeans_iterations": 25,  # Lloyd iterations after k-means++ seeding
    "pca_dim": 0,  # >0: PCA-whiten to this many dimensions (capped at train images - 1)
}


def prepare_image(
    rgb: np.ndarray, mask: np.ndarray | None, image_size: int
) -> tuple[np.ndarray, np.ndarray | None]:
    """Grey image resized so that its longer side is ``image_size``, and its valid-pixel map.

    Args:
        rgb: (H, W, 3) uint8 image.
        mask: (H, W) bool, True = valid, or None (all valid).
        image_size: longer side of the output, pixels.

    Returns:
        grey: (h, w) uint8.
        valid: (h, w) bool, or None. A resized pixel is valid only when every source
            pixel that INTER_AREA averaged into it is valid, so no invalid content
            leaks into a "valid" pixel.
    """
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
    height, width = grey.shape
    scale = image_size / max(height, width)
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    grey = cv2.resize(grey, size, interpolation=interpolation)
    if mask is None:
        return grey, None
    if mask.shape != (height, width):
        raise ValueError(f"mask is {mask.shape[::-1]} but the image is {width}x{height}")
    if mask.all():
        return grey, None
    coverage = cv2.resize(mask.astype(np.float32), size, interpolation=interpolation)
    # INTER_LINEAR (upsampling) also mixes neighbours, so "fully covered" is the rule for both.
    return grey, coverage >= 0.999


def dense_grid(height: int, width: int, step: int) -> np.ndarray:
    """Keypoint centres (N, 2) as (x, y) OpenCV pixel coordinates on a regular grid.

    The grid is centred in the image so both borders lose the same margin.
    """
    xs = np.arange((width - 1) % step / 2, width, step, dtype=np.float32)
    ys = np.arange((height - 1) % step / 2, height, step, dtype=np.float32)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def root_sift(descriptors: np.ndarray) -> np.ndarray:
    """RootSIFT: L1-normalize each row, then take the square root. (N, 128) float32."""
    d = np.asarray(descriptors, dtype=np.float32)
    l1 = d.sum(axis=1, keepdims=True)
    return np.sqrt(d / np.maximum(l1, 1e-12))


def dense_root_sift(
    grey: np.ndarray,
    valid: np.ndarray | None,
    grid_step: int,
    bin_sizes: tuple[float, ...] | list[float],
    min_gradient: float = 0.0,
    sift: cv2.SIFT | None = None,
    keypoint_cache: dict | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Dense multi-scale RootSIFT of a grey image.

    Args:
        grey: (h, w) uint8 image (already resized).
        valid: (h, w) bool valid-pixel map or None; a keypoint is kept only when every
            pixel its descriptor depends on (support, blur and gradient margin) is valid.
        grid_step: pixels between keypoints.
        bin_sizes: SIFT spatial bin widths in pixels, one grid of keypoints per entry.
        min_gradient: keypoints whose patch has a mean gradient magnitude below this
            (grey levels per pixel) are dropped: a flat patch's SIFT is noise or zero.
        sift: a ``cv2.SIFT`` instance to reuse (created when None).
        keypoint_cache: a dict to keep the ``cv2.KeyPoint`` grids in between calls
            (building ~10^4 of them in Python costs ~8 ms per image).

    Returns:
        descriptors: (N, 128) float32 RootSIFT, each row sums of squares to 1.
        keypoints: (N, 3) float32 (x, y, bin size) of the kept keypoints.
    """
    sift = sift or cv2.SIFT_create()
    height, width = grey.shape
    grid = dense_grid(height, width, grid_step)
    if len(grid) == 0:
        return np.zeros((0, SIFT_DIM), np.float32), np.zeros((0, 3), np.float32)
    cols = np.clip(np.round(grid[:, 0]).astype(int), 0, width - 1)
    rows = np.clip(np.round(grid[:, 1]).astype(int), 0, height - 1)
    gradient = None
    if min_gradient > 0:
        gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=1)
        gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=1)
        gradient = cv2.magnitude(gx, gy) * 0.5  # central difference: grey levels per pixel

    keypoints: list[cv2.KeyPoint] = []
    meta: list[np.ndarray] = []
    for bin_size in bin_sizes:
        keep = np.ones(len(grid), dtype=bool)
        if valid is not None:
            radius = math.ceil(_SUPPORT_HALF_WIDTH_BINS * bin_size) + _BLUR_AND_GRADIENT_MARGIN_PX
            kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
            # Erosion's default border counts outside the image as valid: SIFT ignores
            # pixels outside the image, so only the mask limits the support.
            supported = cv2.erode(valid.astype(np.uint8), kernel) > 0
            keep &= supported[rows, cols]
        if gradient is not None:
            window = max(1, round(4 * bin_size))  # the 4x4-bin core of the descriptor
            local_mean = cv2.blur(gradient, (window, window), borderType=cv2.BORDER_REFLECT)
            keep &= local_mean[rows, cols] >= min_gradient
        cache_key = (height, width, grid_step, float(bin_size))
        all_keypoints = keypoint_cache.get(cache_key) if keypoint_cache is not None else None
        if all_keypoints is None:
            size = float(bin_size) / _BIN_PER_KEYPOINT_SIZE
            # angle 0 = upright (dense SIFT has no orientation); octave 0 = no upsampling.
            all_keypoints = [cv2.KeyPoint(float(x), float(y), size, 0.0) for x, y in grid]
            if keypoint_cache is not None:
                keypoint_cache[cache_key] = all_keypoints
        indices = np.flatnonzero(keep)
        keypoints.extend(all_keypoints[i] for i in indices.tolist())
        kept = grid[indices]
        meta.append(np.column_stack([kept, np.full(len(kept), bin_size, np.float32)]))
    if not keypoints:
        return np.zeros((0, SIFT_DIM), np.float32), np.zeros((0, 3), np.float32)
    computed, descriptors = sift.compute(grey, keypoints)
    if descriptors is None or len(computed) != len(keypoints):
        # OpenCV keeps every provided keypoint; if a version ever filters, the rows
        # would no longer line up with ``meta``.
        raise RuntimeError("OpenCV SIFT dropped provided keypoints")
    descriptors = root_sift(descriptors)
    nonzero = descriptors.any(axis=1)  # all-zero SIFT: no gradient at all
    return descriptors[nonzero], np.concatenate(meta)[nonzero].astype(np.float32)


def matmul_bt(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b.T`` for float32 matrices (N, D) and (K, D) -> (N, K).

    OpenCV's gemm rather than numpy's: OpenBLAS spins extra threads that, on a
    loaded 2-core machine, made the per-image cost 3-4x higher (measured: 13 ms
    against 3 ms for 9000 x 64 x 128; a 300 x 8192 product 12 ms against 0.3 ms).
    """
    a = np.ascontiguousarray(a, dtype=np.float32)
    b = np.ascontiguousarray(b, dtype=np.float32)
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros((a.shape[0], b.shape[0]), np.float32)
    return cv2.gemm(a, b, 1.0, None, 0.0, flags=cv2.GEMM_2_T)


def _squared_distances(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(N, K) squared Euclidean distances, float32, clipped at 0."""
    d = (
        (points * points).sum(1, keepdims=True)
        - 2.0 * matmul_bt(points, centres)
        + (centres * centres).sum(1)[None, :]
    )
    return np.maximum(d, 0.0)


def assign(points: np.ndarray, centres: np.ndarray, chunk: int = 65536) -> np.ndarray:
    """Index (N,) of the nearest centre of each row of ``points`` (ties: lowest index)."""
    out = np.empty(len(points), dtype=np.int64)
    for start in range(0, len(points), chunk):
        block = points[start : start + chunk]
        out[start : start + chunk] = _squared_distances(block, centres).argmin(axis=1)
    return out


def kmeans(points: np.ndarray, k: int, rng: np.random.Generator, iterations: int) -> np.ndarray:
    """k-means++ seeding followed by Lloyd iterations.

    Args:
        points: (N, D) float32, N >= k.
        k: number of centres.
        rng: the only source of randomness (seeding), so the result is reproducible.
        iterations: Lloyd iterations at most (stops early once assignments settle).

    Returns:
        centres: (k, D) float32.
    """
    points = np.ascontiguousarray(points, dtype=np.float32)
    n = len(points)
    if n < k:
        raise ValueError(f"k-means: {n} points for {k} centres")
    centres = np.empty((k, points.shape[1]), np.float32)
    centres[0] = points[rng.integers(n)]
    nearest = _squared_distances(points, centres[:1])[:, 0].astype(np.float64)
    for i in range(1, k):
        total = nearest.sum()
        # Duplicate points can leave no mass; any point is then as good as another.
        index = rng.choice(n, p=nearest / total) if total > 0 else rng.integers(n)
        centres[i] = points[index]
        nearest = np.minimum(nearest, _squared_distances(points, centres[i : i + 1])[:, 0])
    labels = None
    for _ in range(iterations):
        distances = _squared_distances(points, centres)
        new_labels = distances.argmin(axis=1)
        if labels is not None and np.array_equal(new_labels, labels):
            break
        labels = new_labels
        counts = np.bincount(labels, minlength=k)
        membership = sparse.csr_matrix((np.ones(n, np.float32), (labels, np.arange(n))), (k, n))
        sums = np.asarray(membership @ points)
        filled = counts > 0
        centres[filled] = sums[filled] / counts[filled, None]
        # An empty word takes the point worst served by its current centre.
        own = distances[np.arange(n), labels]
        for empty in np.flatnonzero(~filled):
            worst = int(own.argmax())
            centres[empty] = points[worst]
            own[worst] = 0.0
    return centres


def vlad(descriptors: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """VLAD of local descriptors: (K * D,) float32, intra-normalized, signed-sqrt, unit L2.

    Args:
        descriptors: (N, D) local descriptors of one image (N may be 0: a zero vector).
        centres: (K, D) vocabulary.
    """
    k, dim = centres.shape
    if len(descriptors) == 0:
        return np.zeros(k * dim, np.float32)
    n = len(descriptors)
    labels = assign(descriptors, centres)
    counts = np.bincount(labels, minlength=k).astype(np.float32)
    membership = sparse.csr_matrix((np.ones(n, np.float32), (labels, np.arange(n))), (k, n))
    residuals = np.asarray(membership @ descriptors) - counts[:, None] * centres  # (K, D) sums
    norms = np.linalg.norm(residuals, axis=1, keepdims=True)
    residuals = residuals / np.maximum(norms, 1e-12)  # intra-normalization: no word dominates
    residuals = np.sign(residuals) * np.sqrt(np.abs(residuals))  # damps bursty components
    vector = residuals.ravel()
    return (vector / max(float(np.linalg.norm(vector)), 1e-12)).astype(np.float32)


def l2_normalize_rows(x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Rows scaled to unit L2 norm (zero rows stay zero). (N, D) float32.

    Args:
        x: (N, D) rows.
        out: where to write them ((N, D) float32, may be ``x`` itself: a large database
            normalized without a second copy); None: a new array.
    """
    norms = np.linalg.norm(x, axis=1, keepdims=True)
    if out is not None:
        return np.divide(x, np.maximum(norms, 1e-12), out=out)
    return (x / np.maximum(norms, 1e-12)).astype(np.float32, copy=False)


def fit_pca_whitening(
    vectors: np.ndarray, dim: int, eps: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """PCA-whitening fitted on (N, D) vectors: ``(x - mean) @ projection`` has unit variance.

    Args:
        vectors: (N, D) training descriptors.
        dim: output dimensions; capped at N - 1 (the rank of N centred vectors).
        eps: added to the singular values (relative to the largest) so near-null
            directions are not blown up.

    Returns:
        mean: (D,) float32; projection: (D, d) float32, d = min(dim, N - 1).
    """
    x = np.asarray(vectors, dtype=np.float64)
    mean = x.mean(axis=0)
    dim = min(dim, len(x) - 1)
    if dim < 1:
        raise ValueError(f"PCA-whitening needs at least 2 vectors, got {len(x)}")
    # Thin SVD of the N x D data: N is small (training images), D large (VLAD).
    _, singular, vt = np.linalg.svd(x - mean, full_matrices=False)
    std = singular[:dim] / math.sqrt(len(x) - 1)
    projection = vt[:dim].T / (std + eps * std[0])[None, :]
    return mean.astype(np.float32), projection.astype(np.float32)


class DenseVlad:
    """A DenseVLAD descriptor: configuration, vocabulary and (optional) whitening.

    Args:
        conf: the :data:`DESCRIPTOR_DEFAULTS` keys (extra keys are ignored here).
    """

    def __init__(self, conf: Mapping[str, Any]):
        self.conf = {key: conf[key] for key in DESCRIPTOR_DEFAULTS}
        self.vocabulary: np.ndarray | None = None  # (K, 128) float32
        self.pca_mean: np.ndarray | None = None  # (D,) float32
        self.pca_projection: np.ndarray | None = None  # (D, d) float32
        self._sift = cv2.SIFT_create()
        self._keypoints: dict = {}  # KeyPoint grids by image size, reused across images

    def local_descriptors(self, rgb: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
        """Dense RootSIFT (N, 128) float32 of an RGB image (H, W, 3) with its validity mask."""
        grey, valid = prepare_image(rgb, mask, self.conf["image_size"])
        descriptors, _ = dense_root_sift(
            grey,
            valid,
            self.conf["grid_step"],
            self.conf["bin_sizes"],
            self.conf["min_gradient"],
            self._sift,
            self._keypoints,
        )
        return descriptors

    def fit_vocabulary(self, samples: np.ndarray, rng: np.random.Generator) -> None:
        """k-means vocabulary from sampled training descriptors (N, 128)."""
        self.vocabulary = kmeans(
            samples, self.conf["vocabulary_size"], rng, self.conf["kmeans_iterations"]
        )

    def aggregate(self, descriptors: np.ndarray) -> np.ndarray:
        """VLAD (K * 128,) float32 of one image's local descriptors, before whitening."""
        if self.vocabulary is None:
            raise RuntimeError("DenseVlad: no vocabulary (fit_vocabulary or set_state first)")
        return vlad(descriptors, self.vocabulary)

    def fit_whitening(self, vectors: np.ndarray) -> None:
        """PCA-whitening from the training VLAD vectors (N, K * 128), if ``pca_dim`` > 0."""
        if self.conf["pca_dim"] > 0:
            self.pca_mean, self.pca_projection = fit_pca_whitening(vectors, self.conf["pca_dim"])

    def project(self, vectors: np.ndarray, in_place: bool = False) -> np.ndarray:
        """Final descriptors (N, d) float32, unit L2: whitened when whitening is fitted.

        With ``in_place`` and no whitening, ``vectors`` (float32) is overwritten by them.
        """
        vectors = np.atleast_2d(np.asarray(vectors, dtype=np.float32))
        if self.pca_projection is None:
            return l2_normalize_rows(vectors, out=vectors if in_place else None)
        return l2_normalize_rows(matmul_bt(vectors - self.pca_mean, self.pca_projection.T))

    def describe(self, rgb: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, int]:
        """Global descriptor (d,) float32 of one image, and its number of local descriptors."""
        local = self.local_descriptors(rgb, mask)
        return self.project(self.aggregate(local))[0], len(local)

    def state(self) -> dict[str, np.ndarray]:
        """Arrays that, with the configuration, restore this descriptor (for ``np.savez``)."""
        if self.vocabulary is None:
            raise RuntimeError("DenseVlad: nothing fitted to save")
        out = {"vocabulary": self.vocabulary}
        if self.pca_projection is not None:
            out |= {"pca_mean": self.pca_mean, "pca_projection": self.pca_projection}
        return out

    def set_state(self, arrays: Mapping[str, np.ndarray]) -> None:
        """Restore what :meth:`state` returned."""
        self.vocabulary = np.asarray(arrays["vocabulary"], dtype=np.float32)
        if "pca_projection" in arrays:
            self.pca_mean = np.asarray(arrays["pca_mean"], dtype=np.float32)
            self.pca_projection = np.asarray(arrays["pca_projection"], dtype=np.float32)
        else:
            self.pca_mean = self.pca_projection = None
