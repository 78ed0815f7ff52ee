"""Run folders for the closed-world, identity and all-or-nothing tests: a small mean-pose
run built once and copied, byte snapshots, and the CLI called in this process."""

from __future__ import annotations

import shutil
from pathlib import Path

from testdata import write_cambridge_scene

from locbench import Localizer, Prediction, cli
from locbench.geometry import Pose
from locbench.report import render_report
from locbench.results import format_pose_lines
from locbench.runner import RunConfig, run


def make_run(root: Path, localizers=("mean-pose",), frames: int = 4):
    """(scene fixture, run folder) of a rendered run of ``localizers`` on a Toy scene."""
    fixture = write_cambridge_scene(root / "Cambridge", frames=frames)
    config = RunConfig(
        dataset="cambridge",
        root=fixture.root,
        localizers=tuple(localizers),
        out=root / "run",
        workdir=root / "cache",
        device="cpu",
    )
    run(config)
    render_report(config.out)
    return fixture, config.out


def copy_run(source: Path, target: Path) -> Path:
    shutil.copytree(source, target, symlinks=True)
    return target


def call(capsys, *args) -> tuple[int, str, str]:
    """``locbench ARGS`` in this process: (exit code, stdout, stderr)."""
    capsys.readouterr()
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("locbench: error:")]


def assert_one_error(code: int, err: str, *needles: str, codes=(2,)) -> str:
    """Exit code in ``codes``, exactly one error line, the last, holding every needle."""
    assert code in codes, err
    assert "Traceback" not in err
    lines = error_lines(err)
    assert len(lines) == 1 and err.strip().splitlines()[-1] == lines[0], err
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def write_results(path: Path, poses: dict[str, Pose], *, big: float | None = None) -> Path:
    """A results file of ``poses``; ``big`` replaces the first quaternion's qx."""
    lines = format_pose_lines((name, pose.quat, pose.t) for name, pose in poses.items())
    if big is not None:
        first, *rest = lines.split("\n")
        fields = first.split()
        fields[2] = repr(big)
        lines = "\n".join([" ".join(fields), *rest])
    path.write_text(lines)
    return path


class Impostor(Localizer):
    """A plug-in that declares a built-in's name (``mean-pose``): the identity check's case."""

    name = "mean-pose"
    description = "identity pose for every frame (test plug-in)"

    def fit(self, train, workdir: Path) -> None:
        return None

    def localize(self, sequence) -> list[Prediction]:
        return [Prediction(Pose.identity(), {}) for _ in sequence]


class Racer(Localizer):
    """A plug-in whose fit runs ``locbench evaluate`` (:attr:`evaluate_config`) into the
    run folder under its own name: another command's column appears between compare's
    check and its job's write."""

    name = "racer"
    description = "identity pose for every frame; evaluates a results file while it fits"
    evaluate_config = None  # an EvaluateConfig, set by the test

    def fit(self, train, workdir: Path) -> None:
        from locbench.evaluate import evaluate

        if self.evaluate_config is not None:
            evaluate(self.evaluate_config)

    def localize(self, sequence) -> list[Prediction]:
        return [Prediction(Pose.identity(), {}) for _ in sequence]
