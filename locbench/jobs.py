"""A job as data: :class:`JobSpec` says everything one job needs, :func:`execute` runs it.

A spec is plain JSON, so any engine can ship it to any worker (this process, a Ray
task, a Slurm array element); :func:`execute` fits or loads the model, localizes the
test sequences and writes the job's folder. What it shares, and which errors fail the
job rather than the run: docs/clusters.md.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import random
import shutil
import sys
import time
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from locbench import __version__, evaluation, store, thumbnails
from locbench.config import digest, thaw
from locbench.datasets import Dataset, Scene, get_dataset
from locbench.datasets.kapture import job_export
from locbench.errors import ConfigError, DatasetError, FolderTaken, JobFailed, LocbenchError
from locbench.localizer import Localizer, RunContext, check_predictions, load_localizer_class
from locbench.metrics import METRES
from locbench.records import JobRecord, job_id

log = logging.getLogger(__name__)

MODEL_MARKER = "locbench_model.json"
LOG_FILE = "log.txt"


@dataclass(frozen=True)
class JobSpec:
    """Everything one job needs, as JSON-serializable values.

    Attributes:
        job_id: the job's folder name under ``<run_dir>/jobs``.
        dataset: registry name.
        root: folder holding the scene folders.
        scene: scene name.
        localizer: the localizer's name in tables (the entry-point name or dotted path).
        spec: what loads its class (entry-point name or ``package.module:Class``).
        preset: the preset chosen for ``device`` (recorded, so that the key does not
            depend on where the plan was made), or None.
        conf: the resolved configuration.
        seed: the job's seed.
        device: ``cpu`` or ``cuda``: where the job runs.
        cpus: CPU threads the job may use (torch, BLAS, OpenCV are capped to it).
        gpus: GPUs the job needs (0 or 1).
        run_dir: the run folder.
        workdir: the model cache.
        ground_truth: ``dataset`` or one of the dataset's ``ground_truths``.
        gt_root: the folder holding that ground truth.
        overwrite: redo the job and refit its model.
        thresholds: extra recall thresholds for the score the job logs.
        identity: the localizer's identity (:func:`class_identity`), recorded in job.json.
        metres_per_unit: ``--metres-per-unit`` (overrides the scene file's scale), or None.
    """

    job_id: str
    dataset: str
    root: str
    scene: str
    localizer: str
    spec: str
    preset: str | None
    conf: Mapping[str, Any]
    seed: int
    device: str = "cpu"
    cpus: int = 1
    gpus: int = 0
    run_dir: str = "runs"
    workdir: str = ""
    ground_truth: str = "dataset"
    gt_root: str | None = None
    overwrite: bool = False
    thresholds: tuple[tuple[float, float], ...] = ()
    identity: str = ""
    metres_per_unit: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The spec as plain JSON data (:meth:`from_json` reads it back)."""
        out = dataclasses.asdict(self)
        out["conf"] = thaw(self.conf)
        out["thresholds"] = [list(t) for t in self.thresholds]
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> JobSpec:
        data = dict(data)
        data["thresholds"] = tuple(tuple(t) for t in data.get("thresholds") or ())
        return cls(**data)

    @property
    def directory(self) -> Path:
        return store.job_dir(Path(self.run_dir), self.job_id)


RESULTS_SPEC = "results file"  # the spec of a job `locbench evaluate` wrote


def matrix_job_ids(
    dataset: str, scenes: Sequence[str], localizers: Sequence[str], seeds: Sequence[int]
) -> tuple[str, ...]:
    """The job ids of a run's matrix in its order: scene, then localizer, then seed."""
    return tuple(
        job_id(dataset, scene, localizer, seed)
        for scene in scenes
        for localizer in localizers
        for seed in seeds
    )


def class_identity(cls: type) -> str:
    """A localizer class's identity: its import path ``module:QualifiedName``."""
    return f"class {cls.__module__}:{cls.__qualname__}"


def results_identity(sha256: str) -> str:
    """The identity of an evaluated results file: its content's digest."""
    return f"results file sha256 {sha256}"


def record_identity(record: Mapping[str, Any]) -> str:
    """The localizer identity of a job record (:func:`class_identity` or
    :func:`results_identity`); a record written before identities were kept gets its
    spec's class, or its spec when that no longer loads."""
    if record.get("identity"):
        return str(record["identity"])
    spec = str(record.get("spec") or record.get("localizer"))
    if spec == RESULTS_SPEC:
        source = record.get("source")
        sha = source.get("sha256") if isinstance(source, Mapping) else None
        return results_identity(str(sha))
    try:
        return class_identity(load_localizer_class(spec))
    except Exception:  # noqa: BLE001 (a plug-in that is gone or broken: its spec names it)
        return f"spec {spec}"


@dataclass(frozen=True)
class PlannedJob:
    """A job a command is about to write: its folder and what it measures."""

    job_id: str
    dataset: str
    scene: str
    localizer: str
    seed: int
    identity: str


def check_jobs(run_dir: Path, planned: Sequence[PlannedJob], overwrite: bool, option: str) -> None:
    """One identity per job, before anything is written.

    Two planned jobs never share a folder; a planned job never takes the folder of
    another (scene, localizer, seed); and it never replaces a job of another localizer
    identity under the same name (a plug-in class declaring a built-in's name, computed
    against evaluated columns, another results file), unless ``overwrite``. Each is a
    ConfigError (:class:`~locbench.errors.FolderTaken`) naming both. A damaged job record
    is left for the job to redo; a job folder that resolves outside the run folder is a
    LocbenchError.
    """
    seen: dict[str, PlannedJob] = {}
    for job in planned:
        other = seen.setdefault(job.job_id, job)
        if other is not job and other != job:
            raise ConfigError(
                f"option {option}: {other.localizer!r} and {job.localizer!r} map to one job "
                f"folder ({job.job_id}); rename one"
            )
    for job in seen.values():
        check_job_folder(run_dir, job, overwrite, option)


def check_job_folder(run_dir: Path, job: PlannedJob, overwrite: bool, option: str) -> None:
    """The folder of ``job`` holds nothing, a damaged record, or a job of the same
    (scene, localizer, seed) and localizer identity (any identity with ``overwrite``);
    else :class:`~locbench.errors.FolderTaken` naming both (see :func:`check_jobs`). Run
    it under the run folder's lock, with the write it allows."""
    directory = store.job_dir(run_dir, job.job_id)
    store.check_inside(run_dir, directory)  # a job folder never links out of the run
    try:
        record = store.read_job(directory)
    except LocbenchError:
        return
    if record is None:
        return
    held = (record["dataset"], record["scene"], record["localizer"], int(record["seed"]))
    if held != (job.dataset, job.scene, job.localizer, job.seed):
        raise FolderTaken(
            f"option {option}: job folder {directory} holds {held[2]!r} on {held[1]} "
            f"(seed {held[3]}), not {job.localizer!r} on {job.scene} (seed {job.seed}); "
            "rename the localizer"
        )
    identity = record_identity(record)
    if job.identity and identity != job.identity and not overwrite:
        raise FolderTaken(
            f"option {option}: the run folder {run_dir} already has a column "
            f"{job.localizer!r} from {identity}, not from {job.identity}; choose another "
            "name or --out, or give --overwrite to replace it"
        )


def open_dataset(name: str, ground_truth: str = "dataset", gt_root: Path | None = None) -> Dataset:
    """The registered dataset, set to score with ``ground_truth``."""
    dataset = get_dataset(name)
    dataset.use_ground_truth(ground_truth, None if gt_root is None else Path(gt_root))
    return dataset


def scene_facts(scene: Scene) -> dict[str, Any]:
    """What a job record notes of its scene for the run's manifest and report: the ground
    truth that scores it when not the dataset's own, and the listed frames its loader
    left out (split -> names)."""
    facts: dict[str, Any] = {}
    if scene.ground_truth:
        facts["ground_truth"] = scene.ground_truth
        facts["ground_truth_file"] = str(scene.extra.get("ground_truth_file", ""))
    dropped = {split: list(names) for split, names in scene.dropped_frames.items() if names}
    if dropped:
        facts["dropped_frames"] = dropped
    facts.update(scale_facts(scene))
    return facts


def scale_facts(scene: Scene) -> dict[str, Any]:
    """The units a scene's jobs are scored in, as job.json records them: ``units`` (``m``
    or ``u``, model units) and ``metres_per_unit`` (the factor ground truth and estimates
    were multiplied by)."""
    return {"units": scene.units, "metres_per_unit": float(scene.metres_per_unit)}


def scale_key(scene: Scene) -> list:
    """The part of a job's key its scene's units make: empty for a metric scene taken as
    it is (so keys written before scenes had units stay valid), else the units and scale,
    so that a change of scale never reuses a job scored at another."""
    if scene.metric and scene.metres_per_unit == 1.0:
        return []
    return [scene.units, float(scene.metres_per_unit)]


def seed_everything(seed: int) -> None:
    """Seed the global generators a plug-in might use without being told."""
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 (the legacy global is what plug-ins use)
    if "torch" in sys.modules:
        sys.modules["torch"].manual_seed(seed)


def cap_threads(cpus: int) -> None:
    """Limit the CPU threads of this process's numeric libraries to ``cpus``."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(cpus)  # BLAS and OpenMP pools already loaded
    for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[variable] = str(cpus)  # pools loaded later
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(cpus)
    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(cpus)
    numba = sys.modules.get("numba")
    if numba is None:
        os.environ["NUMBA_NUM_THREADS"] = str(cpus)  # read when numba is first imported
    else:
        # numba re-reads the variable at every compile and refuses one that differs from
        # its running pool, so the variable stays and the pool is capped
        numba.set_num_threads(max(1, min(cpus, numba.config.NUMBA_NUM_THREADS)))


def job_key(scene: Scene, spec: JobSpec) -> str:
    """What a finished job's result depends on; a job with another key is redone."""
    # The trailing [] held the recall thresholds before scoring left the job;
    # keeping its place keeps the keys of finished jobs valid.
    return digest(
        "job",
        scene.dataset,
        scene.name,
        scene.fingerprint(),
        spec.localizer,
        spec.conf,
        spec.seed,
        __version__,
        [],
        *scale_key(scene),
    )


# One loaded scene per process: consecutive jobs on a scene load it once. Scenes are
# immutable values, so this memo changes no result.
_SCENE_MEMO: dict[tuple, Scene] = {}


def load_scene(
    dataset: str,
    root: str,
    scene: str,
    ground_truth: str = "dataset",
    gt_root: str | None = None,
    metres_per_unit: float | None = None,
) -> Scene:
    """A scene as a job loads it (a synthetic one is rendered first if missing), at the
    scale ``metres_per_unit`` when given (:func:`with_scale`)."""
    memo = (dataset, str(root), scene, ground_truth, gt_root, metres_per_unit)
    if memo not in _SCENE_MEMO:
        _SCENE_MEMO.clear()
        loader = open_dataset(dataset, ground_truth, gt_root)
        loaded = with_scale(loader, loader.load_scene(Path(root), scene), metres_per_unit)
        _SCENE_MEMO[memo] = loaded
    return _SCENE_MEMO[memo]


def with_scale(dataset: Dataset, scene: Scene, metres_per_unit: float | None) -> Scene:
    """``scene`` at the scale ``--metres-per-unit`` gives (None: its own), which overrides
    its ``locbench_scene.json``; a scaled scene is metric. A built-in dataset's scenes are
    in metres: a factor other than 1 for them is a ConfigError naming the option."""
    if metres_per_unit is None:
        return scene
    if not dataset.scale_from_user:
        if metres_per_unit != 1.0:
            raise ConfigError(
                f"option --metres-per-unit {metres_per_unit:g}: {dataset.name} scenes are in "
                "metres; the option is for colmap and kapture scenes"
            )
        return scene
    return dataclasses.replace(scene, metric=True, metres_per_unit=float(metres_per_unit))


def spec_scene(spec: JobSpec) -> Scene:
    return load_scene(
        spec.dataset, spec.root, spec.scene, spec.ground_truth, spec.gt_root, spec.metres_per_unit
    )


def reusable(spec: JobSpec, key: str) -> tuple[dict, pd.DataFrame] | None:
    """The finished record of ``spec``'s folder and its predictions, if it has ``key``
    and its predictions match it; a job whose files were damaged is redone, with a
    warning."""
    try:
        previous = store.read_job(spec.directory)
    except LocbenchError as exc:
        log.warning("redoing job %s: %s", spec.job_id, exc)
        return None
    if spec.overwrite or not previous:
        return None
    if previous.get("key") != key or previous.get("status") != "done":
        return None
    if spec.identity and record_identity(previous) != spec.identity:
        return None  # another class under the same name: never its result
    try:
        return previous, store.load_predictions(spec.directory, previous)
    except store.UnusableJob as exc:
        log.warning("redoing job %s: %s", spec.job_id, exc)
        return None


def execute(spec: JobSpec | Mapping[str, Any]) -> dict:
    """Run one job and write its folder; see the module docstring.

    Returns:
        The job record (``status`` ``done`` or ``failed``), with ``metrics`` (its score)
        when done and ``reused`` when an earlier identical job's folder was kept.
    """
    spec = spec if isinstance(spec, JobSpec) else JobSpec.from_json(spec)
    cap_threads(spec.cpus)
    lock = store.job_lock(Path(spec.run_dir), spec.job_id)
    try:
        lock.acquire(timeout=0)
    except TimeoutError:
        log.info("waiting for another locbench process to finish job %s", spec.job_id)
        lock.acquire()
    try:
        return _execute_locked(spec)
    finally:
        lock.release()


def _spec_record(spec: JobSpec, status: str, message: str, facts: Mapping[str, Any]) -> JobRecord:
    """The record of ``spec``'s job, with what running it found (``facts``: its key, the
    scene's facts, the fit's, its times, ...)."""
    return JobRecord.new(
        job_id=spec.job_id,
        dataset=spec.dataset,
        scene=spec.scene,
        localizer=spec.localizer,
        seed=spec.seed,
        spec=spec.spec,
        preset=spec.preset,
        conf=spec.conf,
        identity=spec.identity,
        device=spec.device,
        status=status,
        message=message,
        **facts,
    )


def _execute_locked(spec: JobSpec) -> dict:
    facts: dict[str, Any] = {}  # what the job found so far, kept in a failure's record too
    try:
        scene = spec_scene(spec)
        # The page's frame browser shows them; here, where the scene is loaded (the report
        # stage renders no scene).
        thumbnails.ensure_scene_thumbnails(Path(spec.run_dir), spec.dataset, scene)
        key = job_key(scene, spec)
        done = _reused_record(spec, key)
        if done is not None:
            return done
        facts.update(key=key, **scene_facts(scene))
        return _fit_and_localize(spec, scene, facts)
    except (KeyboardInterrupt, DatasetError, store.DiskFull, FolderTaken):
        # Ctrl-C, broken data that every job of the scene would meet, a full disk, a
        # folder another command's job took since the run was planned: the run's
        raise
    except BaseException as exc:  # any plug-in fault is this job's failure, not the run's
        return write_failure(spec, exc, facts)


def _reused_record(spec: JobSpec, key: str) -> dict | None:
    finished = reusable(spec, key)
    if finished is None:
        return None
    previous, frame = finished
    metric = previous.get("units", METRES) == METRES
    summary = evaluation.score(frame, spec.thresholds, spec.seed, metric=metric)
    return {**previous, "metrics": summary, "reused": True}


def finished_record(spec: JobSpec) -> dict | None:
    """The record :func:`execute` would return for ``spec`` without running it (its
    folder holds a finished job with the same key), or None; an executor asks this
    before it submits, so that a rerun sends only the missing jobs (job files are
    written atomically, so no lock is needed to read them)."""
    return _reused_record(spec, job_key(spec_scene(spec), spec))


def write_failure(
    spec: JobSpec,
    exc: BaseException | str,
    facts: Mapping[str, Any] | None = None,
    trace: str | None = None,
) -> dict:
    """Record ``spec`` as failed with the exception's message, and with ``facts`` (what
    the job found before it failed); its traceback (when there is one, or ``trace``: what
    an executor knows of a dead worker) goes into the job folder's ``log.txt``."""
    facts = dict(facts or {})
    if not isinstance(facts.get("runtime_info", {}), Mapping):  # not a record field's type
        facts.pop("runtime_info")
    if isinstance(exc, BaseException):
        message = str(exc) if isinstance(exc, JobFailed) else f"{type(exc).__name__}: {exc}"
        trace = trace or "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    else:
        message, trace = str(exc), (trace or str(exc)).rstrip("\n") + "\n"
    record = _spec_record(spec, "failed", message, facts)
    log.error("%s on %s failed: %s", spec.localizer, spec.scene, message)
    empty = pd.DataFrame(columns=store.PREDICTION_COLUMNS)
    return _write_job_folder(spec, empty, {}, record, log_text=trace)


def _write_job_folder(
    spec: JobSpec,
    table: pd.DataFrame,
    summary: dict,
    record: JobRecord,
    exports: Mapping[str, str] | None = None,
    log_text: str | None = None,
) -> dict:
    """:func:`locbench.store.write_job` of ``spec``'s folder (with ``log_text`` as its
    ``log.txt``, or none), under the run folder's lock and after checking there that the
    folder holds no other localizer's job (:func:`check_job_folder`):
    the check and the write are one critical section, so a column another command wrote
    since the run was planned is never replaced.

    Raises:
        FolderTaken: the folder holds such a job (and ``spec.overwrite`` is not set).
    """
    run_dir = Path(spec.run_dir)
    job = PlannedJob(
        spec.job_id, spec.dataset, spec.scene, spec.localizer, spec.seed, spec.identity
    )
    with store.run_lock(run_dir):
        check_job_folder(run_dir, job, spec.overwrite, "--localizers")
        if log_text is None:
            (spec.directory / LOG_FILE).unlink(missing_ok=True)  # a failed earlier attempt's
        else:
            store.write_text(spec.directory / LOG_FILE, log_text)
        return store.write_job(spec.directory, table, summary, record, exports=exports)


def _fit_and_localize(spec: JobSpec, scene: Scene, facts: dict[str, Any]) -> dict:
    cls = load_localizer_class(spec.spec)
    context = RunContext(
        spec.seed,
        spec.device,
        scene.environment,
        f"{scene.dataset}/{scene.name}",
        cpus=spec.cpus,
        cache_dir=spec.workdir or None,
    )
    seed_everything(spec.seed)
    localizer = cls(conf=spec.conf, context=context)
    try:
        facts.update(_fit(localizer, scene, spec))
        predictions, times_s, localize_s = _localize(localizer, scene, spec.localizer)
    except JobFailed as exc:
        facts["runtime_info"] = localizer.runtime_info()
        return write_failure(spec, exc, facts)
    table = evaluation.predictions_table(scene, predictions, times_s)
    summary = evaluation.score(
        table, spec.thresholds, bootstrap_seed=spec.seed, metric=scene.metric
    )
    facts.update(
        localize_s=localize_s,
        runtime_info=localizer.runtime_info(),
        finished=datetime.now(timezone.utc).isoformat(timespec="seconds"),
    )
    record = _spec_record(spec, "done", "", facts)
    exports = job_export(scene, table)  # the poses as a kapture too, for kapture's tools
    return {**_write_job_folder(spec, table, summary, record, exports), "metrics": summary}


def fit_keys(cls: type[Localizer], scene: Scene, spec: JobSpec) -> tuple[str, str]:
    """(model key, scratch key) of ``spec``'s fit.

    The model key names the cached fitted model: the scene's content, the localizer,
    its :meth:`~locbench.localizer.Localizer.fit_conf` (so a change of a query-time
    option reuses the model), the seed and the package version. The scratch key names
    the fit's private folder the same way from
    :meth:`~locbench.localizer.Localizer.resume_conf`, so a fit that differs only in a
    resume option (a learner's epochs) finds the checkpoints of an earlier one. A
    localizer whose fit is another's (:attr:`~locbench.localizer.Localizer.fit_shared_with`)
    is keyed under that one's name. The owner's class path is in both keys, so a plug-in
    declaring another's name never loads that one's model.
    """
    fingerprint = scene.fingerprint()
    owner = fit_owner(cls, spec)
    owner_cls = load_localizer_class(cls.fit_shared_with) if cls.fit_shared_with else cls
    owner_id = (owner, class_identity(owner_cls))
    return (
        digest("fit", fingerprint, owner_id, cls.fit_conf(spec.conf), spec.seed, __version__),
        digest("fit", fingerprint, owner_id, cls.resume_conf(spec.conf), spec.seed, __version__),
    )


def fit_owner(cls: type[Localizer], spec: JobSpec) -> str:
    """The name a job's fitted model is kept under: its own, or the one it shares."""
    return cls.fit_shared_with or spec.localizer


def _fit(localizer: Localizer, scene: Scene, spec: JobSpec) -> dict:
    cls = type(localizer)
    fit_key, scratch_key = fit_keys(cls, scene, spec)
    workdir = Path(spec.workdir)
    owner = fit_owner(cls, spec)
    model_dir = workdir / "models" / owner / fit_key
    scratch = workdir / "scratch" / owner / scratch_key
    if not cls.supports_caching():
        return _fit_into(localizer, scene, spec, scratch)
    # First writer wins: a second worker fitting the same model waits, then loads it.
    with store.file_lock(workdir / "models" / owner / f".{fit_key}.lock"):
        if not spec.overwrite and (model_dir.exists() or model_dir.is_symlink()):
            try:
                # the files first: a model is loaded only as it was saved
                store.verify_entry(model_dir, MODEL_MARKER, key=fit_key)
                localizer.load(model_dir)
                return {"fit_s": 0.0, "fit_cached": True, "model_dir": str(model_dir)}
            except Exception as exc:  # a damaged cache entry is rebuilt, never trusted
                log.warning("cached model %s is unusable (%s); refitting", model_dir, exc)
                store.remove_entry(model_dir)  # not left behind if the refit fails
        out = _fit_into(localizer, scene, spec, scratch)
        _save_model(localizer, model_dir, spec, scene)
        return {**out, "model_dir": str(model_dir)}


def _fit_into(localizer: Localizer, scene: Scene, spec: JobSpec, scratch: Path) -> dict:
    scratch.mkdir(parents=True, exist_ok=True)
    # Fits sharing a scratch folder (equal resume_conf) take turns in it.
    with store.file_lock(scratch.parent / f".{scratch.name}.lock"):
        log.info("fitting %s on %s/%s", spec.localizer, scene.dataset, scene.name)
        t0 = time.perf_counter()
        localizer.fit(scene.train, scratch)
        return {"fit_s": time.perf_counter() - t0, "fit_cached": False, "model_dir": ""}


def _save_model(localizer: Localizer, model_dir: Path, spec: JobSpec, scene: Scene) -> None:
    """Save the fitted model into a temporary folder, its marker (what was fitted, and
    the sha256 of every file) last, then move it into place as ``model_dir``."""
    tmp = store.make_temp_dir(model_dir.parent, model_dir.name)
    try:
        localizer.save(tmp)
        store.write_entry_manifest(
            tmp,
            {
                "localizer": fit_owner(type(localizer), spec),
                "conf": thaw(type(localizer).fit_conf(spec.conf)),
                "scene": scene.name,
            },
            MODEL_MARKER,
            key=model_dir.name,
        )
        store.move_into_place(tmp, model_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _localize(localizer: Localizer, scene: Scene, name: str):
    predictions, times_s, total = {}, {}, 0.0
    for sequence in scene.test:
        t0 = time.perf_counter()
        preds = localizer.localize(sequence)
        elapsed = time.perf_counter() - t0
        total += elapsed
        check_predictions(preds, sequence, name)
        own = [p.info.get("time_s") for p in preds]
        if all(isinstance(t, int | float) for t in own):
            times_s[sequence.name] = np.asarray(own, dtype=np.float64)
        else:  # the localizer did not time frames: share the sequence's time
            times_s[sequence.name] = np.full(len(preds), elapsed / max(len(preds), 1))
        predictions[sequence.name] = preds
    return predictions, times_s, total
