"""Benchmark of ``sfm-sift`` on the synthetic scenes: accuracy, mapping and query time.

``locbench bench structure`` (or ``python -m locbench.benchmarks.structure``) renders the
requested synthetic scenes, maps each from its training walks, localizes every test
frame and prints two Markdown tables, one row per scene (accuracy and mapping time;
per-query time beside OpenCV's SIFT); ``--json`` also writes the rows.
``--panel tuning|test`` runs a panel's scenes (:mod:`locbench.benchmarks.panels`) in place
of ``--worlds``, ``--cameras`` and the scene options. :func:`run_scene` is one scene's
measurement. The columns: docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from locbench import store
from locbench.benchmarks.panels import PANELS, panel
from locbench.config import parse_assignments
from locbench.datasets.synthetic.cli import config_from_args
from locbench.datasets.synthetic.generator import SyntheticConfig, ensure_scene
from locbench.errors import LocbenchError

WORLDS = ("urban-canyon", "indoor")
CAMERAS = ("perspective-90", "fisheye-130", "fisheye-180")
DEFAULT_WORLDS = ("urban-canyon",)  # the default scene; the others on request
DEFAULT_CAMERAS = ("perspective-90",)
SCENE = SyntheticConfig()  # the default scene's options
RECALLS = ((0.02, 2.0), (0.01, 1.0))  # (metres, degrees): bench peers' two recalls


def recall_key(metres: float, degrees: float) -> str:
    """``recall_2cm_2deg`` for (0.02, 2.0)."""
    return f"recall_{round(100 * metres)}cm_{round(degrees)}deg"


# the map's figures a row copies from the fitted localizer's runtime_info
MAP_FIGURES = (
    "points3D",
    "vocabulary_words",
    "vocabulary_words_target",
    "index_descriptors",
    "verified_pairs",
    "alignment_residual_median_m",
    "registered_images",
    "pairs",
    "mean_features_per_image",
    "fit_features_s",
    "fit_matching_s",
    "fit_reconstruction_s",
    "fit_vocabulary_s",
)


def scene_dir(data: Path, world: str, camera: str, config: SyntheticConfig) -> Path:
    """The folder of one synthetic scene under ``data``, rendered unless it holds one
    rendered with ``config`` whose files match its manifest.

    The folder's name, ``<world>-<camera>-<key>`` (``key``: of ``config``), is the
    scene's name in the tables; scenes of other options sit beside it.
    """
    text = json.dumps(config.to_dict(), sort_keys=True)
    folder = data / f"{world}-{camera}-{hashlib.sha256(text.encode()).hexdigest()[:10]}"
    ensure_scene(folder, world, camera, config, required=config)
    return folder


def run_scene(
    folder: Path,
    conf: dict[str, Any],
    seed: int = 0,
    preset: str | None = None,
    results: Path | None = None,
) -> dict[str, Any]:
    """Fit and evaluate sfm-sift on one scene folder; returns the row of figures.

    ``results``: also write the localized queries' poses there, hloc's ``name qw qx qy qz
    tx ty tz`` per line (``locbench bench peers`` scores them as hloc's are).
    """
    import cv2

    from baselines.structure import SfmSiftLocalizer
    from locbench.datasets.cambridge import CambridgeDataset
    from locbench.errors import JobFailed
    from locbench.geometry import rotation_error_deg, translation_error_m
    from locbench.jobs import cap_threads
    from locbench.localizer import RunContext
    from locbench.results import format_pose_lines

    scene = CambridgeDataset().load_scene(folder.parent, folder.name)
    resolved = SfmSiftLocalizer.resolve_conf(conf, preset)
    cpus = SfmSiftLocalizer.declared_resources("cpu", resolved).cpus
    cap_threads(cpus)  # as a job's pools are capped (BLAS, OpenCV)
    context = RunContext(seed, "cpu", scene.environment, f"synthetic/{scene.name}", cpus)
    localizer = SfmSiftLocalizer(resolved, context)
    row: dict[str, Any] = {
        "scene": scene.name,
        "environment": scene.environment,
        "preset": preset,
        "train": len(scene.train_frames),
        "test": len(scene.test_frames),
        "cpus": cpus,
    }
    with tempfile.TemporaryDirectory() as work:
        start = time.perf_counter()
        try:
            localizer.fit(scene.train, Path(work))
        except JobFailed as exc:
            return {**row, "failed": str(exc)}
        row["mapping_s"] = time.perf_counter() - start
    info = localizer.runtime_info()
    row.update({key: info[key] for key in MAP_FIGURES if key in info})
    anchor = cv2.SIFT_create()  # the reference: OpenCV's defaults
    translation, rotation, times, poses = [], [], [], []
    queries: list[dict[str, Any]] = []  # per query: inliers, correspondences, features
    for sequence in scene.test:
        for frame, prediction in zip(sequence, localizer.localize(sequence), strict=True):
            grey = cv2.cvtColor(frame.load_image(), cv2.COLOR_RGB2GRAY)
            tick = time.perf_counter()
            anchor.detectAndCompute(grey, None)
            opencv_s = time.perf_counter() - tick
            times.append(
                [
                    prediction.info[k]
                    for k in ("time_features_s", "time_matching_s", "time_ransac_s")
                ]
                + [opencv_s]
            )
            queries.append(
                {k: prediction.info.get(k) for k in ("inliers", "correspondences", "features")}
            )
            if prediction.localized:
                poses.append((frame.name, prediction.cam_from_world))
                translation.append(
                    translation_error_m(prediction.cam_from_world, frame.cam_from_world)
                )
                rotation.append(rotation_error_deg(prediction.cam_from_world, frame.cam_from_world))
            else:
                translation.append(np.inf)
                rotation.append(180.0)
    if results is not None:
        results.write_text(
            format_pose_lines((name, pose.quat, pose.t) for name, pose in poses), encoding="utf-8"
        )
    row.update(query_figures(np.array(translation), np.array(rotation), np.array(times)))
    for query, t, r in zip(queries, translation, rotation, strict=True):
        query.update(translation_m=t if np.isfinite(t) else None, rotation_deg=r)
    row["queries"] = queries  # for --json (why it fails where it does); not in the tables
    return row


def query_figures(
    translation: np.ndarray, rotation: np.ndarray, times: np.ndarray
) -> dict[str, float]:
    """The row's accuracy and per-query time figures.

    Args:
        translation: (N,) metres, inf where not localized; rotation: (N,) degrees.
        times: (N, 4) seconds per query: SIFT, matching, RANSAC, OpenCV's SIFT.
    """
    from locbench.metrics import recall

    total = times[:, :3].sum(1)
    localized = np.isfinite(translation)
    return dict(
        localized_fraction=float(localized.mean()),
        **{recall_key(m, d): recall(translation, rotation, m, d) for m, d in RECALLS},
        median_translation_m=float(np.median(translation)),
        median_rotation_deg=float(np.median(rotation)),
        median_translation_localized_m=float(np.median(translation[localized]))
        if localized.any()
        else float("inf"),
        median_features_ms=1000 * float(np.median(times[:, 0])),
        median_after_features_ms=1000 * float(np.median(times[:, 1] + times[:, 2])),
        median_matching_ms=1000 * float(np.median(times[:, 1])),
        median_ransac_ms=1000 * float(np.median(times[:, 2])),
        median_total_ms=1000 * float(np.median(total)),
        mean_total_ms=1000 * float(np.mean(total)),
        median_opencv_sift_ms=1000 * float(np.median(times[:, 3])),
        median_ratio_to_opencv=float(np.median(total / times[:, 3])),
    )


def markdown(rows: list[dict[str, Any]]) -> str:
    """Two Markdown tables: accuracy and mapping, then per-query time."""
    accuracy = [
        "| scene | preset | train/test | localized | median t (cm) | median R (°) "
        "| recall (2 cm, 2°) / (1 cm, 1°) "
        "| mapping (s) | SIFT / match / triangulate / vocabulary (s) | 3D points | words |",
        "|" + "---|" * 11,
    ]
    speed = [
        "| scene | preset | SIFT (ms) | search + RANSAC (ms) | search (ms) | RANSAC (ms) "
        "| total (ms) | OpenCV SIFT (ms) | total / OpenCV SIFT |",
        "|" + "---|" * 9,
    ]
    for r in rows:
        name = f"| {r['scene']} | {r.get('preset') or 'default'} "
        if "failed" in r:
            accuracy.append(f"{name}| {r['train']}/{r['test']} | failed: {r['failed']} |")
            continue
        split = " / ".join(
            f"{r[k]:.1f}" if k in r else "-"
            for k in (
                "fit_features_s",
                "fit_matching_s",
                "fit_reconstruction_s",
                "fit_vocabulary_s",
            )
        )
        keys = (recall_key(m, d) for m, d in RECALLS)
        recalls = " / ".join(f"{100 * r[k]:.0f}%" if k in r else "-" for k in keys)
        accuracy.append(
            f"{name}| {r['train']}/{r['test']} | {100 * r['localized_fraction']:.1f}% "
            f"| {100 * r['median_translation_m']:.2f} | {r['median_rotation_deg']:.3f} "
            f"| {recalls} | {r['mapping_s']:.1f} | {split} | {r.get('points3D', 0)} "
            f"| {r.get('vocabulary_words', 0)} |"
        )
        speed.append(
            f"{name}| {r['median_features_ms']:.1f} | {r['median_after_features_ms']:.1f} "
            f"| {r['median_matching_ms']:.1f} | {r['median_ransac_ms']:.1f} "
            f"| {r['median_total_ms']:.1f} | {r['median_opencv_sift_ms']:.1f} "
            f"| {r['median_ratio_to_opencv']:.2f} |"
        )
    return "\n".join(accuracy) + "\n\n" + "\n".join(speed)


def read_rows(path: Path, what: str, keys: frozenset[str] = frozenset({"scene"})) -> list[dict]:
    """The rows a benchmark run wrote with ``--json`` (``what``: which, for the message),
    each a dict with ``keys``; a LocbenchError naming the file when it cannot be read or
    holds other than such rows."""
    try:
        rows = store.read_json(path)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LocbenchError(f"{path}: cannot read the rows of {what}: {exc}") from None
    if not isinstance(rows, list) or not all(
        isinstance(r, dict) and keys <= r.keys() for r in rows
    ):
        raise LocbenchError(f"{path}: not the rows of {what} (--json)")
    return rows


def add_scene_options(parser: argparse.ArgumentParser) -> None:
    """The options of the rendered scenes (``--data``, sizes, ``--seed``), with the
    default scene's values, shared by ``bench structure`` and ``bench peers``; read them
    with ``config_from_args``."""
    parser.add_argument("--data", type=Path, default=Path("bench_data/structure"))
    parser.add_argument("--width", type=int, default=SCENE.width)
    parser.add_argument("--height", type=int, default=SCENE.height)
    parser.add_argument("--train-sequences", type=int, default=SCENE.train_sequences)
    parser.add_argument("--train-frames", type=int, default=SCENE.train_frames)
    parser.add_argument("--test-sequences", type=int, default=SCENE.test_sequences)
    parser.add_argument("--test-frames", type=int, default=SCENE.test_frames)
    parser.add_argument("--seed", type=int, default=SCENE.seed)
    # The scene options not offered, as config_from_args reads them.
    parser.set_defaults(
        supersample=SCENE.supersample,
        frame_spacing=SCENE.frame_spacing_m,
        occluder=SCENE.occluder,
        occluder_frames=SCENE.occluder_frames,
        illumination_change=SCENE.illumination_change,
    )


# The options a panel fixes: giving one beside --panel is an error, not a silent override.
PANEL_FIXES = (
    "worlds",
    "cameras",
    "width",
    "height",
    "train_sequences",
    "train_frames",
    "test_sequences",
    "test_frames",
    "seed",
)
_UNSET = object()


def add_panel_option(parser: argparse.ArgumentParser) -> None:
    """``--panel NAME``: a panel's scenes in place of the world, camera and scene options."""
    parser.add_argument(
        "--panel",
        choices=sorted(PANELS),
        help="the scenes of a panel (tuning: defaults are chosen on it; test: they are "
        "reported on it) in place of --worlds, --cameras and the scene options",
    )


def panel_scenes(
    parser: argparse.ArgumentParser, argv: list[str] | None, args: argparse.Namespace
) -> list[tuple[str, str, SyntheticConfig]] | None:
    """(world, camera, options) of every scene of ``args.panel``, None without
    ``--panel``; a LocbenchError when ``argv`` also gives an option the panel fixes.

    ``argv`` is parsed again with every fixed option's default unset (``parser``'s
    defaults stay so: call it once, after parsing), so that an option given with its
    default value is refused too.
    """
    if args.panel is None:
        return None
    parser.set_defaults(**{dest: _UNSET for dest in PANEL_FIXES})
    probe = parser.parse_args(argv)
    given = [dest for dest in PANEL_FIXES if getattr(probe, dest, _UNSET) is not _UNSET]
    if given:
        flags = ", ".join("--" + dest.replace("_", "-") for dest in given)
        raise LocbenchError(
            f"option --panel: cannot be combined with {flags} (the panel's scenes fix them)"
        )
    return [(s.world, s.camera, s.config()) for s in panel(args.panel)]


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; returns the exit status."""
    parser = argparse.ArgumentParser(prog="locbench bench structure", description=__doc__)
    parser.add_argument("--worlds", nargs="+", default=list(DEFAULT_WORLDS), choices=WORLDS)
    parser.add_argument("--cameras", nargs="+", default=list(DEFAULT_CAMERAS), choices=CAMERAS)
    add_scene_options(parser)
    add_panel_option(parser)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="sfm-sift option, e.g. --set mapping=incremental",
    )
    from baselines.structure import SfmSiftLocalizer

    parser.add_argument(
        "--preset", choices=sorted(SfmSiftLocalizer.presets), help="an sfm-sift preset"
    )
    parser.add_argument("--json", type=Path, help="also write the rows to this file")
    args = parser.parse_args(argv)
    scenes = panel_scenes(parser, argv, args)
    if scenes is None:
        config = config_from_args(args)
        scenes = [(w, c, config) for w in args.worlds for c in args.cameras]
    conf = parse_assignments(args.set)
    rows = []
    for world, camera, config in scenes:
        start = time.perf_counter()
        folder = scene_dir(args.data, world, camera, config)
        render_s = time.perf_counter() - start
        print(f"# {world} / {camera}: scene ready in {render_s:.0f} s", file=sys.stderr, flush=True)
        # the run seed: --seed's without a panel, as before (a panel fixes its scenes' seeds)
        row = run_scene(folder, conf, SCENE.seed if args.panel else args.seed, args.preset)
        rows.append({**row, "panel": args.panel, "width": config.width,
                     "height": config.height, "scene_ready_s": render_s})  # fmt: skip
        print(markdown(rows[-1:]), file=sys.stderr, flush=True)
        if args.json:  # after every scene: an interrupted run keeps the scenes it ran
            args.json.parent.mkdir(parents=True, exist_ok=True)
            store.write_json(args.json, rows)  # atomic; a median of inf as "inf"
    print(markdown(rows))
    return 0 if all("failed" not in r for r in rows) else 1


if __name__ == "__main__":
    try:
        sys.exit(main())
    except LocbenchError as exc:  # a mistake in the options: one line, exit code 2 as
        print(f"locbench: error: {exc}", file=sys.stderr)  # in `locbench bench`
        sys.exit(2)
