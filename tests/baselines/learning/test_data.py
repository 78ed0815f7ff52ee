import numpy as np
import pytest

from baselines.learning.data import (
    Normalizer,
    epoch_windows,
    frame_batches,
    load_frames,
    random_offsets,
    resized_shape,
    sampled_windows,
)
from locbench.cameras import PinholeCamera
from locbench.datasets.base import Frame
from locbench.errors import LocbenchError
from locbench.geometry import Pose


def _check_inside(windows, lengths, steps):
    for w in windows:
        assert w.start >= 0 and w.start + w.length <= lengths[w.sequence]
        assert 1 <= w.length <= steps


@pytest.mark.parametrize("steps", [1, 2, 3, 5])
def test_windows_never_cross_a_sequence_boundary(steps):
    rng = np.random.default_rng(0)
    lengths = [7, 1, 2, 10, 3, 0, 4]
    for _ in range(20):
        windows = epoch_windows(lengths, steps, rng)
        _check_inside(windows, lengths, steps)
        # non-overlapping within an epoch
        seen = [(w.sequence, i) for w in windows for i in range(w.start, w.start + w.length)]
        assert len(seen) == len(set(seen))


def test_a_sequence_shorter_than_the_window_gives_one_short_window():
    rng = np.random.default_rng(0)
    assert [(w.sequence, w.start, w.length) for w in epoch_windows([2], 3, rng)] == [(0, 0, 2)]
    with pytest.raises(LocbenchError):
        epoch_windows([4], 0, rng)


def test_epoch_windows_phase_varies_and_covers_most_frames():
    rng = np.random.default_rng(1)
    starts = {epoch_windows([30], 3, rng)[0].start for _ in range(30)}
    assert starts == {0, 1, 2}
    assert sum(w.length for w in epoch_windows([30], 3, rng)) >= 27


def test_resized_shape_keeps_the_aspect_ratio(tmp_path):
    frame = Frame(
        "a.png", tmp_path / "a.png", Pose.identity(), PinholeCamera.from_fov(640, 480, 60)
    )
    assert resized_shape(frame, 120) == (120, 160)


def test_pixel_mean_normalization_and_masks():
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, size=(6, 10, 12, 3), dtype=np.uint8)
    masks = np.ones((6, 10, 12), dtype=bool)
    masks[:, 0, :] = False
    norm = Normalizer.fit(images, masks)
    offsets = np.zeros((6, 2), dtype=int)
    x = norm(images, None, offsets, 10)
    assert x.shape == (6, 3, 10, 10)
    # the per-pixel mean over the training set is removed
    assert np.allclose(x.numpy().mean(axis=0), 0, atol=1e-5)
    masked = norm(images, masks, offsets, 10)
    assert np.all(masked[:, :, 0, :].numpy() == 0)
    # crops take the matching part of the mean image
    shifted = norm(images, None, np.tile([0, 2], (6, 1)), 10)
    assert np.allclose(shifted.numpy().mean(axis=0), 0, atol=1e-5)
    restored = Normalizer.from_state(norm.state())
    assert np.array_equal(restored(images, masks, offsets, 10).numpy(), masked.numpy())
    imagenet = Normalizer("imagenet")(images, None, offsets, 10)
    assert imagenet.min() >= -1 and imagenet.max() <= 1


def test_streamed_pixel_mean_is_the_pixel_mean_of_the_whole_stack():
    rng = np.random.default_rng(3)
    images = rng.integers(0, 255, size=(7, 6, 8, 3), dtype=np.uint8)
    whole = Normalizer.fit(images, None)
    streamed = Normalizer.fit_stream(lambda: (images[i : i + 3] for i in range(0, 7, 3)))
    assert np.array_equal(whole.mean_image, streamed.mean_image) and whole.std == streamed.std
    assert not np.array_equal(whole.mean_image, Normalizer.fit(images[:6], None).mean_image)
    with pytest.raises(ValueError, match="at least one"):
        Normalizer.fit_stream(lambda: [])


def test_frame_batches_cover_the_frames_in_order(tmp_path):
    import cv2

    frames = []
    for i in range(5):
        path = tmp_path / f"f{i}.png"
        cv2.imwrite(str(path), np.full((12, 16, 3), 40 * i, np.uint8))
        frames.append(Frame(path.name, path, Pose.identity(), PinholeCamera.from_fov(16, 12, 60)))
    batches = list(frame_batches(frames, (6, 8), 2))
    assert [b[0] for b in batches] == [slice(0, 2), slice(2, 4), slice(4, 5)]
    whole, _ = load_frames(frames, (6, 8))
    assert np.array_equal(np.concatenate([b[1] for b in batches]), whole)
    assert all(b[2] is None for b in batches)


def test_random_offsets_stay_inside():
    rng = np.random.default_rng(0)
    offsets = random_offsets(200, (10, 14), 8, rng)
    assert offsets[:, 0].max() <= 2 and offsets[:, 1].max() <= 6 and offsets.min() >= 0


def test_sampled_windows_give_the_same_count_for_every_t_and_reach_every_frame():
    lengths = [23, 17, 3]
    counts = {}
    for steps in (1, 2, 4, 10):
        rng = np.random.default_rng(0)
        seen = [np.zeros(n, dtype=bool) for n in lengths]
        for _ in range(40):  # epochs
            windows = sampled_windows(lengths, steps, 30, rng)
            counts.setdefault(steps, set()).add(len(windows))
            for w in windows:
                n = lengths[w.sequence]
                assert w.length == min(steps, n) and 0 <= w.start <= n - w.length
                seen[w.sequence][w.start : w.start + w.length] = True
        assert all(s.all() for s in seen), steps  # every frame, walk ends included
    assert all(c == {30} for c in counts.values())
    # more windows than starts: drawn with replacement; without starts: none
    assert len(sampled_windows([3], 2, 9, np.random.default_rng(1))) == 9
    assert sampled_windows([0], 2, 5, np.random.default_rng(1)) == []
