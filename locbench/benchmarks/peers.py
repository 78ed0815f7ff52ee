"""Benchmark of ``sfm-sift`` beside hloc's SIFT pipeline on the same synthetic scenes.

``locbench bench peers`` (or ``python -m locbench.benchmarks.peers``) renders the scenes
as ``locbench bench structure`` does and runs ``sfm-sift`` and hloc's SIFT pipeline on
each, every pipeline in a child process of its own; both pipelines' poses are scored by
hloc's ``evaluate`` and by ``locbench evaluate``, and one Markdown table per scene
compares them, a summary line per scene after them (``--json`` also writes the rows,
``--tables-from`` prints the tables of rows written before); ``--panel tuning|test``
runs a panel's scenes (:mod:`locbench.benchmarks.panels`). The pipelines, how to
install hloc and the figures: docs/benchmarks.md, "sfm-sift beside hloc's SIFT
pipeline".
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import logging
import os
import pickle
import re
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from locbench import store
from locbench.benchmarks.structure import (
    CAMERAS,
    RECALLS,
    WORLDS,
    add_panel_option,
    add_scene_options,
    panel_scenes,
    recall_key,
    scene_dir,
)
from locbench.benchmarks.structure import read_rows as structure_rows
from locbench.datasets.synthetic.cli import config_from_args
from locbench.errors import LocbenchError
from locbench.machine import peak_memory_mb, run_child

# The default scene, its two fisheye variants and the indoor perspective scene.
DEFAULT_SCENES = (
    ("urban-canyon", "perspective-90"),
    ("urban-canyon", "fisheye-130"),
    ("urban-canyon", "fisheye-180"),
    ("indoor", "perspective-90"),
)
PIPELINES = ("sfm-sift", "hloc")
HLOC_COMMIT = "c13273b"  # the commit these figures were measured with (issue 28)
INSTALL_HINT = (
    "pip install 'locbench[peers]' && pip install --no-deps "
    f"'hloc @ git+https://github.com/cvg/Hierarchical-Localization@{HLOC_COMMIT}'"
)
MAPPING_PAIRS = 20  # pairs_from_poses: the nearest training images per training image
RETRIEVED = 20  # query pairs: the top retrieved training images per query
THUMBNAIL_WIDTH = 32  # pixels; the height keeps the aspect ratio
# hloc's evaluate prints median errors with 3 decimals (metres, degrees) and recalls
# with 2 (percent): the cross-check compares to that precision.
HLOC_PRINT_TOLERANCE = {"median_translation_m": 5e-4, "median_rotation_deg": 5e-4, "recall": 5e-5}


def hloc_missing() -> str | None:
    """None when hloc's SIFT path imports; else one line saying what is missing and how
    to install it."""
    if importlib.util.find_spec("hloc") is None:
        return f"hloc is not importable: install it with {INSTALL_HINT}"
    try:
        from hloc import extract_features, localize_sfm, match_features, triangulation  # noqa: F401
        from hloc.extractors import dog  # noqa: F401  (the sift conf's model: kornia)
    except ImportError as exc:
        return f"hloc does not import ({exc}): install its SIFT dependencies, {INSTALL_HINT}"
    return None


# -- the pure parts -------------------------------------------------------------------


def thumbnail_descriptor(gray: np.ndarray, width: int = THUMBNAIL_WIDTH) -> np.ndarray:
    """An image-only global descriptor: the (H, W) uint8 image shrunk to ``width`` pixels
    wide (area averaging, aspect kept), zero mean, unit L2 norm; (h * width,) float32.

    Its dot product with another's is their thumbnails' correlation, hloc's
    ``pairs_from_retrieval`` score (which drops pairs scoring below 0).
    """
    import cv2

    height = max(1, round(width * gray.shape[0] / gray.shape[1]))
    small = cv2.resize(gray, (width, height), interpolation=cv2.INTER_AREA).astype(np.float64)
    small -= small.mean()
    norm = np.linalg.norm(small)
    return (small.ravel() / norm if norm > 0 else small.ravel()).astype(np.float32)


def write_global_descriptors(path: Path, descriptors: dict[str, np.ndarray]) -> None:
    """Write name -> (D,) descriptor in hloc's layout: one group per image name holding
    a ``global_descriptor`` dataset (what ``pairs_from_retrieval`` reads)."""
    import h5py

    with h5py.File(str(path), "w") as fd:
        for name, descriptor in descriptors.items():
            fd.create_group(name).create_dataset("global_descriptor", data=descriptor)


def reference_model(frames: Sequence[Any]) -> Any:
    """A ``pycolmap.Reconstruction`` of ``frames`` (locbench Frames: name, camera,
    ground-truth cam_from_world) with their known poses and no points: hloc's
    triangulation input, as Cambridge's ``empty_all`` model is.

    Frames with equal intrinsics share one camera (ids from 1, in order of first use);
    image ids follow the frames' order from 1.
    """
    import pycolmap

    model = pycolmap.Reconstruction()
    cameras: dict[str, int] = {}
    for image_id, frame in enumerate(frames, start=1):
        line = frame.camera.to_colmap_line(0)
        if line not in cameras:
            camera = frame.camera.to_pycolmap()
            camera.camera_id = len(cameras) + 1
            model.add_camera_with_trivial_rig(camera)
            cameras[line] = camera.camera_id
        pose = frame.cam_from_world
        image = pycolmap.Image(name=frame.name, camera_id=cameras[line], image_id=image_id)
        rigid = pycolmap.Rigid3d(pycolmap.Rotation3d(pose.R), pose.t)
        model.add_image_with_trivial_frame(image, rigid)
    return model


def calibrated_two_view_geometry(pycolmap_module: Any, **kwargs: Any) -> Any:
    """``pycolmap.TwoViewGeometry(**kwargs)``, its configuration CALIBRATED when it has
    inlier matches.

    hloc's triangulation verifies matches against the known relative pose of two
    calibrated cameras but leaves the configuration UNDEFINED, which COLMAP 4's
    triangulator skips (the map comes out empty); CALIBRATED is what those matches are.
    """
    geometry = pycolmap_module.TwoViewGeometry(**kwargs)
    if len(kwargs.get("inlier_matches", ())) > 0:
        geometry.config = pycolmap_module.TwoViewGeometryConfiguration.CALIBRATED
    return geometry


class _PycolmapWithCalibratedGeometry:
    """pycolmap as hloc's triangulation module sees it during :func:`two_view_fix`: the
    same module but for ``TwoViewGeometry`` (:func:`calibrated_two_view_geometry`)."""

    def __init__(self, module: Any) -> None:
        self._module = module

    def __getattr__(self, name: str) -> Any:
        return getattr(self._module, name)

    def TwoViewGeometry(self, **kwargs: Any) -> Any:  # noqa: N802 (pycolmap's name)
        return calibrated_two_view_geometry(self._module, **kwargs)


@contextlib.contextmanager
def two_view_fix() -> Iterator[None]:
    """While open, hloc's ``triangulation`` writes CALIBRATED two-view geometries
    (:func:`calibrated_two_view_geometry`); hloc's files are left as they are."""
    from hloc import triangulation

    original = triangulation.pycolmap
    triangulation.pycolmap = _PycolmapWithCalibratedGeometry(original)
    try:
        yield
    finally:
        triangulation.pycolmap = original


