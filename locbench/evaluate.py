"""``locbench evaluate``: score poses computed elsewhere, beside the built-in localizers.

Each results file (hloc's ``name qw qx qy qz tx ty tz`` per query, a kapture
``trajectories.txt`` or a COLMAP model: :data:`locbench.results.RESULT_FORMATS`, told
apart by content or named by ``--format``) becomes one job per scene, written in the
same layout as a built-in localizer's job, so the method is a column of every table
and plot of the run. Every file is read and matched to the test queries before
anything is written: a bad line leaves the run folder as it was.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from locbench import evaluation, store, thumbnails
from locbench.aggregate import (
    Invocation,
    aggregate,
    check_dataset,
    check_scored_on,
    scene_scored_on,
)
from locbench.config import digest
from locbench.datasets import Scene
from locbench.datasets.kapture import job_export
from locbench.errors import ConfigError, LocbenchError
from locbench.jobs import (
    RESULTS_SPEC,
    PlannedJob,
    check_jobs,
    job_id,
    open_dataset,
    results_identity,
    scale_key,
    scene_facts,
    with_scale,
)
from locbench.records import JobRecord
from locbench.results import RESULT_FORMATS, check_source, detect_format, results_reader
from locbench.runner import RunResult, dataset_root, select_scenes

log = logging.getLogger(__name__)

_POSE_COLUMNS = ["qw", "qx", "qy", "qz", "tx", "ty", "tz", "cx", "cy", "cz"]


@dataclass(frozen=True)
class EvaluateConfig:
    """What ``locbench evaluate`` needs.

    Attributes:
        dataset: registry name.
        predictions: the results files (or folders: a COLMAP model, a kapture).
        names: one method name per file (its column in the tables).
        out: the run folder (an existing one gains the columns).
        root: folder holding the scene folders (None: the dataset's default).
        scenes: the scenes to score (None: those the files' lines belong to).
        ground_truth: ``dataset`` or one of the dataset's ``ground_truths``.
        gt_root: the folder holding that ground truth.
        thresholds: extra recall thresholds; empty keeps the run folder's.
        block: moving-block length (frames) of the report's ≈ rule; None keeps the run
            folder's.
        reference: a bundled table of published numbers, or None.
        overwrite: replace jobs of the same name that another localizer or results file
            wrote (else that is an error).
        command: the command line, for the manifest.
        format: the results format of every file (a key of ``RESULT_FORMATS``); None:
            each file's own, by content (:func:`locbench.results.detect_format`).
        metres_per_unit: ``--metres-per-unit``: the scale of every scene's poses (and the
            files'), overriding its ``locbench_scene.json``, or None.
    """

    dataset: str
    predictions: tuple[Path, ...]
    names: tuple[str, ...]
    out: Path
    root: Path | None = None
    scenes: tuple[str, ...] | None = None
    ground_truth: str = "dataset"
    gt_root: Path | None = None
    thresholds: tuple[tuple[float, float], ...] = ()
    block: int | str | None = None
    reference: str | None = None
    overwrite: bool = False
    command: str = ""
    format: str | None = None
    metres_per_unit: float | None = None


def _check_names(config: EvaluateConfig) -> None:
    if len(config.names) != len(config.predictions):
        raise ConfigError(
            f"option --name: {len(config.names)} name(s) for {len(config.predictions)} "
            "--predictions file(s)"
        )
    if len(set(config.names)) != len(config.names):
        raise ConfigError(f"option --name: a name is given twice ({', '.join(config.names)})")


@dataclass(frozen=True)
class _ResultsFile:
    """One ``--predictions`` file, read and matched to the test queries."""

    path: Path
    name: str
    matched: evaluation.MatchedResults
    sha256: str
    format: str


@dataclass(frozen=True)
class _Job:
    """One (scene, results file) job: the file's poses of the scene's test queries."""

    scene: Scene
    file: _ResultsFile
    poses: Mapping[str, Any]
    job_id: str


@dataclass(frozen=True)
class _Scored:
    """A job scored, before anything is written."""

    job: _Job
    key: str
    table: pd.DataFrame
    summary: dict


def evaluate(config: EvaluateConfig, tx: store.Transaction | None = None) -> RunResult:
    """Score results files against a dataset's test queries; see the module docstring.

    Args:
        config: what to score.
        tx: the transaction to write through (the CLI renders the report in the same
            one); None: one of its own, committed at the end.
    Raises:
        LocbenchError: a bad option, or a results file line that is malformed, names
            no test query, repeats one or overflows (file and line named); a job that
            would replace another localizer's column; nothing is written.
    """
    if tx is None:
        with store.Transaction(Path(config.out)) as own:
            return evaluate(config, own)
    started = time.time()
    _check_names(config)
    dataset = open_dataset(config.dataset, config.ground_truth, config.gt_root)
    root = dataset_root(dataset, config.root)
    run_dir = Path(config.out)
    tx.lock()  # the checks of the folder and the commit are one critical section
    check_dataset(run_dir, dataset.name)
    scenes = [
        with_scale(dataset, dataset.load_scene(root, name), config.metres_per_unit)
        for name in select_scenes(dataset, root, config.scenes)
    ]
    files = _read_files(config, scenes)
    if config.scenes is None:  # the scenes the files speak of, in the dataset's order
        touched = {scene for file in files for scene in file.matched.scenes}
        scenes = [scene for scene in scenes if scene.name in touched]
    resolved_root = str(Path(root).resolve())
    scored_on = {
        scene.name: scene_scored_on(scene, config.ground_truth, resolved_root) for scene in scenes
    }
    check_scored_on(run_dir, scored_on, config)
    jobs = _plan_jobs(config, run_dir, files, scenes)
    for scene in scenes:  # the page's frame browser; committed with the jobs or not at all
        thumbnails.ensure_scene_thumbnails(run_dir, dataset.name, scene, tx)
    for scored in _score_jobs(config, run_dir, jobs, tx):
        _write_job(run_dir, scored, tx)
    invocation = Invocation(
        command=config.command,
        started=started,
        dataset=dataset.name,
        root=str(root),
        scenes=tuple(scene.name for scene in scenes),
        localizers={file.name: _localizer_facts(file) for file in files},
        seeds=(0,),
        jobs=tuple(job.job_id for job in jobs),
        reference=config.reference,
        scored_on=scored_on,
    )
    result = aggregate(
        run_dir, invocation, thresholds=config.thresholds or None, block=config.block, tx=tx
    )
    planned = set(invocation.jobs)
    return RunResult(run_dir, [r for r in result.records if r["job_id"] in planned])


def _read_files(config: EvaluateConfig, scenes: Sequence[Scene]) -> list[_ResultsFile]:
    """Every results file read and matched to the test queries of ``scenes``.

    Raises:
        LocbenchError: a bad line (file and line named), or a file that lists no pose
            while no ``--scenes`` says what to score it on.
    """
    if config.format is not None and config.format not in RESULT_FORMATS:
        raise ConfigError(
            f"option --format: unknown results format {config.format!r} "
            f"(known: {', '.join(RESULT_FORMATS)})"
        )
    files = []
    for path, name in zip(config.predictions, config.names, strict=True):
        check_source(Path(path))
        fmt = config.format or detect_format(Path(path))
        # hloc's is streamed: each line is matched as it is read, so the first bad one
        # stops the reading, and memory holds at most one line per test query.
        poses = results_reader(fmt)(Path(path))
        matched = evaluation.match_results(poses, scenes, str(path))
        if matched.training:  # a mapping model's (image_registrator's) own images
            log.warning(
                "%s: %d training image(s) of %s skipped (not test queries)",
                path,
                sum(matched.training.values()),
                ", ".join(matched.training),
            )
        if not matched.poses and config.scenes is None:
            raise LocbenchError(f"{path}: results file lists no pose (give --scenes to score it)")
        # a kapture trajectories.txt is named by the records_camera.txt beside it: the
        # digest covers its folder's text files
        hashed = Path(path).parent if fmt == "kapture" and Path(path).is_file() else Path(path)
        files.append(_ResultsFile(Path(path), name, matched, source_sha256(hashed), fmt))
    return files


# The files of a results folder (a COLMAP model, a kapture) that its digest covers: the
# model and list files, not the images (kapture's records_data) nor features.
_DIGEST_SUFFIXES = (".txt", ".bin")
_DIGEST_SKIP = ("records_data", "reconstruction")


def source_sha256(path: Path) -> str:
    """The digest that identifies a results source: a file's sha256, or for a folder the
    sha256 of its ``.txt`` / ``.bin`` files (relative POSIX path and sha256 of each, in
    sorted order; images and features below ``records_data`` / ``reconstruction`` are
    left out: they are not poses, and can be gigabytes)."""
    path = Path(path)
    if not path.is_dir():
        return store.file_sha256(path)
    h = hashlib.sha256()
    for file in sorted(path.rglob("*")):
        relative = file.relative_to(path)
        if (
            file.is_file()
            and file.suffix in _DIGEST_SUFFIXES
            and not any(part in _DIGEST_SKIP for part in relative.parts)
        ):
            h.update(f"{relative.as_posix()} {store.file_sha256(file)}\n".encode())
    return h.hexdigest()


def _localizer_facts(file: _ResultsFile) -> dict[str, str]:
    """What run.json's ``localizers`` records of a results file's column."""
    return {
        "spec": RESULTS_SPEC,
        "source": str(file.path.resolve()),
        "sha256": file.sha256,
        "format": file.format,
    }


def _plan_jobs(
    config: EvaluateConfig, run_dir: Path, files: Sequence[_ResultsFile], scenes: Sequence[Scene]
) -> list[_Job]:
    """One job per (results file, scene), checked against the folder's jobs: none may
    replace a job of another localizer identity unless ``--overwrite``."""
    jobs = [
        _Job(
            scene,
            file,
            file.matched.poses.get(scene.name, {}),
            job_id(scene.dataset, scene.name, file.name, 0),
        )
        for file in files
        for scene in scenes
    ]
    check_jobs(
        run_dir,
        [
            PlannedJob(
                job.job_id,
                job.scene.dataset,
                job.scene.name,
                job.file.name,
                0,
                results_identity(job.file.sha256),
            )
            for job in jobs
        ],  # fmt: skip
        config.overwrite,
        "--name",
    )
    return jobs


def _score_jobs(
    config: EvaluateConfig, run_dir: Path, jobs: Sequence[_Job], tx: store.Transaction
) -> list[_Scored]:
    """Every job whose folder does not hold its result yet, scored before anything is
    written: a value that overflows once converted (a quaternion component of 1e308) is
    found here, in any file.

    Raises:
        LocbenchError: a pose that cannot be scored (the file and scene named).
    """
    prepared = []
    for job in jobs:
        scene, path = job.scene, job.file.path
        parts = (scene.dataset, scene.name, scene.fingerprint(), job.file.name, job.file.sha256)
        if job.file.format != "hloc":  # (hloc's keys are those written before formats)
            parts += (job.file.format,)
        parts += tuple(scale_key(scene))  # another scale is another score
        key = digest("results", *parts)
        previous = _previous(run_dir, job.job_id, tx)
        if previous and previous.get("key") == key and not config.overwrite:
            continue
        try:
            with np.errstate(over="raise", invalid="raise"):
                table = evaluation.results_table(scene, job.poses)
            _check_finite(table, path)
            summary = evaluation.score(table, config.thresholds, metric=scene.metric)
        except (ValueError, ArithmeticError) as exc:
            raise LocbenchError(
                f"{path}: a pose of scene {scene.name} cannot be scored ({exc}); "
                "nothing was written"
            ) from None
        prepared.append(_Scored(job, key, table, summary))
    return prepared


def _write_job(run_dir: Path, scored: _Scored, tx: store.Transaction) -> None:
    """A scored job's folder, staged in ``tx``, and its log line."""
    job, summary = scored.job, scored.summary
    scene, file = job.scene, job.file
    record = JobRecord.new(
        job_id=job.job_id,
        dataset=scene.dataset,
        scene=scene.name,
        localizer=file.name,
        seed=0,
        key=scored.key,
        spec=RESULTS_SPEC,
        identity=results_identity(file.sha256),
        preset=None,
        conf={},
        source={"path": str(file.path.resolve()), "sha256": file.sha256, "format": file.format},
        **scene_facts(scene),
        status="done",
        message="",
        finished=datetime.now(timezone.utc).isoformat(timespec="seconds"),
    )
    exports = job_export(scene, scored.table)  # the poses as a kapture too
    store.write_job(store.job_dir(run_dir, job.job_id), scored.table, summary, record, tx, exports)
    log.info(
        "%s %s: median %.3g %s, %.3g°, localized %.0f%% (%d of %d queries in %s)",
        scene.name,
        file.name,
        summary["median_translation_m"],
        scene.units,
        summary["median_rotation_deg"],
        100 * summary["localized_fraction"],
        summary["localized"],
        summary["queries"],
        file.path,
    )


def _previous(run_dir: Path, jid: str, tx: store.Transaction) -> dict | None:
    """The job's record in the folder, None when it has none or a damaged one (redone)."""
    try:
        return store.read_job(store.job_dir(run_dir, jid), tx)
    except LocbenchError:
        return None


def _check_finite(table, path: Path) -> None:
    """Every localized pose of a results table is finite after conversion (a centre
    ``-R^T t`` of huge values can overflow although each number is finite)."""
    done = table[table["localized"].astype(bool)]
    values = done[_POSE_COLUMNS].to_numpy(dtype=np.float64)
    errors = done[["translation_error_m", "rotation_error_deg"]].to_numpy(dtype=np.float64)
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(errors))):
        bad = done.index[~(np.isfinite(values).all(axis=1) & np.isfinite(errors).all(axis=1))]
        frame = done.loc[bad[0], "frame"]
        raise ValueError(f"query {frame}: the pose is not finite once converted")
