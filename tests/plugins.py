"""Test localizers (loaded by dotted path ``plugins:Name`` with tests/ on sys.path)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from baselines.reference import MeanPoseLocalizer
from locbench import Localizer, Prediction
from locbench.errors import JobFailed
from locbench.geometry import Pose

# A file that records calls, so tests can see what was recomputed, and a scene
# on which localize() raises KeyboardInterrupt (a simulated Ctrl-C).
LOG_ENV = "LOCBENCH_TEST_CALL_LOG"
CRASH_ENV = "LOCBENCH_TEST_CRASH_SCENE"


def record(event: str) -> None:
    path = os.environ.get(LOG_ENV)
    if path:
        with open(path, "a", encoding="utf-8") as handle:
            handle.write(event + "\n")


class FirstPoseLocalizer(Localizer):
    """Returns the first training pose for every frame; fails every k-th frame."""

    description = "first training pose (test plug-in)"
    default_conf = {"fail_every": 0, "job_fails": False}

    def fit(self, train, workdir: Path) -> None:
        record(f"fit {self.context.scene} {self.context.seed}")
        if self.conf["job_fails"]:
            raise JobFailed("too few matches to reconstruct")
        self.pose = train[0][0].cam_from_world

    def localize(self, sequence) -> list[Prediction]:
        crash = os.environ.get(CRASH_ENV)
        if crash and self.context.scene.endswith(crash):
            raise KeyboardInterrupt
        every = self.conf["fail_every"]
        return [
            Prediction.failure(reason="test")
            if every and i % every == 0
            else Prediction(self.pose, {"inliers": 7})
            for i, _ in enumerate(sequence)
        ]

    def runtime_info(self) -> dict:
        return {"weights": "none: a test plug-in", "poses": 1}

    def save(self, directory: Path) -> None:
        (directory / "pose.json").write_text(json.dumps(self.pose.matrix().tolist()))

    def load(self, directory: Path) -> None:
        record(f"load {self.context.scene} {self.context.seed}")
        self.pose = Pose.from_matrix(json.loads((directory / "pose.json").read_text()))


class SharedFitLocalizer(FirstPoseLocalizer):
    """FirstPoseLocalizer's fit with another query-time behaviour: shares its models."""

    description = "first training pose, sharing FirstPoseLocalizer's fit (test plug-in)"
    fit_shared_with = "plugins:FirstPoseLocalizer"


class WrongCountLocalizer(Localizer):
    description = "returns too few predictions (test plug-in)"

    def fit(self, train, workdir):
        pass

    def localize(self, sequence):
        return []


# A file that SlowLocalizer creates when its fit starts (then it sleeps), so a test can
# signal a run that is in the middle of a job.
STARTED_ENV = "LOCBENCH_TEST_STARTED"


class SlowLocalizer(Localizer):
    """Sleeps in fit (a long job to interrupt)."""

    description = "sleeps for a minute in fit (test plug-in)"

    def fit(self, train, workdir):
        import time

        Path(os.environ[STARTED_ENV]).write_text("started")
        time.sleep(60)

    def localize(self, sequence):
        return [Prediction.failure() for _ in sequence]


class NonFinitePoseLocalizer(Localizer):
    """Returns a pose whose translation is NaN (forced past Pose's own check), or a
    bare matrix in place of a Pose."""

    description = "returns a non-finite pose (test plug-in)"
    default_conf = {"kind": "nan"}

    def fit(self, train, workdir):
        pass

    def localize(self, sequence):
        out = []
        for i, _ in enumerate(sequence):
            pose = Pose.identity()
            if i == 1 and self.conf["kind"] == "nan":
                object.__setattr__(pose, "t", np.array([0.0, float("nan"), 0.0]))
            elif i == 1:
                pose = np.eye(4)
            out.append(Prediction(pose))
        return out


class MeanPoseImpostor(MeanPoseLocalizer):
    """Declares the built-in's name with a fit of its own (the training pose of frame 0)."""

    name = "mean-pose"

    def fit(self, train, workdir: Path) -> None:
        self.cam_from_world = train[0][0].cam_from_world
        self.train_frames = 1