def pnp_outcomes(logs: dict[str, Any]) -> dict[str, int | None]:
    """Query name -> PnP inliers from ``localize_sfm``'s logs (its ``results_logs.pkl``),
    None where PnP failed: there hloc wrote the first retrieved image's pose."""
    outcomes: dict[str, int | None] = {}
    for name, log in logs["loc"].items():
        ret = log.get("PnP_ret")
        outcomes[name] = None if ret is None else int(ret["num_inliers"])
    return outcomes


_HLOC_MEDIAN = re.compile(r"Median errors: ([0-9.eE+-]+|inf)m, ([0-9.eE+-]+|inf)deg")
_HLOC_RECALL = re.compile(r"(\d+)cm, (\d+)deg : ([0-9.]+)%")


def parse_hloc_evaluation(text: str) -> dict[str, float]:
    """hloc's ``evaluate`` message -> median errors (m, deg) and every recall it prints,
    ``recall_<cm>cm_<deg>deg`` as a fraction."""
    median = _HLOC_MEDIAN.search(text)
    if median is None:
        raise ValueError(f"no median errors in hloc's evaluation: {text!r}")
    out = {
        "median_translation_m": float(median.group(1)),
        "median_rotation_deg": float(median.group(2)),
    }
    for cm, deg, percent in _HLOC_RECALL.findall(text):
        out[f"recall_{cm}cm_{deg}deg"] = float(percent) / 100
    return out


