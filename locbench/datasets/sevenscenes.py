"""Microsoft 7-Scenes (Shotton et al. 2013) in its on-disk format.

``{scene}/seq-XX/frame-XXXXXX.color.png`` with its ``.pose.txt`` beside it, and
``TrainSplit.txt`` / ``TestSplit.txt``; ``--gt sfm|dslam --gt-root DIR`` scores with
the pseudo ground truth of Brachmann et al. (ICCV 2021) instead. The layout, the
intrinsics and the pseudo ground truth's files: docs/datasets.md.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from locbench import results
from locbench.cameras import PinholeCamera
from locbench.datasets.base import (
    Dataset,
    Frame,
    Scene,
    Sequence,
    check_disjoint_splits,
    check_image_sizes,
    list_folder,
)
from locbench.errors import ConfigError, DatasetError
from locbench.geometry import Pose
from locbench.textfile import iter_lines, parse_numbers, unknown_name

SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}
FOCAL_PX, WIDTH = 525.0, 640


ORTHONORMAL_TOLERANCE = 1e-3  # max |R^T R - I| of a pose's rotation block (real: ~1e-5)
BOTTOM_ROW_TOLERANCE = 1e-6


def read_split(path: Path) -> dict[str, int]:
    """Sequence folder names (``seq-01`` ...) listed by a split file -> their line numbers.

    A sequence listed twice (``sequence1`` and ``sequence01`` are the same) is a
    DatasetError naming both lines.
    """
    out: dict[str, int] = {}
    for number, line in iter_lines(path, "split file"):
        if not line.strip():
            continue
        match = re.fullmatch(r"\s*sequence(\d+)\s*", line)
        if not match:
            raise DatasetError(f"{path}:{number}: expected 'sequenceN', got {line.strip()!r}")
        name = f"seq-{int(match.group(1)):02d}"
        if name in out:
            raise DatasetError(
                f"{path}:{number}: {line.strip()} ({name}) is already listed at line {out[name]}"
            )
        out[name] = number
    if not out:
        raise DatasetError(f"{path}: no sequence listed")
    return out


def read_pose_file(path: Path) -> Pose:
    """A ``.pose.txt`` 4x4 camera-to-world matrix, as a cam_from_world Pose.

    Entries are numbers as :func:`locbench.textfile.parse_number` reads them (finite, at
    most 1e12 in magnitude). The rotation block must be orthonormal to 1e-3 (max
    |R^T R - I|) with determinant +1, and the bottom row ``0 0 0 1``; the small noise
    within that tolerance is projected away.
    """
    rows = [(n, fields) for n, line in iter_lines(path, "pose file") if (fields := line.split())]
    for number, row in rows:
        if len(row) != 4:
            raise DatasetError(f"{path}:{number}: expected 4 columns, got {len(row)}")
    if len(rows) != 4:
        raise DatasetError(f"{path}: expected a 4x4 matrix, got {len(rows)} rows")
    matrix = np.stack([parse_numbers(row, f"{path}:{n}", "matrix entry") for n, row in rows])
    if np.max(np.abs(matrix[3] - [0, 0, 0, 1])) > BOTTOM_ROW_TOLERANCE:
        raise DatasetError(
            f"{path}:{rows[3][0]}: bottom row must be '0 0 0 1', got {' '.join(rows[3][1])!r}"
        )
    rotation = matrix[:3, :3]
    deviation = float(np.max(np.abs(rotation.T @ rotation - np.eye(3))))
    if deviation > ORTHONORMAL_TOLERANCE:
        raise DatasetError(
            f"{path}:{rows[0][0]}-{rows[2][0]}: rotation block is not orthonormal "
            f"(max |R^T R - I| = {deviation:.3g} > {ORTHONORMAL_TOLERANCE:g})"
        )
    if np.linalg.det(rotation) < 0:
        raise DatasetError(
            f"{path}:{rows[0][0]}-{rows[2][0]}: rotation block is a reflection (determinant -1)"
        )
    return Pose.from_world_from_cam_matrix(matrix)


class SevenScenesDataset(Dataset):
    """7-Scenes: every sub-folder of the root with a ``TrainSplit.txt``."""

    name = "7scenes"
    description = "Microsoft 7-Scenes (indoor RGB-D; RGB and camera-to-world poses used)"
    ground_truths = {
        "sfm": "the SfM pseudo ground truth of Brachmann et al. (ICCV 2021)",
        "dslam": "the D-SLAM poses as distributed by Brachmann et al. (ICCV 2021)",
    }

    def __init__(self) -> None:
        self.pseudo_gt: tuple[str, Path] | None = None

    def use_ground_truth(self, name: str, root: Path | None) -> None:
        if name == "dataset" or name not in self.ground_truths:
            super().use_ground_truth(name, root)
            self.pseudo_gt = None
            return
        if root is None:
            raise ConfigError(
                f"option --gt {name}: give --gt-root DIR, the folder that holds "
                f"{name}/7scenes/<scene>_{{train,test}}.txt"
            )
        self.pseudo_gt = (name, Path(root).expanduser())

    def pseudo_gt_file(self, scene: str, split: str) -> Path:
        """The pseudo ground truth file of a scene and split (``train`` / ``test``)."""
        assert self.pseudo_gt is not None
        name, root = self.pseudo_gt
        relative = Path(name) / "7scenes" / f"{scene}_{split}.txt"
        for base in (root, root / "pgt"):
            if (base / relative).is_file():
                return base / relative
        raise DatasetError(f"{root / relative}: pseudo ground truth file is missing (--gt-root)")

    def _pseudo_gt(
        self, scene: str, split: str, frames: set[str]
    ) -> tuple[Path, dict[str, results.PoseLine]]:
        """The pseudo ground truth of a split's ``frames`` (their names), streamed: a line
        that names no frame of the split, or a focal length that is not > 0, is an error
        as soon as it is read."""
        path = self.pseudo_gt_file(scene, split)
        poses = {}
        lines = results.iter_pose_file(path, extra_columns=("f",), what="pseudo ground truth file")
        for line in lines:
            if line.name not in frames:
                raise DatasetError(
                    unknown_name(
                        f"{path}:{line.line}",
                        line.name,
                        f"is not a frame of the {split} split",
                        frames,
                    )
                )
            if not line.extra[0] > 0:
                raise DatasetError(f"{path}:{line.line}: focal length {line.extra[0]} is not > 0")
            poses[line.name] = line
        return path, poses

    def scene_names(self, root: Path) -> list[str]:
        return self.folders_with(root, SPLIT_FILES["train"])

    def load_scene(self, root: Path, scene: str) -> Scene:
        folder = Path(root) / scene
        if not (folder / SPLIT_FILES["train"]).is_file():
            known = ", ".join(self.scene_names(root)) or "none"
            raise DatasetError(f"unknown scene {scene!r} under {root} (found: {known})")
        paths = {s: folder / f for s, f in SPLIT_FILES.items()}
        splits = {s: read_split(path) for s, path in paths.items()}
        check_disjoint_splits(
            (paths["train"], splits["train"]), (paths["test"], splits["test"]), "sequence"
        )
        images = {}
        for split, names in splits.items():
            for seq_name in names:
                seq_dir = folder / seq_name
                what = f"sequence folder (listed in {paths[split]})"
                images[seq_name] = list_folder(seq_dir, "frame-*.color.png", what)
                if not images[seq_name]:
                    raise DatasetError(
                        f"{seq_dir}: no frame-*.color.png (listed in {paths[split]})"
                    )
        # Every image's header (not its pixels): the camera is per scene.
        width, height = check_image_sizes(
            (image, paths[split])
            for split, names in splits.items()
            for seq_name in names
            for image in images[seq_name]
        )
        scale = width / WIDTH
        camera = PinholeCamera(
            width, height, FOCAL_PX * scale, FOCAL_PX * scale, width / 2, height / 2
        )
        sequences = {}
        for split, names in splits.items():
            pseudo = None
            if self.pseudo_gt:
                listed = {f"{seq}/{image.name}" for seq in names for image in images[seq]}
                pseudo = self._pseudo_gt(scene, split, listed)
            out = []
            for seq_name in names:
                frames = []
                for image in images[seq_name]:
                    name = f"{seq_name}/{image.name}"
                    if pseudo is None:
                        stem = image.name[: -len(".color.png")]
                        frames.append(
                            Frame(
                                name,
                                image,
                                read_pose_file(folder / seq_name / f"{stem}.pose.txt"),
                                camera,
                            )
                        )
                        continue
                    path, poses = pseudo
                    if name not in poses:
                        raise DatasetError(
                            f"{path}: no pose for {name!r} ({split} split; the file gives "
                            f"{len(poses)} of the split's {len(listed)} frames)"
                        )
                    focal = poses[name].extra[0] * camera.width / WIDTH
                    frame_camera = PinholeCamera(
                        camera.width,
                        camera.height,
                        focal,
                        focal,
                        camera.width / 2,
                        camera.height / 2,
                    )
                    frames.append(Frame(name, image, poses[name].cam_from_world, frame_camera))
                out.append(Sequence(seq_name, tuple(frames)))
            sequences[split] = tuple(out)
        return Scene(
            dataset=self.name,
            name=scene,
            root=folder,
            train=sequences["train"],
            test=sequences["test"],
            environment="indoor",
            ground_truth=self.ground_truths[self.pseudo_gt[0]] if self.pseudo_gt else "",
            extra=(
                {"ground_truth_file": str(self.pseudo_gt_file(scene, "test"))}
                if self.pseudo_gt
                else {}
            ),
        )
