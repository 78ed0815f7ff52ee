"""The floor of every table: the training mean pose, predicted for every query.

A localizer that cannot beat this constant has learned nothing about the
query images. The mean is :func:`locbench.geometry.mean_pose`: the mean camera
centre and the chordal L2 mean rotation of all training frames.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from locbench.datasets.base import Sequence
from locbench.errors import JobFailed, LocbenchError
from locbench.geometry import Pose, mean_pose
from locbench.localizer import Localizer, Prediction, RunContext, canonical_frames
from locbench.store import read_json, write_json

MODEL_FILE = "mean_pose.json"


class MeanPoseLocalizer(Localizer):
    """Predicts the mean training pose (mean centre, chordal mean rotation) for every frame."""

    description = "Training mean pose for every query: the floor any learner must beat"

    def __init__(self, conf: Mapping[str, Any] | None = None, context: RunContext | None = None):
        super().__init__(conf, context)
        self.cam_from_world: Pose | None = None  # the mean pose, once fitted
        self.train_frames = 0

    def fit(self, train: tuple[Sequence, ...], workdir: Path) -> None:
        # A float sum depends on its order: in the canonical one, the same frames listed
        # in any order or grouping give the same mean to the bit.
        poses = [frame.cam_from_world for frame in canonical_frames(train)]
        if not poses:
            raise JobFailed("mean-pose: the scene has no training frames")
        self.cam_from_world = mean_pose(poses)
        self.train_frames = len(poses)

    def localize(self, sequence: Sequence) -> list[Prediction]:
        if self.cam_from_world is None:
            raise RuntimeError("mean-pose: localize() before fit() or load()")
        predictions = []
        for _ in sequence:
            start = time.perf_counter()  # a constant costs nothing; recorded for uniform tables
            predictions.append(
                Prediction(self.cam_from_world, {"time_s": time.perf_counter() - start})
            )
        return predictions

    def save(self, directory: Path) -> None:
        if self.cam_from_world is None:
            raise RuntimeError("mean-pose: save() before fit()")
        # Python floats round-trip exactly through JSON (repr), so a loaded model
        # predicts bit-identical poses.
        write_json(
            Path(directory) / MODEL_FILE,
            {
                "format": 1,
                "cam_from_world_R": self.cam_from_world.R.tolist(),
                "cam_from_world_t": self.cam_from_world.t.tolist(),
                "centre_world_m": self.cam_from_world.centre.tolist(),  # for people reading it
                "train_frames": self.train_frames,
            },
        )

    def load(self, directory: Path) -> None:
        path = Path(directory) / MODEL_FILE
        try:
            state = read_json(path)
            rotation = np.array(state["cam_from_world_R"], dtype=np.float64)
            translation = np.array(state["cam_from_world_t"], dtype=np.float64)
            pose = Pose(rotation, translation)  # ValueError for NaN or inf entries
            train_frames = int(state["train_frames"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise LocbenchError(f"{path}: cannot load the mean-pose model ({exc})") from None
        if np.max(np.abs(pose.R.T @ pose.R - np.eye(3))) > 1e-9 or np.linalg.det(pose.R) < 0:
            raise LocbenchError(f"{path}: the mean-pose model's rotation is not a rotation")
        if train_frames < 1:
            raise LocbenchError(f"{path}: the mean-pose model was fitted on no frames")
        self.cam_from_world, self.train_frames = pose, train_frames

    def runtime_info(self) -> dict:
        return {"train_frames": self.train_frames}