def disagreements(hloc: dict[str, float], ours: dict[str, float]) -> list[str]:
    """Where ``locbench evaluate``'s figures differ from hloc's beyond hloc's printed
    precision (medians, the table's recalls); empty when they agree."""
    out = []
    for key in ("median_translation_m", "median_rotation_deg"):
        if not abs(hloc[key] - ours[key]) <= HLOC_PRINT_TOLERANCE[key] or (
            np.isinf(hloc[key]) != np.isinf(ours[key])
        ):
            out.append(f"{key}: hloc {hloc[key]:.4g}, locbench {ours[key]:.4g}")
    for metres, degrees in RECALLS:
        key = recall_key(metres, degrees)
        if abs(hloc[key] - ours[key]) > HLOC_PRINT_TOLERANCE["recall"]:
            out.append(f"{key}: hloc {hloc[key]:.4f}, locbench {ours[key]:.4f}")
    return out


# -- the two evaluations --------------------------------------------------------------


def hloc_evaluation(frames: Sequence[Any], results: Path, work: Path) -> dict[str, float]:
    """hloc's own ``evaluate`` of ``results`` against the test ``frames``' ground truth
    (written as a COLMAP text model and a query list), parsed from its log message."""
    from hloc.pipelines.Cambridge import utils as cambridge

    model = work / "ground_truth"
    model.mkdir(parents=True, exist_ok=True)
    reference_model(frames).write_text(str(model))
    names = work / "list_query.txt"
    names.write_text("\n".join(f.name for f in frames) + "\n", encoding="utf-8")
    messages: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: messages.append(record.getMessage())  # type: ignore[method-assign]
    cambridge.logger.addHandler(handler)
    try:
        cambridge.evaluate(model, results, names, ext=".txt")
    finally:
        cambridge.logger.removeHandler(handler)
    return parse_hloc_evaluation("\n".join(messages))


