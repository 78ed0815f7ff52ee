"""Microsoft 7-Scenes (Shotton et al. 2013) in its on-disk format.

``{scene}/seq-XX/frame-XXXXXX.color.png`` with ``.pose.txt`` (4x4 camera-to-world,
metres) beside it; ``TrainSplit.txt`` / ``TestSplit.txt`` list ``sequenceN``
meaning ``seq-0N``. RGB intrinsics: focal 525 px, principal point (320, 240).
Depth (``.depth.png``) is not registered to colour and is not used here.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from locbench.cameras import PinholeCamera
from locbench.datasets.base import Dataset, Frame, Scene, Sequence, read_lines
from locbench.datasets.cambridge import image_size
from locbench.errors import DatasetError
from locbench.geometry import Pose

SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
FOCAL_PX, WIDTH = 525.0, 640


def read_split(path: Path) -> list[str]:
    """Sequence folder names (``seq-01`` ...) listed by a split file."""
    lines = read_lines(path, "split file")
    out = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        match = re.fullmatch(r"\s*sequence(\d+)\s*", line)
        if not match:
            raise DatasetError(f"{path}:{number}: expected 'sequenceN', got {line.strip()!r}")
        out.append(f"seq-{int(match.group(1)):02d}")
    if not out:
        raise DatasetError(f"{path}: no sequence listed")
    return out


def read_pose_file(path: Path) -> Pose:
    """A ``.pose.txt`` 4x4 camera-to-world matrix, as a cam_from_world Pose."""
    rows = [line.split() for line in read_lines(path, "pose file") if line.strip()]
    for number, row in enumerate(rows, 1):
        if len(row) != 4:
            raise DatasetError(f"{path}:{number}: expected 4 columns, got {len(row)}")
    if len(rows) != 4:
        raise DatasetError(f"{path}: expected a 4x4 matrix, got {len(rows)} rows")
    try:
        matrix = np.array(rows, dtype=np.float64)
    except ValueError:
        raise DatasetError(f"{path}: matrix entries are not numbers") from None
    if not np.all(np.isfinite(matrix)):
        raise DatasetError(f"{path}: matrix has NaN or infinite values")
    if abs(np.linalg.det(matrix[:3, :3]) - 1.0) > 0.1:
        raise DatasetError(
            f"{path}: rotation block is not a rotation (det {np.linalg.det(matrix[:3, :3]):.3f})"
        )
    return Pose.from_world_from_cam_matrix(matrix)


class SevenScenesDataset(Dataset):
    """7-Scenes: every sub-folder of the root with a ``TrainSplit.txt``."""

    name = "7scenes"
    description = "Microsoft 7-Scenes (indoor RGB-D; RGB and camera-to-world poses used)"

    def scene_names(self, root: Path) -> list[str]:
        return self.folders_with(root, SPLIT_FILES["train"])

    def load_scene(self, root: Path, scene: str) -> Scene:
        folder = Path(root) / scene
        if not (folder / SPLIT_FILES["train"]).is_file():
            known = ", ".join(self.scene_names(root)) or "none"
            raise DatasetError(f"unknown scene {scene!r} under {root} (found: {known})")
        splits = {s: read_split(folder / f) for s, f in SPLIT_FILES.items()}
        camera = None
        sequences = {}
        for split, names in splits.items():
            out = []
            for seq_name in names:
                seq_dir = folder / seq_name
                images = sorted(seq_dir.glob("frame-*.color.png"))
                if not images:
                    raise DatasetError(
                        f"{seq_dir}: no frame-*.color.png (listed in {folder / SPLIT_FILES[split]})"
                    )
                if camera is None:
                    width, height = image_size(images[0])
                    scale = width / WIDTH
                    camera = PinholeCamera(
                        width, height, FOCAL_PX * scale, FOCAL_PX * scale, width / 2, height / 2
                    )
                frames = []
                for image in images:
                    stem = image.name[: -len(".color.png")]
                    pose = read_pose_file(seq_dir / f"{stem}.pose.txt")
                    frames.append(Frame(f"{seq_name}/{image.name}", image, pose, camera))
                out.append(Sequence(seq_name, tuple(frames)))
            sequences[split] = tuple(out)
        return Scene(
            dataset=self.name,
            name=scene,
            root=folder,
            train=sequences["train"],
            test=sequences["test"],
            environment="indoor",
        )
