"""Test localizers (loaded by dotted path ``plugins:Name`` with tests/ on sys.path)."""

from __future__ import annotations

import json
import os
from pathlib import Path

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


class WrongCountLocalizer(Localizer):
    description = "returns too few predictions (test plug-in)"

    def fit(self, train, workdir):
        pass

    def localize(self, sequence):
        return []