def locbench_evaluation(folder: Path, results: Path, work: Path) -> dict[str, float]:
    """``locbench evaluate`` of ``results`` on the scene ``folder`` (a child process, as a
    user runs it), its medians and the table's recalls read from the run's job."""
    run = work / "locbench-run"
    thresholds = [a for m, d in RECALLS for a in ("--threshold", f"{m},{d}")]
    command = [
        sys.executable, "-m", "locbench", "--quiet", "evaluate", "--dataset", "cambridge",
        "--root", str(folder.parent), "--scenes", folder.name, "--predictions", str(results),
        "--name", "peer", "--out", str(run), *thresholds,
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise LocbenchError(f"locbench evaluate failed: {done.stderr.strip()}")
    return read_run_errors(run)


def read_query_errors(run: Path) -> dict[str, list[float]]:
    """Test frame name -> [translation error (m), rotation error (°)] of the one job in
    run folder ``run``, as its ``predictions.csv`` gives them (inf for a frame not
    localized)."""
    from locbench.runfolder import read_job_predictions

    jobs = store.job_ids_on_disk(run)
    if len(jobs) != 1:
        raise LocbenchError(f"{run}: expected one job, found {len(jobs)}")
    (job,) = jobs
    frame = read_job_predictions(run, job)
    if frame is None:
        raise LocbenchError(f"{run}: job {job} has no usable predictions")
    errors = frame[["translation_error_m", "rotation_error_deg"]].to_numpy(float)
    errors[~frame["localized"].to_numpy(bool)] = np.inf
    return {name: [float(t), float(r)] for name, (t, r) in zip(frame["frame"], errors, strict=True)}


def paired_wins(a: dict[str, list[float]], b: dict[str, list[float]]) -> dict[str, int]:
    """Over the queries both pipelines were given: on how many ``a``'s translation error
    is lower than ``b``'s (``a``), higher (``b``) or equal (``tie``: both failed, or the
    same error). Errors as :func:`read_query_errors` gives them."""
    shared = sorted(a.keys() & b.keys())
    ta = np.array([a[n][0] for n in shared], float)
    tb = np.array([b[n][0] for n in shared], float)
    return {"a": int((ta < tb).sum()), "b": int((ta > tb).sum()), "tie": int((ta == tb).sum())}


def read_run_errors(run: Path) -> dict[str, float]:
    """Median errors and the table's recalls of the one job in run folder ``run``, as
    its ``metrics.csv`` gives them (locbench's own statistics, not computed again)."""
    from locbench import metrics
    from locbench.runfolder import read_metrics

    frame = read_metrics(run)
    if len(frame) != 1:
        raise LocbenchError(f"{run}: expected one job in metrics.csv, found {len(frame)}")
    row = frame.iloc[0]
    out = {key: float(row[key]) for key in ("median_translation_m", "median_rotation_deg")}
    for metres, degrees in RECALLS:
        out[recall_key(metres, degrees)] = float(row[metrics.recall_key(metres, degrees)])
    return out


# -- the pipelines, each in its own process -------------------------------------------


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (hloc's data-loader
    workers are processes)."""
    return sum(
        u.ru_utime + u.ru_stime
        for u in map(resource.getrusage, (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
    )


def run_hloc(folder: Path, work: Path) -> dict[str, Any]:
    """hloc's SIFT pipeline on one scene folder (see the module's docstring); returns its
    row of figures and writes ``work/results.txt``."""
    import cv2
    from hloc import (
        extract_features,
        localize_sfm,
        match_features,
        pairs_from_poses,
        pairs_from_retrieval,
        triangulation,
    )

    from locbench.datasets.cambridge import CambridgeDataset

    scene = CambridgeDataset().load_scene(folder.parent, folder.name)
    train, test = scene.train_frames, scene.test_frames
    sift, nn_ratio = extract_features.confs["sift"], match_features.confs["NN-ratio"]
    features = work / "feats-sift.h5"
    results = work / "results.txt"

    wall, cpu = time.perf_counter(), _cpu_s()
    reference = work / "sfm_reference"
    reference.mkdir(parents=True, exist_ok=True)
    reference_model(train).write_binary(str(reference))
    db_pairs = work / "pairs-db-poses.txt"
    # hloc asks for exactly this many per image: a small scene has fewer
    pairs_from_poses.main(reference, db_pairs, min(MAPPING_PAIRS, len(train) - 1))
    extract_features.main(sift, folder, image_list=[f.name for f in train], feature_path=features)
    db_matches = match_features.main(nn_ratio, db_pairs, features, matches=work / "m-db.h5")
    with two_view_fix():
        model = triangulation.main(work / "sfm", reference, folder, db_pairs, features, db_matches)
    mapping_s, mapping_cpu_s = time.perf_counter() - wall, _cpu_s() - cpu

    wall, cpu = time.perf_counter(), _cpu_s()
    descriptors = {}
    for frame in [*train, *test]:
        gray = cv2.imread(str(frame.image_path), cv2.IMREAD_GRAYSCALE)
        descriptors[frame.name] = thumbnail_descriptor(gray)
    write_global_descriptors(work / "thumbnails.h5", descriptors)
    loc_pairs = work / "pairs-query-thumbnails.txt"
    pairs_from_retrieval.main(
        work / "thumbnails.h5",
        loc_pairs,
        min(RETRIEVED, len(train)),
        query_list=[f.name for f in test],
        db_list=[f.name for f in train],
    )
    retrieval_s = time.perf_counter() - wall

    wall = time.perf_counter()
    extract_features.main(sift, folder, image_list=[f.name for f in test], feature_path=features)
    loc_matches = match_features.main(nn_ratio, loc_pairs, features, matches=work / "m-loc.h5")
    queries = work / "queries_with_intrinsics.txt"
    queries.write_text(
        "".join(f"{f.name} {f.camera.to_colmap_line(0).split(' ', 1)[1]}\n" for f in test),
        encoding="utf-8",
    )
    localize_sfm.main(
        model, queries, loc_pairs, features, loc_matches, results, prepend_camera_name=True
    )
    query_s, query_cpu_s = time.perf_counter() - wall, _cpu_s() - cpu

    with open(f"{results}_logs.pkl", "rb") as f:
        outcomes = pnp_outcomes(pickle.load(f))
    inliers = [n for n in outcomes.values() if n is not None]
    return {
        "pipeline": "hloc",
        "scene": folder.name,
        "train": len(train),
        "test": len(test),
        "two_view_fix": True,
        "points3D": model.num_points3D(),
        "registered_images": model.num_reg_images(),
        "mapping_s": mapping_s,
        "mapping_threads": mapping_cpu_s / mapping_s,
        "per_query_ms": 1000 * query_s / len(test),
        "retrieval_ms": 1000 * retrieval_s / len(test),
        "query_threads": query_cpu_s / (query_s + retrieval_s),
        "localized_fraction": len(inliers) / len(test),
        "fallback_poses": len(test) - len(inliers),
        "median_inliers": float(np.median(inliers)) if inliers else 0.0,
    }


def run_sfm_sift(folder: Path, work: Path, conf: dict[str, Any], seed: int = 0) -> dict[str, Any]:
    """``sfm-sift`` on one scene folder (``structure.run_scene``); writes its localized
    queries' poses to ``work/results.txt``."""
    from locbench.benchmarks.structure import run_scene

    wall, cpu = time.perf_counter(), _cpu_s()
    row = run_scene(folder, conf, seed, results=work / "results.txt")
    row.update(
        pipeline="sfm-sift",
        threads=(_cpu_s() - cpu) / (time.perf_counter() - wall),
        per_query_ms=row.get("mean_total_ms"),  # a mean, as hloc's is
    )
    return row


