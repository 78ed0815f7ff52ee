"""Images, crops, normalization and windows over sequences.

Every frame is resized to one fixed size (shorter side = ``resize``, the
aspect ratio of the first training camera), then cropped to a square of
``crop`` pixels: random crops for training, the centre crop for testing.
Windows of T consecutive frames never cross a sequence boundary.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from collections.abc import Sequence as SequenceType
from dataclasses import dataclass

import numpy as np
import torch

from locbench.datasets.base import Frame
from locbench.errors import LocbenchError


@dataclass(frozen=True)
class Window:
    """Frames ``start .. start + length - 1`` of sequence ``sequence`` (indices)."""

    sequence: int
    start: int
    length: int


def epoch_windows(lengths: SequenceType[int], steps: int, rng: np.random.Generator) -> list[Window]:
    """Non-overlapping training windows of ``steps`` frames, at a random phase per sequence.

    Each frame falls in at most one window per epoch, so an epoch costs the
    same for T = 1 and T = 3. A sequence shorter than ``steps`` gives one
    shorter window (the loss masks the padding). Windows are returned in
    sequence order; the caller shuffles them.

    Args:
        lengths: number of frames of each sequence.
        steps: T, the window length (>= 1).
    """
    if steps < 1:
        raise LocbenchError(f"window length T must be >= 1, got {steps}")
    out = []
    for s, n in enumerate(lengths):
        if n == 0:
            continue
        if n <= steps:
            out.append(Window(s, 0, n))
            continue
        phase = int(rng.integers(0, steps))
        out.extend(Window(s, start, steps) for start in range(phase, n - steps + 1, steps))
    return out


def sampled_windows(
    lengths: SequenceType[int], steps: int, count: int, rng: np.random.Generator
) -> list[Window]:
    """``count`` training windows of ``steps`` frames at stride-1 starts, drawn uniformly.

    Every start from which a whole window fits (a sequence shorter than ``steps``
    gives its one shorter window) is equally likely, so every frame can appear and
    an epoch is ``count`` windows whatever T: the number of Adam steps per epoch
    does not depend on T (``train.windows_per_epoch``). Drawn without replacement
    when ``count`` does not exceed the number of starts, else with.

    Args:
        lengths: number of frames of each sequence.
        steps: T, the window length (>= 1).
        count: windows to draw (>= 1).
    """
    if steps < 1:
        raise LocbenchError(f"window length T must be >= 1, got {steps}")
    starts = [
        Window(s, start, min(steps, n))
        for s, n in enumerate(lengths)
        if n > 0
        for start in range(max(n - steps, 0) + 1)
    ]
    if not starts:
        return []
    picks = rng.choice(len(starts), size=count, replace=count > len(starts))
    return [starts[i] for i in picks]


def resized_shape(frame: Frame, resize: int) -> tuple[int, int]:
    """(height, width) with the shorter side ``resize``, from the frame's camera."""
    w, h = frame.camera.width, frame.camera.height
    scale = resize / min(w, h)
    return max(resize, round(h * scale)), max(resize, round(w * scale))


def load_frame(frame: Frame, shape_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray | None]:
    """The frame's image resized to ``shape_hw`` (uint8 (H, W, 3)) and its mask (bool or None)."""
    import cv2

    image = frame.load_image()
    h, w = shape_hw
    resized = cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)
    mask = frame.load_mask()
    if mask is not None:
        mask = cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    return resized, mask


def load_frames(
    frames: SequenceType[Frame], shape_hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray | None]:
    """Images (N, H, W, 3) uint8 and masks (N, H, W) bool (None when no frame has one)."""
    images = np.empty((len(frames), *shape_hw, 3), dtype=np.uint8)
    masks: np.ndarray | None = None
    for i, frame in enumerate(frames):
        images[i], mask = load_frame(frame, shape_hw)
        if mask is not None:
            if masks is None:
                masks = np.ones((len(frames), *shape_hw), dtype=bool)
            masks[i] = mask
    return images, masks


def frame_batches(
    frames: SequenceType[Frame], shape_hw: tuple[int, int], size: int
) -> Iterator[tuple[slice, np.ndarray, np.ndarray | None]]:
    """``load_frames`` of ``size`` frames at a time: (slice of ``frames``, images, masks),
    so that a pass over a training set holds one batch of images, not all of them."""
    for start in range(0, len(frames), size):
        part = slice(start, min(start + size, len(frames)))
        yield (part, *load_frames(frames[part], shape_hw))


def centre_offset(shape_hw: tuple[int, int], crop: int) -> tuple[int, int]:
    h, w = shape_hw
    return (h - crop) // 2, (w - crop) // 2


