"""Read a run folder (and a study folder's variants) from the files :mod:`locbench.store` wrote.

The readers that the report (:mod:`locbench.report.render`) and the studies
(:mod:`locbench.studies`) share: ``run.json``, ``metrics.csv`` and
``jobs/<job>/{job.json,predictions.csv}`` of a run folder, through a
:class:`locbench.store.Transaction`'s staged files when given; ``study.json`` of a
study folder. Nothing here writes or formats.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from locbench import run_statistics, store
from locbench.errors import LocbenchError
from locbench.metrics import METRES
from locbench.records import DamagedRecord, StudyManifest

STUDY_FILE = "study.json"
_TEXT_COLUMNS = ("dataset", "scene", "localizer", "status", "message", "units")


@dataclass(frozen=True)
class RunFiles:
    """What a run folder holds, as read from disk.

    Attributes:
        run_dir: the folder.
        manifest: ``run.json``.
        metrics: ``metrics.csv`` (one row per job), numeric columns as floats.
        jobs: ``(job_id, job.json record)`` of every finished job, in matrix order.
        tx: the transaction it was read through (its staged files), or None.
    """

    run_dir: Path
    manifest: dict[str, Any]
    metrics: pd.DataFrame
    jobs: tuple[tuple[str, dict[str, Any]], ...]
    tx: store.Transaction | None = None


def _read_metrics(path: Path) -> pd.DataFrame:
    # Names as text even when they look like numbers (a scene called "01").
    dtypes = dict.fromkeys(_TEXT_COLUMNS, str)
    frame = pd.read_csv(path, keep_default_na=False, na_values=["", "nan", "NaN"], dtype=dtypes)
    return _normalize_metrics(frame)


def _normalize_metrics(frame: pd.DataFrame) -> pd.DataFrame:
    frame = frame.copy()
    for column in frame.columns:
        if column in _TEXT_COLUMNS:
            frame[column] = frame[column].fillna("").astype(str)
        elif column == "seed":
            frame[column] = pd.to_numeric(frame[column], errors="coerce").fillna(0).astype(int)
        else:
            frame[column] = pd.to_numeric(frame[column], errors="coerce").astype(float)
    if "status" not in frame.columns:
        frame["status"] = "done"
    # a metrics.csv written before scenes had units (or a job record without them) is metres
    if "units" not in frame.columns:
        frame["units"] = METRES
    frame["units"] = frame["units"].replace("", METRES)
    return frame


def load_run(run_dir: Path, tx: store.Transaction | None = None) -> RunFiles:
    """Read a run folder (through ``tx``'s staged files when given).

    Raises:
        LocbenchError: the folder has no ``run.json``.
        DamagedRecord: ``run.json`` does not parse or holds a bad field.
    """
    from locbench.aggregate import read_manifest

    run_dir = Path(run_dir)
    manifest_path = run_dir / store.RUN_FILE
    source = tx.source(manifest_path) if tx is not None else manifest_path
    if source is None or not source.is_file():
        raise LocbenchError(f"{run_dir}: not a locbench run folder (no {store.RUN_FILE})")
    manifest = read_manifest(run_dir, tx)
    job_ids = [str(j) for j in manifest.get("jobs") or []]
    if not job_ids:
        job_ids = store.job_ids_on_disk(run_dir, tx)
    jobs = []
    for job_id in job_ids:
        try:
            record = store.read_job(store.job_dir(run_dir, job_id), tx)
        except DamagedRecord:  # named among the run's unusable jobs by aggregate
            continue
        if record is not None:
            jobs.append((job_id, record))
    metrics_path = run_dir / store.RUN_METRICS_FILE
    metrics_source = tx.source(metrics_path) if tx is not None else metrics_path
    if metrics_source is not None and metrics_source.is_file():
        metrics = _read_metrics(metrics_source)
    else:  # a run interrupted before metrics.csv: the job records hold the same rows
        metrics = _normalize_metrics(store.metrics_table(record for _, record in jobs))
    return RunFiles(run_dir, manifest, metrics, tuple(jobs), tx)


def read_metrics(run_dir: Path) -> pd.DataFrame:
    """A run folder's ``metrics.csv`` as the report reads it (:func:`load_run`)."""
    return load_run(run_dir).metrics


def run_block(run: RunFiles) -> run_statistics.Block:
    """The moving-block length (frames, or ``auto``: chosen from the data) of the run's ≈
    rule: :func:`manifest_block` of its ``run.json``."""
    return manifest_block(run.manifest)


def manifest_block(manifest: Mapping[str, Any]) -> run_statistics.Block:
    """A ``run.json``'s ``bootstrap_block`` (``--block``), else
    :data:`locbench.run_statistics.DEFAULT_BLOCK` (a run folder written before it was
    recorded)."""
    block = manifest.get("bootstrap_block") or run_statistics.DEFAULT_BLOCK
    return block if block == run_statistics.AUTO else int(block)


class Predictions:
    """Predictions of finished jobs, read once each; a job whose predictions do not match
    its record (emptied, edited: the run's unusable jobs) has none."""

    def __init__(self, run: RunFiles):
        self._run = run
        self._records = dict(run.jobs)
        self._cache: dict[str, pd.DataFrame | None] = {}

    def get(self, job_id: str) -> pd.DataFrame | None:
        """The job's ``predictions.csv`` (``sequence`` and ``frame`` as text), or None."""
        if job_id not in self._cache:
            record = self._records.get(job_id, {})
            self._cache[job_id] = read_job_predictions(
                self._run.run_dir, job_id, record, self._run.tx
            )
        return self._cache[job_id]


def scene_jobs(
    run: RunFiles, job_set: run_statistics.JobSet, scene: str
) -> list[tuple[str, str, int]]:
    """(localizer, job_id, seed) of the scene's finished jobs, in column then seed order."""
    seed_rank = {seed: i for i, seed in enumerate(job_set.seeds)}
    found = []
    for job_id, record in run.jobs:
        if (
            str(record.get("dataset")) == job_set.dataset
            and str(record.get("scene")) == scene
            and record.get("status", "done") == "done"
            and record.get("localizer") in job_set.localizers
        ):
            found.append((str(record["localizer"]), job_id, int(record.get("seed", 0))))
    column = {name: i for i, name in enumerate(job_set.localizers)}
    found.sort(key=lambda j: (column[j[0]], seed_rank.get(j[2], len(seed_rank)), j[2]))
    return found


def run_query_errors(
    run: RunFiles, job_set: run_statistics.JobSet, predictions: Predictions | None = None
) -> dict[tuple[str, str], run_statistics.QueryErrors]:
    """(scene, localizer) -> the per-query errors of its finished jobs' predictions, one
    row per seed (:func:`locbench.run_statistics.query_errors`)."""
    predictions = predictions or Predictions(run)
    out = {}
    for scene in job_set.scenes:
        frames: dict[str, dict[int, pd.DataFrame]] = {}
        for name, job_id, seed in scene_jobs(run, job_set, scene):
            frame = predictions.get(job_id)
            if frame is not None and len(frame):
                frames.setdefault(name, {})[seed] = frame
        for name, by_seed in frames.items():
            out[(scene, name)] = run_statistics.query_errors(by_seed)
    return out


def read_job_predictions(
    run_dir: Path,
    job_id: str,
    record: Mapping[str, Any] | None = None,
    tx: store.Transaction | None = None,
) -> pd.DataFrame | None:
    """A job's ``predictions.csv`` (one row per test frame; ``sequence`` and ``frame`` as
    text), or None if the job has not finished or its predictions do not match its
    record (an unusable job: the run's report lists it with the store's reason).

    ``record`` is the job's job.json when the caller has read it already (read from the
    folder, through ``tx`` when given, otherwise).

    Raises:
        locbench.records.DamagedRecord: the job.json does not parse or holds a bad field
            (one line naming the file): a damaged record is never read as "no predictions".
    """
    directory = store.job_dir(run_dir, job_id)
    if record is None:
        record = store.read_job(directory, tx)
        if record is None:
            return None
    try:
        frame = store.load_predictions(directory, dict(record), tx)
    except store.UnusableJob:
        return None
    frame["sequence"] = frame["sequence"].astype(str)
    frame["frame"] = frame["frame"].astype(str)
    return frame


def prediction_centres(frame: pd.DataFrame, prefix: str = "") -> np.ndarray:
    """Camera centres (N, 3), metres, of a predictions table: the estimates, or the ground
    truth with ``prefix="gt_"``; NaN rows are queries that were not localized."""
    return frame[[f"{prefix}cx", f"{prefix}cy", f"{prefix}cz"]].to_numpy(dtype=np.float64)


def read_study_variants(study_dir: Path) -> tuple[StudyManifest, list[Path]]:
    """A study folder's ``study.json`` and its variants' run folders, every one checked
    before anything is written: each a folder below the study (after resolving links)
    that holds a ``run.json``.

    Raises:
        DamagedRecord: study.json does not parse, or a variant is not a relative path
            below the study (exit code 1).
        LocbenchError: a variant resolves outside the study, is not a run folder, or is
            the folder of another variant.
    """
    study_dir = Path(study_dir)
    path = study_dir / STUDY_FILE
    manifest = StudyManifest.read(path)
    folders = []
    seen: dict[Path, str] = {}  # resolved folder -> its first variant
    for label, relative in manifest.variants.items():
        folder = study_dir / relative
        target = store.check_inside(study_dir, folder)
        if target == study_dir.resolve():
            raise LocbenchError(f"{path}: variant {label!r} is the study folder itself")
        first = seen.setdefault(target, label)
        if first != label:
            shown = target.relative_to(study_dir.resolve()).as_posix()
            raise LocbenchError(
                f"{path}: variants {first!r} and {label!r} are one folder ({shown}); "
                "each variant has a run folder of its own"
            )
        if not (folder / store.RUN_FILE).is_file():
            raise LocbenchError(
                f"{path}: variant {label!r}: {folder} is not a run folder (no {store.RUN_FILE})"
            )
        folders.append(folder)
    return manifest, folders