def child_main(argv: list[str]) -> int:
    """One pipeline on one scene in this process: ``PIPELINE FOLDER WORK CONF_JSON
    [SEED]``; writes its row, scored by both evaluations, to ``WORK/row.json``."""
    pipeline, folder, work, conf = argv[0], Path(argv[1]), Path(argv[2]), json.loads(argv[3])
    seed = int(argv[4]) if len(argv) > 4 else 0
    # hloc's match_features writes from several threads, each opening the h5 file: with
    # HDF5's file locking one open can fail ("unable to lock file") and the pair is lost.
    # The files are this process's own, in its work folder.
    os.environ["HDF5_USE_FILE_LOCKING"] = "FALSE"
    logging.getLogger("hloc").setLevel(logging.WARNING)  # its INFO lines fill the log
    if pipeline == "hloc":
        print("# hloc: its triangulation's TwoViewGeometry made CALIBRATED (COLMAP 4 skips "
              "UNDEFINED ones: the map would be empty); hloc's files unchanged",
              file=sys.stderr, flush=True)  # fmt: skip
        row = run_hloc(folder, work)
    else:
        row = run_sfm_sift(folder, work, conf, seed)
    # Before the evaluations: locbench evaluate's own process would count as the peak.
    # This process's own peak: hloc's data-loader worker (it reads images) is not added.
    row["peak_memory_mb"] = peak_memory_mb()
    if "failed" not in row:
        from locbench.datasets.cambridge import CambridgeDataset

        test = CambridgeDataset().load_scene(folder.parent, folder.name).test_frames
        row["hloc_evaluate"] = hloc_evaluation(test, work / "results.txt", work)
        row["locbench_evaluate"] = locbench_evaluation(folder, work / "results.txt", work)
        row["query_errors"] = read_query_errors(work / "locbench-run")
        row["evaluations_disagree"] = disagreements(row["hloc_evaluate"], row["locbench_evaluate"])
    store.write_json(work / "row.json", row)  # inf (a query not localized) as "inf"
    return 0