def random_offsets(
    count: int, shape_hw: tuple[int, int], crop: int, rng: np.random.Generator
) -> np.ndarray:
    """(count, 2) random (top, left) offsets of a ``crop`` square inside ``shape_hw``."""
    h, w = shape_hw
    return np.stack(
        [rng.integers(0, h - crop + 1, size=count), rng.integers(0, w - crop + 1, size=count)], 1
    )


class Normalizer:
    """Image crops (N, crop, crop, 3) uint8 -> network inputs (N, 3, crop, crop) float32.

    Two modes:

    - ``imagenet`` (pretrained weights): ``(rgb / 255 - 0.5) / 0.5``, which is
      what torchvision's ImageNet normalization followed by GoogLeNet's
      ``transform_input`` computes, so the ImageNet weights see what they were
      trained on.
    - ``pixel_mean`` (random initialization, as the paper): subtract the
      per-pixel mean of the training images (at the resized size, cropped like
      the image) and divide by one global standard deviation.

    Pixels outside the validity mask (e.g. beyond a fisheye circle) become 0,
    i.e. the mean.
    """

    def __init__(self, mode: str, mean_image: np.ndarray | None = None, std: float = 1.0):
        if mode not in ("imagenet", "pixel_mean"):
            raise LocbenchError(f"normalization {mode!r}: expected imagenet or pixel_mean")
        if mode == "pixel_mean" and mean_image is None:
            raise ValueError("pixel_mean normalization needs a mean image")
        self.mode = mode
        self.mean_image = None if mean_image is None else np.asarray(mean_image, np.float32)
        self.std = float(std)

    @classmethod
    def fit(cls, images: np.ndarray, masks: np.ndarray | None) -> Normalizer:
        """Pixel-mean normalization from training images (N, H, W, 3) uint8."""
        del masks  # the mean is over all pixels; masked pixels are zeroed after subtraction
        return cls.fit_stream(lambda: [images])

    @classmethod
    def fit_stream(cls, batches: Callable[[], Iterable[np.ndarray]]) -> Normalizer:
        """Pixel-mean normalization from training images streamed in batches.

        Args:
            batches: called twice (once for the mean, once for the deviation); each call
                yields the same images as arrays (n, H, W, 3) uint8, n >= 0 per batch.
        """
        mean: np.ndarray | None = None
        count = 0
        for part in batches():
            for image in part:  # one image at a time: no float copy of a batch
                mean = np.zeros(image.shape, dtype=np.float64) if mean is None else mean
                mean += image
                count += 1
        if mean is None:
            raise ValueError("pixel_mean normalization needs at least one training image")
        mean /= count
        sq = 0.0
        for part in batches():
            for image in part:
                sq += float(((image - mean) ** 2).mean())
        std = max(np.sqrt(sq / count), 1.0)
        return cls("pixel_mean", mean.astype(np.float32), std)

    def state(self) -> dict:
        return {
            "mode": self.mode,
            "mean_image": None if self.mean_image is None else torch.from_numpy(self.mean_image),
            "std": self.std,
        }

    @classmethod
    def from_state(cls, state: dict) -> Normalizer:
        mean = state["mean_image"]
        return cls(state["mode"], None if mean is None else mean.numpy(), state["std"])

    def __call__(
        self,
        images: np.ndarray,
        masks: np.ndarray | None,
        offsets: np.ndarray,
        crop: int,
    ) -> torch.Tensor:
        """Crop and normalize.

        Args:
            images: (N, H, W, 3) uint8, resized frames.
            masks: (N, H, W) bool or None.
            offsets: (N, 2) int (top, left) of each crop.
            crop: side of the square crop, pixels.

        Returns:
            (N, 3, crop, crop) float32.
        """
        out = np.empty((len(images), crop, crop, 3), dtype=np.float32)
        for i, (top, left) in enumerate(np.asarray(offsets, dtype=np.int64)):
            patch = images[i, top : top + crop, left : left + crop].astype(np.float32)
            if self.mode == "imagenet":
                patch = (patch / 255.0 - 0.5) / 0.5
            else:
                mean = self.mean_image[top : top + crop, left : left + crop]
                patch = (patch - mean) / self.std
            if masks is not None:
                patch[~masks[i, top : top + crop, left : left + crop]] = 0.0
            out[i] = patch
        return torch.from_numpy(out).permute(0, 3, 1, 2).contiguous()


def pose_targets(frames: SequenceType[Frame]) -> np.ndarray:
    """(N, 7) float32: camera centre (m, world) and world-to-camera quaternion (w, x, y, z)."""
    return np.array(
        [np.r_[f.cam_from_world.centre, f.cam_from_world.quat] for f in frames], dtype=np.float32
    )
