"""Benchmark (not a test): the results reader on big files, time and peak memory.

``python -m locbench.benchmarks.inputs write DIR`` writes a toy scene and big results
files; ``python -m locbench.benchmarks.inputs valid DIR`` reads the valid one through
:func:`locbench.results.iter_pose_file` and :func:`locbench.evaluation.match_results`
and prints the time and peak memory. Run each in a fresh process on a quiet machine;
the inputs in full: docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from locbench.geometry import Pose
from locbench.machine import peak_memory_mb

TEST_FRAMES = 60


def frame_name(index: int) -> str:
    return f"seq1/frame{index:07d}.png"


def _line(name: str, pose: Pose) -> str:
    return name + " " + " ".join(f"{v:.17g}" for v in (*pose.quat, *pose.t)) + "\n"


def write_bad_results(path: Path, names: list[str], poses, size_mb: float, error_line: int) -> int:
    """Valid lines for ``names`` up to ``error_line``, a name that is no query there, then
    well-formed lines of other names up to ``size_mb`` MB; returns the line count."""
    target = size_mb * 1e6
    written, count = 0, 0
    with open(path, "w", encoding="utf-8") as handle:
        for count in range(1, sys.maxsize):
            if count < error_line:
                text = _line(names[count - 1], poses[count - 1])
            elif count == error_line:
                text = _line("seq9/not-a-query.png", poses[0])
            else:
                text = _line(f"other/frame{count:09d}.png", poses[count % len(poses)])
            handle.write(text)
            written += len(text)
            if written >= target and count > error_line:
                return count
    return count


def _pose(rng: np.random.Generator) -> Pose:
    quat = rng.normal(size=4)
    return Pose.from_quat_t(quat / np.linalg.norm(quat), rng.normal(size=3) * 10)


def cmd_write(args: argparse.Namespace) -> None:
    from locbench.testing import write_cambridge_scene

    folder = Path(args.folder)
    fixture = write_cambridge_scene(
        folder / "Cambridge", "Toy", frames=TEST_FRAMES, size=(32, 24), train_sequences=1
    )
    names = sorted(fixture.test)
    if args.error_line > len(names) + 1:
        raise SystemExit(f"--error-line: at most {len(names) + 1} (the scene's queries + 1)")
    lines = write_bad_results(
        folder / "bad.txt",
        names,
        [fixture.test[n] for n in names],
        args.size_mb,
        args.error_line,
    )
    rng = np.random.default_rng(0)
    with open(folder / "valid.txt", "w", encoding="utf-8") as handle:
        for index in range(args.queries):
            handle.write(_line(frame_name(index), _pose(rng)))
    size = (folder / "valid.txt").stat().st_size / 1e6
    print(f"bad.txt: {lines} lines; valid.txt: {args.queries} lines, {size:.0f} MB")


def large_scene(queries: int):
    """A scene of ``queries`` test frames held as a loader holds them (no image files)."""
    from locbench.cameras import SimpleRadialCamera
    from locbench.datasets.base import Frame, Scene, Sequence

    rng = np.random.default_rng(1)
    root = Path("/nonexistent/Toy")
    frames = tuple(
        Frame(
            frame_name(i),
            root / frame_name(i),
            _pose(rng),
            SimpleRadialCamera(1920, 1080, 1673.0, 960.0, 540.0, 0.0),
        )
        for i in range(queries)
    )
    train = (Sequence("seq0", frames[:1]),)
    return Scene("cambridge", "Toy", root, train, (Sequence("seq1", frames),))


def cmd_valid(args: argparse.Namespace) -> None:
    from locbench.evaluation import match_results
    from locbench.results import iter_pose_file

    start = time.perf_counter()
    scene = large_scene(args.queries)
    built, scene_peak = time.perf_counter() - start, peak_memory_mb()
    start = time.perf_counter()
    path = Path(args.folder) / "valid.txt"
    matched = match_results(iter_pose_file(path), [scene], str(path))
    read = time.perf_counter() - start
    assert len(matched.poses["Toy"]) == args.queries
    print(
        f"scene of {args.queries} test frames: {built:.1f} s, peak {scene_peak:.0f} MB; "
        f"read and matched {path.stat().st_size / 1e6:.0f} MB: {read:.1f} s, "
        f"peak {peak_memory_mb():.0f} MB"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case", choices=("write", "valid"))
    parser.add_argument("folder", type=Path)
    parser.add_argument("--size-mb", type=float, default=200.0)
    parser.add_argument("--error-line", type=int, default=41)
    parser.add_argument("--queries", type=int, default=1_000_000)
    args = parser.parse_args(argv)
    {"write": cmd_write, "valid": cmd_valid}[args.case](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