def measure(pipeline: str, folder: Path, conf: dict[str, Any], seed: int = 0) -> dict[str, Any]:
    """Run ``pipeline`` on ``folder`` in a child process; its row (with the pipeline's peak
    memory, measured in the child) and the child's CPU and wall time (the two
    evaluations included)."""
    with tempfile.TemporaryDirectory(prefix=f"locbench-peers-{pipeline}-") as work:
        command = [
            sys.executable, "-m", "locbench.benchmarks.peers", "--child",
            pipeline, str(folder), work, json.dumps(conf), str(seed),
        ]  # fmt: skip
        run = run_child(command)
        row_file = Path(work) / "row.json"
        if run.status != 0 or not row_file.is_file():
            return {
                "pipeline": pipeline,
                "scene": folder.name,
                "failed": f"exit status {run.status}",
            }
        row = store.read_json(row_file)
    row.update(
        cpu_s=run.cpu_s,
        wall_s=run.wall_s,
        process_threads=run.cpu_s / run.wall_s,
    )
    return row


# -- the table ------------------------------------------------------------------------


def _percent(value: float) -> str:
    return f"{100 * value:.0f} %"


def _cells(row: dict[str, Any]) -> list[str]:
    """One pipeline's column of the scene table."""
    if "failed" in row:
        return [f"failed: {row['failed']}"] + [""] * 8
    # locbench's figures, unrounded; hloc's evaluate prints 1 mm and 0.001° (the last row)
    e = row["locbench_evaluate"]
    recalls = " / ".join(_percent(e[recall_key(m, d)]) for m, d in RECALLS)
    if row["pipeline"] == "hloc":
        localized = (
            f"{_percent(row['localized_fraction'])} (median {row['median_inliers']:.0f} "
            f"inliers; {row['fallback_poses']} PnP failures given hloc's fallback pose, "
            "the first retrieved image's, counted not localized)"
        )
        per_query = (
            f"{row['per_query_ms']:.0f} ms (mean: the query phase's wall time; "
            f"+ {row['retrieval_ms']:.1f} ms retrieval)"
        )
        threads = f"{row['mapping_threads']:.1f} mapping, {row['query_threads']:.1f} queries"
    else:
        localized = f"{_percent(row['localized_fraction'])} (12-inlier gate)"
        per_query = f"{row['per_query_ms']:.0f} ms (mean; median {row['median_total_ms']:.0f} ms)"
        threads = f"{row['threads']:.1f} ({row['cpus']} declared CPU)"
    agree = (
        "agrees"
        if not row["evaluations_disagree"]
        else "differs: " + "; ".join(row["evaluations_disagree"])
    )
    return [
        f"{100 * e['median_translation_m']:.2f} cm, {e['median_rotation_deg']:.3f}°",
        recalls,
        localized,
        str(row["points3D"]),
        f"{row['mapping_s']:.0f} s",
        per_query,
        f"{row['peak_memory_mb']:.0f} MB",
        threads,
        agree,
    ]


