"""Test data built on the fly: small Cambridge- and 7-Scenes-format scenes with known poses.

Imported by tests as ``testdata`` (tests/ is on the pytest pythonpath). The Cambridge
scene is :mod:`locbench.testing`'s, which plug-in authors use too.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from locbench.cameras import PinholeCamera
from locbench.datasets.base import Frame, Scene, Sequence
from locbench.geometry import Pose, look_at
from locbench.testing import (  # noqa: F401 (re-exported for the tests)
    CambridgeFixture,
    textured_image,
    walk_poses,
    write_cambridge_scene,
)

# Cases the fuzz suite (tests/test_fuzz.py) tried, by outcome, and its seconds; printed
# at the end of the session by tests/conftest.py.
FUZZ_CASES: Counter = Counter()


def record_fuzz_case(kind: str, outcome: str) -> None:
    """Count one fuzz case of `kind` by its outcome."""
    FUZZ_CASES[f"{kind}: {outcome}"] += 1


@contextlib.contextmanager
def timed_fuzz(name: str) -> Iterator[None]:
    """Add the block's wall time to the seconds of fuzz test `name`."""
    start = time.perf_counter()
    try:
        yield
    finally:
        FUZZ_CASES[f"seconds: {name}"] += time.perf_counter() - start


def write_seven_scenes(
    root: Path,
    scene: str = "chess",
    train: tuple[int, ...] = (1, 2),
    test: tuple[int, ...] = (3,),
    frames: int = 3,
    seed: int = 0,
    size: tuple[int, int] = (64, 48),
) -> tuple[Path, dict[str, np.ndarray]]:
    """A 7-Scenes-format scene: (scene folder, {frame name: 4x4 world_from_cam})."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    folder = root / scene
    truth = {}
    for seq in (*train, *test):
        seq_dir = folder / f"seq-{seq:02d}"
        seq_dir.mkdir(parents=True)
        for i in range(frames):
            world_from_cam = np.eye(4)
            world_from_cam[:3, :3] = Rotation.random(
                random_state=int(rng.integers(1 << 31))
            ).as_matrix()
            world_from_cam[:3, 3] = rng.normal(size=3)
            stem = f"frame-{i:06d}"
            np.savetxt(seq_dir / f"{stem}.pose.txt", world_from_cam, fmt="%.17g", delimiter="\t")
            cv2.imwrite(
                str(seq_dir / f"{stem}.color.png"),
                rng.integers(0, 255, (size[1], size[0], 3), np.uint8),
            )
            cv2.imwrite(
                str(seq_dir / f"{stem}.depth.png"), np.full((size[1], size[0]), 65535, np.uint16)
            )
            truth[f"seq-{seq:02d}/{stem}.color.png"] = world_from_cam
    (folder / "TrainSplit.txt").write_text("".join(f"sequence{s}\n" for s in train))
    (folder / "TestSplit.txt").write_text("".join(f"sequence{s}\n" for s in test))
    return folder, truth


# The learners' tests' configuration (tests/baselines/learning): small enough that
# every model trains in about a second on one thread.
TINY_LEARNER_CONF = {
    "backbone": {"freeze_until": "all", "cached_crops": 0},
    "input": {"resize": 32, "crop": 32},
    "head": {"hidden": 64, "dropout": 0.0},
    "train": {
        "epochs": 150,
        "batch_size": 4,
        "lr": 3e-3,
        "weight_decay": 0.0,
        "val_fraction": 0.0,
        "patience": 1000,
        "num_threads": 1,
    },
    "inference_batch": 8,
}


def _learner_image(centre: np.ndarray, yaw: float, size: int) -> np.ndarray:
    """An RGB image whose colours, blob and stripes depend on the camera pose."""
    v, u = np.mgrid[0:size, 0:size] / size
    image = np.empty((size, size, 3))
    image[..., 0] = 0.5 + 0.4 * np.sin(2 * np.pi * (u * (1 + abs(centre[0])) + 0.2 * yaw))
    image[..., 1] = np.clip(0.2 + 0.15 * centre[1] + 0.3 * v, 0, 1)
    cx, cy = 0.5 + 0.3 * np.tanh(centre[0] / 3), 0.5 + 0.3 * np.tanh(yaw)
    image[..., 2] = np.exp(-((u - cx) ** 2 + (v - cy) ** 2) / (0.02 + 0.01 * abs(centre[1])))
    return (np.clip(image, 0, 1) * 255).astype(np.uint8)


def make_learner_scene(
    root: Path,
    lengths: tuple[int, ...] = (6, 6),
    size: int = 32,
    environment: str = "outdoor",
) -> Scene:
    """A tiny scene of pose-dependent images for the learners' tests (tests/baselines/learning,
    the learning benchmark's): sequences of ``lengths`` frames (size x size) walking along x
    at different y."""
    root.mkdir(parents=True, exist_ok=True)
    camera = PinholeCamera.from_fov(size, size, 60.0)
    sequences = []
    for s, n in enumerate(lengths):
        frames = []
        for i in range(n):
            centre = np.array([-3.0 + 6.0 * i / max(n - 1, 1), 1.5 * s, 1.0])
            yaw = 0.4 * np.sin(i + s)
            target = centre + np.array([np.sin(yaw), np.cos(yaw), 0.0])
            pose: Pose = look_at(centre, target)
            name = f"seq{s}/frame{i:05d}.png"
            path = root / name
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(
                str(path), cv2.cvtColor(_learner_image(centre, yaw, size), cv2.COLOR_RGB2BGR)
            )
            frames.append(Frame(name, path, pose, camera))
        sequences.append(Sequence(f"seq{s}", tuple(frames)))
    return Scene("tiny", "tiny", root, tuple(sequences), tuple(sequences), environment)


# The retrieval localizer at the test scenes' own size (64 x 48 pixels) instead of
# upsampled to 320: the same fit and query code, about a tenth of the seconds. Tests
# where retrieval is one real localizer among others take it as options.
QUICK_RETRIEVAL = {"image_size": 64}
QUICK_RETRIEVAL_SET = ("--set", "retrieval.image_size=64")


NOBODY = 65534  # the unprivileged uid and gid of most Unix systems


@contextlib.contextmanager
def readable_tmp_dir() -> Iterator[Path]:
    """A fresh folder that any user can reach (pytest's tmp_path lies under a 0700
    folder of the user running the tests); removed afterwards."""
    folder = Path(tempfile.mkdtemp(prefix="locbench-perm-"))
    folder.chmod(0o755)
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


@contextlib.contextmanager
def unprivileged() -> Iterator[None]:
    """Run the block as a user without privileges, so file permissions apply.

    As root (who reads everything), the effective uid and gid become nobody's for the
    block and are restored after it; as any other user the block runs as it is. Only
    modules imported before the block can be used in it when the interpreter lives in a
    folder nobody may read.
    """
    if os.geteuid() != 0:
        yield
        return
    try:
        os.setegid(NOBODY)
        os.seteuid(NOBODY)
    except OSError as exc:
        os.setegid(0)
        pytest.skip(f"cannot drop privileges to uid {NOBODY} ({exc})")
    try:
        yield
    finally:
        os.seteuid(0)
        os.setegid(0)
