"""A run folder's aggregate files from its job folders alone.

``aggregate(run_dir)`` reads every finished job folder (``jobs/*/job.json``),
checks its predictions against the record, re-scores it
(:func:`locbench.evaluation.score`, with the run's recall thresholds), and writes
each job's ``metrics.json``, the run's ``metrics.csv`` and ``run.json``. It holds
the run folder's lock while doing so, and builds from what is on disk rather than
from one invocation's list, so runs that write into one folder, one after the
other or at the same time, add to each other.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from locbench import __version__, evaluation, store
from locbench.errors import LocbenchError
from locbench.statistics import DEFAULT_BLOCK

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Invocation:
    """What one command adds to a run folder's manifest.

    Attributes:
        command: the command line.
        started: its start, seconds since the epoch.
        dataset: the dataset's registry name.
        root: the dataset root.
        scenes: the scenes it planned, in order.
        localizers: name -> ``{"spec", "preset", "conf"}`` (or a results file's facts).
        seeds: the seeds it planned.
        jobs: the job ids it planned, in matrix order.
        device: the resolved device.
        machine: :func:`locbench.runner.machine_info`.
        versions: :func:`locbench.runner.package_versions`.
        preset: the ``--preset`` given.
        reference: ``--reference``.

    ``device``, ``machine``, ``versions``, ``preset`` and ``reference`` left None keep
    what the folder's manifest says (``locbench evaluate`` fits nothing).
    """

    command: str
    started: float
    dataset: str
    root: str
    scenes: tuple[str, ...]
    localizers: Mapping[str, Mapping[str, Any]]
    seeds: tuple[int, ...]
    jobs: tuple[str, ...]
    device: str | None = None
    machine: Mapping[str, Any] | None = None
    versions: Mapping[str, str] | None = None
    preset: str | None = None
    reference: str | None = None


@dataclass
class Aggregate:
    """What :func:`aggregate` found and wrote.

    Attributes:
        records: usable job records in manifest order, each with its fresh ``metrics``.
        unusable: ``(job_id, reason)`` of job folders whose files do not match.
        manifest: the ``run.json`` written.
    """

    records: list[dict]
    unusable: list[tuple[str, str]]
    manifest: dict


def read_manifest(run_dir: Path) -> dict:
    """``run.json`` of a run folder, ``{}`` when there is none."""
    path = Path(run_dir) / store.RUN_FILE
    if not path.is_file():
        return {}
    try:
        manifest = store.read_json(path)
    except ValueError as exc:  # json.JSONDecodeError is a ValueError
        raise LocbenchError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise LocbenchError(f"{path}: not a run manifest (a JSON object)")
    return manifest


def check_dataset(run_dir: Path, dataset: str, option: str = "--out") -> None:
    """A run folder holds one dataset: adding another's jobs is an error naming ``option``."""
    held = read_manifest(run_dir).get("dataset")
    if held and held != dataset:
        raise LocbenchError(
            f"option {option} {run_dir}: the folder holds a {held} run, not {dataset}; "
            "choose another folder"
        )


def _ordered_unique(*iterables) -> list:
    return list(dict.fromkeys(item for iterable in iterables for item in iterable))


def score_job(
    run_dir: Path, job_id: str, record: dict, thresholds: Sequence[tuple[float, float]]
) -> dict:
    """A done job's summary, re-computed from its predictions file (checked first).

    Raises:
        store.UnusableJob: the predictions file does not match the record.
    """
    frame = store.load_predictions(store.job_dir(run_dir, job_id), record)
    return evaluation.score(frame, thresholds, bootstrap_seed=int(record.get("seed", 0)))


def job_seconds(records: Sequence[Mapping[str, Any]]) -> float:
    """Fit plus localize seconds of job records; a reused record keeps the times it was
    recorded with, so a rerun that reuses every job still reports what the jobs cost (a
    fit loaded from the model cache counts 0)."""
    return float(
        sum(float(r.get("fit_s") or 0.0) + float(r.get("localize_s") or 0.0) for r in records)
    )


def aggregate(
    run_dir: Path,
    invocation: Invocation | None = None,
    *,
    thresholds: Sequence[tuple[float, float]] | None = None,
    block: int | None = None,
) -> Aggregate:
    """Re-score every finished job of a run folder and write its aggregate files.

    Args:
        run_dir: the run folder.
        invocation: the command that just ran jobs into it (None: re-scoring only).
        thresholds: extra recall thresholds (metres, degrees); None keeps the run's.
        block: the moving-block length (frames) of the report's ≈ rule, recorded as
            ``bootstrap_block``; None keeps the run's.
    Returns:
        The records, the unusable job folders and the manifest written.
    """
    run_dir = Path(run_dir)
    with store.run_lock(run_dir):
        previous = read_manifest(run_dir)
        if thresholds is None:
            thresholds = [tuple(t) for t in previous.get("thresholds") or []]
        on_disk = store.job_ids_on_disk(run_dir)
        planned = invocation.jobs if invocation else ()
        order = [
            j
            for j in _ordered_unique(previous.get("jobs") or [], planned, on_disk)
            if j in set(on_disk)
        ]
        records, unusable = [], []
        for job_id in order:
            directory = store.job_dir(run_dir, job_id)
            record = store.read_job(directory)
            if record is None:
                unusable.append((job_id, f"{directory / store.JOB_FILE} does not parse"))
                continue
            if record.get("status") == "done":
                try:
                    summary = score_job(run_dir, job_id, record, thresholds)
                except store.UnusableJob as exc:
                    unusable.append((job_id, str(exc)))
                    continue
                record = {**record, "metrics": summary}
                store.write_json(directory / store.METRICS_FILE, summary)
            records.append({**record, "job_id": job_id})
        for job_id, reason in unusable:
            log.warning("job %s is unusable and left out: %s", job_id, reason)
        manifest = _manifest(previous, invocation, records, unusable, thresholds)
        # Recorded always, so a later re-render marks with the same blocks.
        manifest["bootstrap_block"] = int(
            block if block is not None else previous.get("bootstrap_block") or DEFAULT_BLOCK
        )
        if invocation is not None:  # every job it planned has a record now
            manifest["finished"] = set(invocation.jobs) <= {r["job_id"] for r in records}
        store.write_csv(run_dir / store.RUN_METRICS_FILE, store.metrics_table(records))
        store.write_json(run_dir / store.RUN_FILE, manifest)
    return Aggregate(records, unusable, manifest)


def _manifest(
    previous: Mapping[str, Any],
    invocation: Invocation | None,
    records: Sequence[Mapping[str, Any]],
    unusable: Sequence[tuple[str, str]],
    thresholds: Sequence[tuple[float, float]],
) -> dict:
    manifest = dict(previous)
    if invocation is not None:
        created = datetime.fromtimestamp(invocation.started, timezone.utc)
        history = [*previous.get("history", []), {"command": invocation.command}]
        localizers = {**(previous.get("localizers") or {}), **invocation.localizers}
        manifest.update(
            {
                "command": invocation.command,
                "history": [entry for entry in history if entry.get("command")],
                "created": previous.get("created") or created.isoformat(timespec="seconds"),
                "updated": created.isoformat(timespec="seconds"),
                "dataset": invocation.dataset,
                "root": invocation.root,
                "scenes": _ordered_unique(previous.get("scenes") or [], invocation.scenes),
                "localizers": localizers,
                "seeds": _ordered_unique(previous.get("seeds") or [], invocation.seeds),
                "wall_s": time.time() - invocation.started,  # this command's
            }
        )
        for key in ("preset", "device", "machine", "versions", "reference"):
            value = getattr(invocation, key)
            if value is not None:
                manifest[key] = dict(value) if isinstance(value, Mapping) else value
            else:
                manifest.setdefault(key, None)
    # Statements a reader must see (e.g. which backbone weights were used) are the
    # string-valued runtime facts; numeric ones stay in each job.json.
    notes = sorted(
        {
            f"{r['localizer']}: {key}: {value}"
            for r in records
            for key, value in (r.get("runtime_info") or {}).items()
            if isinstance(value, str)
        }
    )

    def per_scene(key: str) -> dict[str, Any]:  # a scene fact its jobs' records carry
        return {str(r["scene"]): r[key] for r in records if r.get(key)}

    manifest.update(
        {
            "locbench_version": __version__,
            "scenes": _ordered_unique(
                manifest.get("scenes") or [], (str(r["scene"]) for r in records)
            ),
            "seeds": _ordered_unique(
                manifest.get("seeds") or [], (int(r["seed"]) for r in records)
            ),
            "jobs": [r["job_id"] for r in records],
            "thresholds": [list(t) for t in thresholds],
            # what the jobs cost when they ran (reused ones keep their recorded times)
            "job_s": job_seconds(records),
            "notes": notes,
            "ground_truth": per_scene("ground_truth"),
            "ground_truth_files": per_scene("ground_truth_file"),
            "dropped_frames": per_scene("dropped_frames"),
            "unusable_jobs": [{"job_id": j, "reason": reason} for j, reason in unusable],
        }
    )
    return manifest