ROWS = (
    "median error",
    "recall (2 cm, 2°) / (1 cm, 1°)",
    "localized",
    "map points",
    "map building",
    "per query",
    "peak memory (its process)",
    "threads (CPU time / wall)",
    "hloc's `evaluate` on the same results.txt",
)


def markdown(scene: str, rows: Sequence[dict[str, Any]]) -> str:
    """One scene's table: a row per figure, a column per pipeline (``rows``' order)."""
    names = [f"`{r['pipeline']}` (default)" if r["pipeline"] == "sfm-sift" else "hloc, SIFT"
             for r in rows]  # fmt: skip
    columns = [_cells(r) for r in rows]
    lines = [f"**{scene}**", "", "| | " + " | ".join(names) + " |", "|:--|" + ":--|" * len(rows)]
    for i, label in enumerate(ROWS):
        lines.append(f"| {label} | " + " | ".join(c[i] for c in columns) + " |")
    errors = [r.get("query_errors") for r in rows]
    if len(rows) == 2 and all(errors):
        wins = paired_wins(errors[0], errors[1])
        n, ties = sum(wins.values()), f" ({wins['tie']} ties)" if wins["tie"] else ""
        lines.append(
            f"| lower translation error, query by query | {wins['a']} of {n}{ties} "
            f"| {wins['b']} of {n}{ties} |"
        )
    return "\n".join(lines)


def _ratio(a: float, b: float) -> str:
    return f"{a:.0f} / {b:.0f} ({a / b:.2f})"


def summary(rows: Sequence[dict[str, Any]]) -> str:
    """One line per scene where both pipelines ran: sfm-sift's figure / hloc's, and for the
    times their ratio (hloc's per-query time with its retrieval); empty without such a
    scene. The figures of the scene tables (:func:`markdown`), side by side."""
    by_scene: dict[str, dict[str, dict[str, Any]]] = {}
    for row in rows:
        by_scene.setdefault(row["scene"], {})[row["pipeline"]] = row
    lines = []
    for scene, pair in by_scene.items():
        ours, theirs = pair.get("sfm-sift"), pair.get("hloc")
        if ours is None or theirs is None or "failed" in ours or "failed" in theirs:
            continue
        a, b = ours["locbench_evaluate"], theirs["locbench_evaluate"]
        recall = recall_key(*RECALLS[0])
        wins = paired_wins(ours["query_errors"], theirs["query_errors"])
        size = f"{ours['width']}x{ours['height']}" if "width" in ours else ""
        lines.append(
            f"| {scene} | {size} "
            f"| {100 * a['median_translation_m']:.2f} / {100 * b['median_translation_m']:.2f} "
            f"| {a['median_rotation_deg']:.3f} / {b['median_rotation_deg']:.3f} "
            f"| {_percent(a[recall])} / {_percent(b[recall])} "
            f"| {wins['a']} / {wins['b']} of {sum(wins.values())} "
            f"| {_ratio(ours['per_query_ms'], theirs['per_query_ms'] + theirs['retrieval_ms'])} "
            f"| {_ratio(ours['mapping_s'], theirs['mapping_s'])} |"
        )
    if not lines:
        return ""
    header = (
        "| scene | size | median t (cm) | median R (°) | recall (2 cm, 2°) "
        "| closer on the same query | per query (ms) | mapping (s) |"
    )
    note = (
        "Each cell: sfm-sift (defaults) / hloc's SIFT pipeline; times: their ratio in "
        "parentheses, hloc's per-query time with its retrieval."
    )
    return "\n".join([header, "|---" * 8 + "|", *lines, "", note])


