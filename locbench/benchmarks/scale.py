"""Benchmark (not a test): the suite at real dataset sizes, time and peak memory per part.

``locbench bench scale --parts report`` measures ``locbench report`` on a run of 7 scenes
x 2,000 queries x 7 localizers x 3 seeds (built once under ``--workdir``);
``--parts sfm-sift,retrieval,posenet,lstm`` fit and score each localizer on generated
scenes of ``--sizes`` training images, each part in a child process of its own. A part
is an entry of :data:`PARTS`: a function of the options returning :class:`Row` s. How
the inputs are built and what a row holds: docs/benchmarks.md, "At real dataset sizes".
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from locbench.config import OptionParser
from locbench.datasets.synthetic.generator import SyntheticConfig
from locbench.localizer import Localizer, Prediction
from locbench.machine import run_child
from locbench.results import iter_hloc_results
from locbench.store import default_cache_dir

IMAGE_SIZE = (64, 48)  # the placeholder images' (width, height), pixels
SEQUENCES = 2  # test sequences per scene (the block bootstrap resamples within each)
TRAIN_FRAMES = 20  # per scene: the replay's fit reads none of them
DONE_FILE = "scale-input.json"  # written last: a half-built input is rebuilt


@dataclass(frozen=True)
class Row:
    """One measurement of the table.

    Attributes:
        part: the ``--parts`` entry.
        size: what it ran on, in words (``7 scenes x 2000 queries x ...``).
        wall_s: the child process's wall time, seconds.
        peak_mb: the child process's peak resident memory, MiB (``ru_maxrss``).
        notes: anything a reader needs (exit status, what was cached).
        train_images: a localizer's training images (None: the report part).
        fit_s: the fit's time, seconds (the job's ``fit_s``).
        fit_split_s: the fit's parts, seconds (sfm-sift: features, matching,
            reconstruction, vocabulary; a learner: the frozen trunk's pass, training;
            empty for the others).
        query_ms: mean localization time per test query, milliseconds.
        median_translation_m, median_rotation_deg: the medians over every test query,
            failures counted as failures.
        localized_fraction: the test queries localized.
    """

    part: str
    size: str
    wall_s: float
    peak_mb: float
    notes: str = ""
    train_images: int | None = None
    fit_s: float | None = None
    fit_split_s: dict[str, float] = field(default_factory=dict)
    query_ms: float | None = None
    median_translation_m: float | None = None
    median_rotation_deg: float | None = None
    localized_fraction: float | None = None


# -- the replayed localizers --------------------------------------------------------


class Replay(Localizer):
    """Answers each query with the pose its localizer's hloc file gives for the job's seed.

    The file is ``<results>/<name>__seed<seed>.txt``; names are ``SCENE/seqN/frame.png``.
    A query the file does not list is a failure.
    """

    description = "Poses read back from generated hloc results files (benchmarks only)"
    default_conf = {"results": ""}

    def fit(self, train: tuple, workdir: Path) -> None:
        prefix = self.context.scene.split("/", 1)[-1] + "/"
        path = Path(self.conf["results"]) / f"{self.name}__seed{self.context.seed}.txt"
        self.poses = {
            line.name[len(prefix) :]: (line.quat, line.t)
            for line in iter_hloc_results(path)
            if line.name.startswith(prefix)
        }

    def localize(self, sequence) -> list[Prediction]:
        from locbench.geometry import Pose

        found = [self.poses.get(frame.name) for frame in sequence]
        return [
            Prediction.failure() if f is None else Prediction(Pose.from_quat_t(*f)) for f in found
        ]


def replay_name(index: int) -> str:
    """The table name of replayed localizer ``index`` (its spec: :func:`replay_spec`)."""
    return f"replay-{index}"


def replay_spec(index: int) -> str:
    """The ``--localizers`` path of replayed localizer ``index``."""
    return f"locbench.benchmarks.scale:Replay{index}"  # (not __name__: __main__ when run)


_REPLAYS: dict[str, type[Replay]] = {}


def __getattr__(attr: str) -> type[Replay]:
    """``Replay<N>``: a :class:`Replay` named ``replay-<N>`` (the runner names a column by
    its class's ``name``, so each localizer of the run is a class of its own)."""
    index = attr.removeprefix("Replay")
    if not (attr.startswith("Replay") and index.isdigit()):
        raise AttributeError(f"module 'locbench.benchmarks.scale' has no attribute {attr!r}")
    if attr not in _REPLAYS:
        _REPLAYS[attr] = type(attr, (Replay,), {"name": replay_name(int(index))})
    return _REPLAYS[attr]


# -- the generated input ------------------------------------------------------------


def _walk(rng: np.random.Generator, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """A camera walk: (centres (frames, 3) m, cam_from_world rotations (frames, 3, 3))."""
    from locbench.geometry import look_at

    angle = np.linspace(0.0, 2 * np.pi, frames, endpoint=False) + rng.uniform(0, 2 * np.pi)
    radius = 20.0 + 2.0 * np.sin(3 * angle)
    centres = np.c_[radius * np.cos(angle), radius * np.sin(angle), np.full(frames, 1.6)]
    ahead = np.roll(centres, -1, axis=0) - centres
    rotations = np.stack([look_at(c, c + d).R for c, d in zip(centres, ahead, strict=True)])
    return centres, rotations


def _frame_names(frames: int, sequences: int) -> list[str]:
    per = -(-frames // sequences)
    return [f"seq{1 + i // per}/frame{i % per:05d}.png" for i in range(frames)]


def write_scene(folder: Path, queries: int, rng: np.random.Generator) -> dict[str, Any]:
    """A Cambridge-layout scene of ``queries`` test frames; returns its test truth
    (``names``, ``centres`` (N, 3), ``rotations`` (N, 3, 3)) for the results files."""
    from PIL import Image

    from locbench.datasets.cambridge import write_split_file
    from locbench.geometry import Pose

    folder.mkdir(parents=True, exist_ok=True)
    placeholder = folder / "placeholder.png"
    Image.new("L", IMAGE_SIZE).save(placeholder)
    width, height = IMAGE_SIZE
    (folder / "cameras.txt").write_text(
        f"1 PINHOLE {width} {height} 50 50 {width / 2} {height / 2}\n", encoding="utf-8"
    )
    truth = {}
    for split, frames, sequences in (("train", TRAIN_FRAMES, 1), ("test", queries, SEQUENCES)):
        centres, rotations = _walk(rng, frames)
        prefix = "train-" if split == "train" else ""
        names = [prefix + name for name in _frame_names(frames, sequences)]
        for name in names:
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            os.link(placeholder, folder / name)
        entries = [
            (name, Pose(rotation, -rotation @ centre))
            for name, centre, rotation in zip(names, centres, rotations, strict=True)
        ]
        write_split_file(folder / f"dataset_{split}.txt", entries)
        truth = {"names": names, "centres": centres, "rotations": rotations}
    return truth


def _ar1(rng: np.random.Generator, frames: int, rho: float = 0.9) -> np.ndarray:
    """Unit-variance AR(1) noise along a sequence: a localizer off at t is off at t + 1."""
    z = rng.standard_normal(frames)
    out = np.empty(frames)
    out[0] = z[0]
    for i in range(1, frames):
        out[i] = rho * out[i - 1] + np.sqrt(1 - rho**2) * z[i]
    return out


def _rotate(axes: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    """Rodrigues: rotations (N, 3, 3) about unit ``axes`` (N, 3) by ``angles_rad`` (N,)."""
    k = np.zeros((len(axes), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
    k -= k.transpose(0, 2, 1)
    s, c = np.sin(angles_rad)[:, None, None], np.cos(angles_rad)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def result_lines(
    scene: str, truth: dict[str, Any], scale_m: float, failures: float, rng: np.random.Generator
) -> Iterator[str]:
    """hloc lines of one localizer and seed on one scene: translation errors
    ``scale_m exp(0.8 z)`` (z AR(1)), rotation errors 4°/m of it, a ``failures``
    fraction of the queries left out."""
    from locbench.geometry import rotmat_to_quat

    names, centres, rotations = truth["names"], truth["centres"], truth["rotations"]
    z = _ar1(rng, len(names))
    error_m = scale_m * np.exp(0.8 * z)
    error_rad = np.deg2rad(4.0 * error_m * np.exp(0.3 * rng.standard_normal(len(names))))
    est_centres = centres + error_m[:, None] * _unit(rng, len(names))
    est_rotations = _rotate(_unit(rng, len(names)), error_rad) @ rotations
    kept = rng.random(len(names)) >= failures
    for i in np.flatnonzero(kept):
        t = -est_rotations[i] @ est_centres[i]
        values = (*rotmat_to_quat(est_rotations[i]), *t)
        yield f"{scene}/{names[i]} " + " ".join(f"{v:.17g}" for v in values) + "\n"


def build_run(workdir: Path, scenes: int, queries: int, localizers: int, seeds: int) -> Path:
    """The run folder of that size under ``workdir`` (built and cached; see the module
    docstring); a ``locbench compare`` that fails is a RuntimeError."""
    size = {"scenes": scenes, "queries": queries, "localizers": localizers, "seeds": seeds}
    base = Path(workdir) / "s{scenes}-q{queries}-l{localizers}-r{seeds}".format(**size)
    run_dir = base / "run"
    done = base / DONE_FILE
    if done.is_file() and json.loads(done.read_text(encoding="utf-8")) == size:
        return run_dir
    shutil.rmtree(base, ignore_errors=True)
    rng = np.random.default_rng([scenes, queries, localizers, seeds])
    names = [f"Scene{i:02d}" for i in range(scenes)]
    truths = {name: write_scene(base / "data" / name, queries, rng) for name in names}
    results = base / "results"
    results.mkdir()
    for index in range(localizers):
        scale_m = 0.05 * 1.6**index  # 5 cm to a few metres: contenders and laggards
        failures = 0.005 + 0.01 * index
        for seed in range(seeds):
            seed_scale = scale_m * np.exp(0.1 * rng.standard_normal())  # a training run's own
            with open(results / f"{replay_name(index)}__seed{seed}.txt", "w") as handle:
                for name in names:
                    handle.writelines(result_lines(name, truths[name], seed_scale, failures, rng))
    command = [
        sys.executable, "-m", "locbench", "compare", "--dataset", "cambridge",
        "--root", str(base / "data"), "--scenes", ",".join(names),
        "--localizers", ",".join(replay_spec(i) for i in range(localizers)),
        "--seeds", str(seeds), "--set", f"results={results}", "--out", str(run_dir),
        "--workdir", str(base / "cache"),
    ]  # fmt: skip
    finished = subprocess.run(command, stdout=subprocess.DEVNULL, check=False)
    if finished.returncode not in (0, 1) or not (run_dir / "run.json").is_file():
        raise RuntimeError(f"building the run failed: exit status {finished.returncode}")
    done.write_text(json.dumps(size) + "\n", encoding="utf-8")
    return run_dir


# -- the measurements -----------------------------------------------------------------


def part_report(args: argparse.Namespace) -> list[Row]:
    """``locbench report RUN`` on the generated run, in a fresh process."""
    run_dir = build_run(args.workdir, args.scenes, args.queries, args.localizers, args.seeds)
    run = run_child([sys.executable, "-m", "locbench", "report", str(run_dir)], subprocess.DEVNULL)
    wall, peak, status = run.wall_s, run.max_rss_mb, run.status
    size = (
        f"{args.scenes} scenes x {args.queries} queries x {args.localizers} localizers "
        f"x {args.seeds} seeds"
    )
    notes = "tables, plots, bootstrap" + ("" if status == 0 else f"; exit status {status}")
    return [Row("report", size, wall, peak, notes)]


# -- localizers at size ---------------------------------------------------------------

INDOOR_WALK_M = 50.0  # the indoor scenes' training frames are spaced INDOOR_WALK_M / N
TRAIN_WALKS = 4
FULL_TRAIN_IMAGES = 1500  # Cambridge's GreatCourt: 1,532
FULL_SIZE = (1920, 1080)
URBAN_SPACING_M = 2.0  # the urban canyon's default training-frame spacing (world.py)
LEARNERS = ("posenet", "lstm")
# a fit's parts, as the localizers' runtime_info names them (sfm-sift; the learners)
FIT_SPLIT = {
    "features": "fit_features_s",
    "matching": "fit_matching_s",
    "reconstruction": "fit_reconstruction_s",
    "vocabulary": "fit_vocabulary_s",
    "frozen pass": "fit_frozen_pass_s",
    "training": "fit_training_s",
}


@dataclass(frozen=True)
class SceneSpec:
    """A generated scene of the benchmark: world, camera and generator options."""

    world: str
    camera: str
    config: SyntheticConfig

    @property
    def train_images(self) -> int:
        return self.config.train_sequences * self.config.train_frames


def indoor_scene(train_images: int, test_frames: int) -> SceneSpec:
    """The issue's indoor scene of ``train_images`` (rounded down to 4 walks' worth)."""
    frames = max(2, train_images // TRAIN_WALKS)
    config = SyntheticConfig(
        width=640,
        height=480,
        supersample=1,
        train_sequences=TRAIN_WALKS,
        train_frames=frames,
        test_sequences=1,
        test_frames=test_frames,
        frame_spacing_m=INDOOR_WALK_M / (TRAIN_WALKS * frames),
    )
    return SceneSpec("indoor", "perspective-90", config)


def full_scene(test_frames: int) -> SceneSpec:
    """The outdoor 1920x1080 scene of 1,500 training images, its walks as long as the
    default scene's (75 frames at the urban canyon's 2.0 m: 5x denser)."""
    frames = FULL_TRAIN_IMAGES // TRAIN_WALKS
    spacing = URBAN_SPACING_M * SyntheticConfig().train_frames / frames
    width, height = FULL_SIZE
    config = SyntheticConfig(
        width=width,
        height=height,
        supersample=1,
        train_sequences=TRAIN_WALKS,
        train_frames=frames,
        test_sequences=1,
        test_frames=test_frames,
        frame_spacing_m=spacing,
    )
    return SceneSpec("urban-canyon", "perspective-90", config)


def render(data: Path, scene: SceneSpec) -> Path:
    """The scene's folder under ``data`` (``locbench bench structure``'s cache layout),
    rendered in a child process unless cached; a failed render is a RuntimeError."""
    command = [
        sys.executable, "-m", "locbench.benchmarks.scale", "--child-render", str(data),
        scene.world, scene.camera, json.dumps(scene.config.to_dict()),
    ]  # fmt: skip
    finished = subprocess.run(command, stdout=subprocess.PIPE, text=True, check=False)
    if finished.returncode != 0:
        raise RuntimeError(f"rendering {scene.world} failed: exit status {finished.returncode}")
    return Path(finished.stdout.strip().splitlines()[-1])


def _render_child(argv: list[str]) -> int:
    from locbench.benchmarks.structure import scene_dir

    data, world, camera, config = Path(argv[0]), argv[1], argv[2], json.loads(argv[3])
    print(scene_dir(data, world, camera, SyntheticConfig(**config)), flush=True)
    return 0


def fit_and_score(localizer: str, folder: Path, sets: list[str]) -> tuple[Any, dict, dict]:
    """``locbench compare`` of one localizer on one scene folder, in a fresh process with
    an empty model cache; returns (its :class:`~locbench.machine.ChildRun`, the job's
    record (empty when it left none), the job's score (empty unless it is done))."""
    with tempfile.TemporaryDirectory(prefix=f"locbench-scale-{localizer}-") as work:
        command = [
            sys.executable, "-m", "locbench", "compare", "--dataset", "cambridge",
            "--root", str(folder.parent), "--scenes", folder.name, "--localizers", localizer,
            "--out", f"{work}/run", "--workdir", f"{work}/cache",
        ]  # fmt: skip
        for assignment in sets:
            command += ["--set", assignment]
        run = run_child(command, subprocess.DEVNULL)
        jobs = sorted(Path(work, "run", "jobs").glob(f"*__{localizer}__seed0"))
        record = score = {}
        if jobs and (jobs[0] / "job.json").is_file():
            record = json.loads((jobs[0] / "job.json").read_text(encoding="utf-8"))
        if record.get("status") == "done":
            score = json.loads((jobs[0] / "metrics.json").read_text(encoding="utf-8"))
    return run, record, score


def localizer_row(localizer: str, scene: SceneSpec, folder: Path, sets: list[str]) -> Row:
    """One localizer fitted and scored on one generated scene (:func:`fit_and_score`)."""
    run, record, score = fit_and_score(localizer, folder, sets)
    config = scene.config
    size = (
        f"{scene.world} {config.width}x{config.height}, {scene.train_images} training / "
        f"{config.test_sequences * config.test_frames} test"
    )
    notes = [f"exit status {run.status}"] if run.status not in (0, 1) or not record else []
    if record.get("status") == "failed":
        notes.append(f"failed: {record.get('message', '')}")
    notes += sets
    info = record.get("runtime_info", {}) if score else {}
    queries = score.get("queries") or 0
    return Row(
        part=localizer,
        size=size,
        wall_s=run.wall_s,
        peak_mb=run.max_rss_mb,
        notes="; ".join(notes),
        train_images=scene.train_images,
        fit_s=record["fit_s"] if score else None,
        fit_split_s={k: info[key] for k, key in FIT_SPLIT.items() if key in info},
        query_ms=1000 * record["localize_s"] / queries if queries else None,
        median_translation_m=score.get("median_translation_m"),
        median_rotation_deg=score.get("median_rotation_deg"),
        localized_fraction=score.get("localized_fraction"),
    )


def localizer_part(localizer: str) -> Callable[[argparse.Namespace], list[Row]]:
    """The part measuring ``localizer`` at each ``--sizes`` (sfm-sift also on the
    ``--full`` scene)."""

    def part(args: argparse.Namespace) -> list[Row]:
        scenes = [indoor_scene(n, args.test_frames) for n in args.sizes]
        if args.full and localizer == "sfm-sift":
            scenes.append(full_scene(args.test_frames))
        learner = args.learner_epochs and localizer in LEARNERS
        sets = [f"train.epochs={args.learner_epochs}"] if learner else []
        rows = []
        for scene in scenes:
            row = localizer_row(localizer, scene, render(args.data, scene), sets)
            print(markdown([row], header=not rows), flush=True)  # a long part shows its rows
            rows.append(row)
        return rows

    return part


PARTS: dict[str, Callable[[argparse.Namespace], list[Row]]] = {
    "report": part_report,
    **{name: localizer_part(name) for name in ("sfm-sift", "retrieval", *LEARNERS)},
}


def _cell(value: float | None, spec: str, scale: float = 1.0) -> str:
    return "–" if value is None else format(value * scale, spec)


def markdown(rows: list[Row], header: bool = True) -> str:
    """The rows as a Markdown table (``header``: with its two header lines)."""
    lines = [
        "| part | size | wall s | peak memory MiB | fit s | fit ms per training image "
        "| fit split s | query ms | median cm, ° | localized | notes |",
        "|:--|:--|--:|--:|--:|--:|:--|--:|--:|--:|:--|",
    ]
    lines = lines if header else []
    for r in rows:
        split = " / ".join(f"{k} {v:.0f}" for k, v in r.fit_split_s.items())
        per_image = r.fit_s / r.train_images if r.fit_s is not None and r.train_images else None
        median = (
            "–"
            if r.median_translation_m is None
            else f"{100 * r.median_translation_m:.2f}, {r.median_rotation_deg:.3f}"
        )
        cells = [
            r.part, r.size, f"{r.wall_s:.1f}", f"{r.peak_mb:.0f}", _cell(r.fit_s, ".0f"),
            _cell(per_image, ".0f", 1000), split or "–", _cell(r.query_ms, ".0f"), median,
            _cell(r.localized_fraction, ".0%"), r.notes,
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _positive(text: str) -> int:
    value = int(text) if text.isdigit() else 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def _sizes(text: str) -> list[int]:
    return [_positive(t) for t in text.split(",") if t]


def _parts(text: str) -> list[str]:
    parts = [p for p in text.split(",") if p]
    unknown = [p for p in parts if p not in PARTS]
    if unknown or not parts:
        raise argparse.ArgumentTypeError(
            f"unknown part(s) {', '.join(unknown) or repr(text)} (known: {', '.join(PARTS)})"
        )
    return parts


def parser() -> argparse.ArgumentParser:
    p = OptionParser(prog="locbench bench scale", description=__doc__.splitlines()[0])
    p.add_argument("--parts", type=_parts, default=list(PARTS), help=f"of {', '.join(PARTS)}")
    p.add_argument("--scenes", type=_positive, default=7)
    p.add_argument("--queries", type=_positive, default=2000, help="test queries per scene")
    p.add_argument("--localizers", type=_positive, default=7)
    p.add_argument("--seeds", type=_positive, default=3)
    p.add_argument(
        "--workdir",
        type=Path,
        default=default_cache_dir() / "bench-scale",
        help="generated inputs, cached (default: $LOCBENCH_CACHE/bench-scale)",
    )
    p.add_argument(
        "--sizes",
        type=_sizes,
        default=[300, 1000, 4000],
        help="training images of the localizers' indoor scenes (comma-separated; empty "
        "with --full: that scene only)",
    )
    p.add_argument("--test-frames", type=_positive, default=80, help="test queries, one walk")
    p.add_argument(
        "--full", action="store_true", help="sfm-sift also on the 1920x1080 1,500-image scene"
    )
    p.add_argument(
        "--learner-epochs", type=_positive, help="the learners' epochs (default: the preset's)"
    )
    p.add_argument(
        "--data",
        type=Path,
        default=default_cache_dir() / "bench-scale" / "scenes",
        help="generated scenes, cached (default: $LOCBENCH_CACHE/bench-scale/scenes)",
    )
    p.add_argument("--json", type=Path, help="also write the rows to this JSON file")
    return p


def main(argv: list[str] | None = None) -> int:
    """``locbench bench scale``: measure each ``--parts`` entry, print the table."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child-render"]:
        return _render_child(argv[1:])
    args = parser().parse_args(argv)
    rows = [row for part in args.parts for row in PARTS[part](args)]
    print("\n" + markdown(rows), flush=True)
    if args.json:
        args.json.write_text(json.dumps([asdict(r) for r in rows], indent=2) + "\n")
    failed = ("exit status", "failed:")
    return 0 if all(not any(f in r.notes for f in failed) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
