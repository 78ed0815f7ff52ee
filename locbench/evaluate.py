"""``locbench evaluate``: score poses computed elsewhere, beside the built-in localizers.

Each results file (``name qw qx qy qz tx ty tz`` per query, :mod:`locbench.results`)
becomes one job per scene, written in the same layout as a built-in localizer's
job, so the method is a column of every table and plot of the run. Every file is
read and matched to the test queries before anything is written: a bad line
leaves the run folder as it was.
"""

from __future__ import annotations

import hashlib
import logging
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from locbench import __version__, evaluation, store
from locbench.aggregate import Invocation, aggregate, check_dataset
from locbench.config import digest
from locbench.errors import ConfigError, LocbenchError
from locbench.jobs import job_id, open_dataset, scene_facts
from locbench.results import iter_pose_file
from locbench.runner import RunResult, dataset_root, select_scenes

log = logging.getLogger(__name__)

RESULTS_SPEC = "results file"


@dataclass(frozen=True)
class EvaluateConfig:
    """What ``locbench evaluate`` needs.

    Attributes:
        dataset: registry name.
        predictions: the results files.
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
        command: the command line, for the manifest.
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
    block: int | None = None
    reference: str | None = None
    command: str = ""


def _check_names(config: EvaluateConfig) -> None:
    if len(config.names) != len(config.predictions):
        raise ConfigError(
            f"option --name: {len(config.names)} name(s) for {len(config.predictions)} "
            "--predictions file(s)"
        )
    if len(set(config.names)) != len(config.names):
        raise ConfigError(f"option --name: a name is given twice ({', '.join(config.names)})")


def evaluate(config: EvaluateConfig) -> RunResult:
    """Score results files against a dataset's test queries; see the module docstring.

    Raises:
        LocbenchError: a bad option, or a results file line that is malformed, names
            no test query or repeats one (file and line named); nothing is written.
    """
    started = time.time()
    _check_names(config)
    dataset = open_dataset(config.dataset, config.ground_truth, config.gt_root)
    root = dataset_root(dataset, config.root)
    run_dir = Path(config.out)
    check_dataset(run_dir, dataset.name)
    scenes = [
        dataset.load_scene(root, name) for name in select_scenes(dataset, root, config.scenes)
    ]

    files = []
    for path, name in zip(config.predictions, config.names, strict=True):
        # Streamed: each line is matched as it is read, so the first bad one stops the
        # reading, and memory holds at most one line per test query.
        matched = evaluation.match_results(iter_pose_file(path), scenes, str(path))
        if not matched.poses and config.scenes is None:
            raise LocbenchError(f"{path}: results file lists no pose (give --scenes to score it)")
        with open(path, "rb") as handle:
            sha256 = hashlib.file_digest(handle, "sha256").hexdigest()
        files.append((Path(path), name, matched, sha256))
    if config.scenes is None:  # the scenes the files speak of, in the dataset's order
        touched = {scene for _, _, matched, _ in files for scene in matched.scenes}
        scenes = [scene for scene in scenes if scene.name in touched]

    jobs, localizers = [], {}
    for path, name, matched, sha256 in files:
        localizers[name] = {"spec": RESULTS_SPEC, "source": str(path.resolve()), "sha256": sha256}
        for scene in scenes:
            jid = job_id(scene.dataset, scene.name, name, 0)
            previous = store.read_job(store.job_dir(run_dir, jid))
            if previous and previous.get("spec") != RESULTS_SPEC:
                raise ConfigError(
                    f"option --name {name}: the run folder {run_dir} already has a localizer "
                    "of that name; choose another name"
                )
            jobs.append((scene, name, path, sha256, matched.poses.get(scene.name, {}), jid))

    for scene, name, path, sha256, poses, jid in jobs:
        key = digest("results", scene.dataset, scene.name, scene.fingerprint(), name, sha256)
        directory = store.job_dir(run_dir, jid)
        with store.job_lock(run_dir, jid):
            previous = store.read_job(directory)
            if previous and previous.get("key") == key:
                continue
            table = evaluation.results_table(scene, poses)
            record = {
                "job_id": jid,
                "dataset": scene.dataset,
                "scene": scene.name,
                "localizer": name,
                "seed": 0,
                "key": key,
                "spec": RESULTS_SPEC,
                "preset": None,
                "conf": {},
                "source": {"path": str(path.resolve()), "sha256": sha256},
                **scene_facts(scene),
                "locbench_version": __version__,
                "status": "done",
                "message": "",
                "fit_s": 0.0,
                "localize_s": 0.0,
                "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            }
            summary = evaluation.score(table, config.thresholds)
            store.write_job(directory, table, summary, record)
            log.info(
                "%s %s: median %.3g m, %.3g°, localized %.0f%% (%d of %d queries in %s)",
                scene.name,
                name,
                summary["median_translation_m"],
                summary["median_rotation_deg"],
                100 * summary["localized_fraction"],
                summary["localized"],
                summary["queries"],
                path,
            )
    invocation = Invocation(
        command=config.command,
        started=started,
        dataset=dataset.name,
        root=str(root),
        scenes=tuple(scene.name for scene in scenes),
        localizers=localizers,
        seeds=(0,),
        jobs=tuple(jid for *_, jid in jobs),
        reference=config.reference,
    )
    result = aggregate(
        run_dir, invocation, thresholds=config.thresholds or None, block=config.block
    )
    planned = set(invocation.jobs)
    return RunResult(run_dir, [r for r in result.records if r["job_id"] in planned])