def tables_text(rows: Sequence[dict[str, Any]]) -> str:
    """The scene tables (:func:`markdown`, in the rows' scene order), then the summary."""
    by_scene: dict[str, list[dict[str, Any]]] = {}
    for row in rows:
        by_scene.setdefault(row["scene"], []).append(row)
    tables = [markdown(scene, scene_rows) for scene, scene_rows in by_scene.items()]
    return "\n\n".join([*tables, summary(rows)]).rstrip()


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows a run wrote with ``--json``; a LocbenchError naming the file when it
    cannot be read or holds other rows."""
    return structure_rows(path, "a bench peers run", frozenset({"scene", "pipeline"}))


def scenes_from_args(worlds: list[str] | None, cameras: list[str] | None) -> list[tuple[str, str]]:
    """The (world, camera) pairs to run: the default four when neither option is given,
    else every world with every camera (a missing option: the default scene's)."""
    if worlds is None and cameras is None:
        return list(DEFAULT_SCENES)
    return [(w, c) for w in worlds or ["urban-canyon"] for c in cameras or ["perspective-90"]]


def main(argv: list[str] | None = None) -> int:
    """Command line entry point; returns the exit status."""
    parser = argparse.ArgumentParser(prog="locbench bench peers", description=__doc__)
    parser.add_argument("--worlds", nargs="+", choices=WORLDS)
    parser.add_argument("--cameras", nargs="+", choices=CAMERAS)
    parser.add_argument("--pipelines", nargs="+", default=list(PIPELINES), choices=PIPELINES)
    add_scene_options(parser)
    add_panel_option(parser)
    parser.add_argument("--json", type=Path, help="also write the rows to this file")
    parser.add_argument(
        "--tables-from",
        type=Path,
        metavar="JSON",
        help="print the tables of the rows an earlier run wrote with --json; runs nothing",
    )
    args = parser.parse_args(argv)
    if args.tables_from is not None:
        given = argv if argv is not None else sys.argv[1:]
        if others := [a for a in given if a.startswith("--") and a != "--tables-from"]:
            raise LocbenchError(
                f"option --tables-from: runs nothing, so {', '.join(others)} would be ignored"
            )
        print(tables_text(read_rows(args.tables_from)))
        return 0
    scenes = panel_scenes(parser, argv, args)  # before hloc is looked for: a usage error
    if "hloc" in args.pipelines and (missing := hloc_missing()) is not None:
        raise LocbenchError(missing)
    if scenes is None:
        config = config_from_args(args)
        scenes = [(w, c, config) for w, c in scenes_from_args(args.worlds, args.cameras)]
    # the run seed: --seed's without a panel, as before (a panel fixes its scenes' seeds)
    seed = 0 if args.panel else args.seed
    rows: list[dict[str, Any]] = []
    for world, camera, config in scenes:
        start = time.perf_counter()
        folder = scene_dir(args.data, world, camera, config)
        print(f"# {world} / {camera}: scene ready in {time.perf_counter() - start:.0f} s",
              file=sys.stderr, flush=True)  # fmt: skip
        size = {"width": config.width, "height": config.height}
        scene_rows = [{**measure(p, folder, {}, seed), "panel": args.panel, **size}
                      for p in args.pipelines]  # fmt: skip
        rows += scene_rows
        print(markdown(folder.name, scene_rows), file=sys.stderr, flush=True)
        if args.json:  # after every scene: an interrupted run keeps the scenes it ran
            args.json.parent.mkdir(parents=True, exist_ok=True)
            store.write_json(args.json, rows)
    print(tables_text(rows))
    return 0 if all("failed" not in r for r in rows) else 1


if __name__ == "__main__":
    if sys.argv[1:2] == ["--child"]:
        sys.exit(child_main(sys.argv[2:]))
    try:
        sys.exit(main())
    except LocbenchError as exc:  # bad options, or hloc missing: one line, exit code 2 as
        print(f"locbench: error: {exc}", file=sys.stderr)  # in `locbench bench`
        sys.exit(2)
