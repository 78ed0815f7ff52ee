"""Results on disk: atomic writes, per-job files, the run manifest, verified cache entries.

Every file is written to a temporary name and renamed into place; a command's
aggregate files, report and evaluated job folders go through a :class:`Transaction`
(staged inside the folder, moved in at the end, ``run.json`` last; nothing outside the
folder: :func:`check_inside`). A cache entry's manifest is written by
:func:`write_entry_manifest` and checked by :func:`verify_entry`. The run folder's
layout and guarantees: docs/run-folders.md.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import math
import os
import re
import secrets
import shutil
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from locbench import records
from locbench.errors import ConfigError, LocbenchError
from locbench.records import DamagedRecord, JobRecord, restore_non_finite

JOB_FILE, PREDICTIONS_FILE, METRICS_FILE = "job.json", "predictions.csv", "metrics.json"
POSES_FILE = "poses.txt"
RUN_FILE, RUN_METRICS_FILE = "run.json", "metrics.csv"
LOCK_FILE, JOB_LOCKS_DIR = ".locbench.lock", ".locks"
_O_BINARY = getattr(os, "O_BINARY", 0)  # Windows: no newline translation

# Estimated and ground-truth poses are cam_from_world: quaternion (w, x, y, z)
# and translation t; c* are camera centres in world coordinates (metres).
PREDICTION_COLUMNS = [
    "sequence",
    "frame",
    "localized",
    "qw", "qx", "qy", "qz", "tx", "ty", "tz", "cx", "cy", "cz",
    "gt_qw", "gt_qx", "gt_qy", "gt_qz", "gt_tx", "gt_ty", "gt_tz", "gt_cx", "gt_cy", "gt_cz",
    "translation_error_m",
    "rotation_error_deg",
    "time_s",
    "info",
]  # fmt: skip

JOB_COLUMNS = ["dataset", "scene", "localizer", "seed", "status"]
METRICS_COLUMNS = [
    *JOB_COLUMNS[:4],
    "queries",
    "localized_fraction",
    "median_translation_m",
    "median_rotation_deg",
    "median_translation_localized_m",
    "median_rotation_localized_deg",
    "mean_translation_m",
    "mean_rotation_deg",
    "units",  # m, or u (model units: every length of the row is in the scene's units)
]


CACHE_VARIABLE = "LOCBENCH_CACHE"


def default_cache_dir() -> Path:
    """The cache folder (fitted models, generated datasets): ``$LOCBENCH_CACHE`` (``~``
    expanded, as ``--workdir`` is) or ``~/.cache/locbench``. The one reader of the
    variable (:func:`check_cache_folder` names it in its errors): every default cache
    path comes from here."""
    return Path(os.environ.get(CACHE_VARIABLE) or Path.home() / ".cache" / "locbench").expanduser()


def check_cache_folder(workdir: Path | None) -> Path:
    """``--workdir``, else :func:`default_cache_dir`, checked as :func:`check_output_folder`
    checks a folder; the error names where the folder came from (``--workdir``,
    ``LOCBENCH_CACHE`` or the default)."""
    if workdir is not None:
        return check_output_folder(workdir, "--workdir")
    path = default_cache_dir()
    if os.environ.get(CACHE_VARIABLE):
        return _check_folder(path, f"{CACHE_VARIABLE}={path}", "")
    return _check_folder(path, f"cache folder {path}", f" (set --workdir or {CACHE_VARIABLE})")


def check_output_folder(path: Path, option: str) -> Path:
    """``path`` as a folder this process can create or write into, checked before any work.

    ConfigError names the option and the path: an existing file, a parent that is a
    file, or a folder without write permission. Nothing is created here.
    """
    path = Path(path).expanduser()
    return _check_folder(path, f"option {option} {path}", "")


def _check_folder(path: Path, named: str, hint: str) -> Path:
    """:func:`check_output_folder` of ``path``, its errors starting ``named: `` and ending
    with ``hint``."""
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{named}: exists and is not a folder{hint}")
    existing = path
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if existing != path and not existing.is_dir():
        raise ConfigError(f"{named}: cannot create it, {existing} is not a folder{hint}")
    if not os.access(existing, os.W_OK | os.X_OK):
        what = "folder" if existing == path else f"parent folder {existing}"
        raise ConfigError(f"{named}: {what} is not writable{hint}")
    return path


def _temp_name(parent: Path, name: str, suffix: str = "") -> Path:
    return Path(parent) / f".{name}.{secrets.token_hex(6)}{suffix}"


class DiskFull(LocbenchError):
    """A write failed for lack of space (a full disk, a quota, a file-size limit)."""


_NO_SPACE = {errno.ENOSPC, errno.EFBIG, getattr(errno, "EDQUOT", errno.ENOSPC)}


def _stage_file(path: Path, data: bytes) -> Path:
    """``data`` in a new temporary file beside ``path`` (flushed to disk); its name.

    Raises:
        DiskFull: no space for it (the temporary file is removed).
    """
    # os.open with mode 0o666 (not mkstemp's 0o600): the kernel applies the umask (and a
    # default ACL), so the file gets the mode an ordinary open() would give it.
    while True:
        tmp = _temp_name(path.parent, path.name, ".tmp")
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _O_BINARY, 0o666)
            break
        except FileExistsError:
            continue
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno in _NO_SPACE:
            raise DiskFull(f"{path}: cannot write ({exc.strerror})") from None
        raise
    return tmp


def _write_atomic(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _stage_file(path, data)
    try:
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _write_files_atomic(directory: Path, files: Sequence[tuple[str, bytes]]) -> None:
    """Several files of one folder, each staged first and then moved in, in order: a
    failure while staging (a full disk) leaves the folder as it was (a folder created
    for them is removed again)."""
    directory = Path(directory)
    created = not directory.exists()
    directory.mkdir(parents=True, exist_ok=True)
    staged: list[tuple[Path, Path]] = []
    try:
        for name, data in files:
            (directory / name).parent.mkdir(parents=True, exist_ok=True)  # e.g. kapture/sensors
            staged.append((_stage_file(directory / name, data), directory / name))
    except BaseException:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
        if created:
            _remove_empty(directory, directory.parent)
        raise
    for tmp, path in staged:
        os.replace(tmp, path)


def make_temp_dir(parent: Path, name: str) -> Path:
    """A new hidden folder ``parent/.name.<random>`` with the ordinary directory mode.

    Unlike ``tempfile.mkdtemp`` (always 0o700), the folder gets 0o777 minus the umask,
    so it can be renamed into place as a result that others may read.
    """
    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    while True:
        tmp = _temp_name(parent, name)
        try:
            os.mkdir(tmp, 0o777)
            return tmp
        except FileExistsError:
            continue


def write_text(path: Path, text: str) -> None:
    """Write a text file atomically (UTF-8)."""
    _write_atomic(path, text.encode("utf-8"))


def write_bytes(path: Path, data: bytes) -> None:
    """Write a binary file atomically."""
    _write_atomic(path, data)


def check_inside(root: Path, path: Path) -> Path:
    """``path`` resolved (symbolic links followed), when it lies inside the folder ``root``
    (resolved too); else a LocbenchError naming both: a run folder is a closed world."""
    base = Path(root).resolve()
    target = Path(path).resolve()
    if target != base and base not in target.parents:
        raise LocbenchError(
            f"{path}: resolves to {target}, outside the run folder {base}; nothing was written"
        )
    return target


STAGE_PREFIX = "locbench-stage"
_LAST = {Path(RUN_FILE), Path("study.json")}  # moved in after the work they describe


class Transaction:
    """All or nothing: the writes and deletions of one command into a folder.

    Every write goes into a hidden staging folder inside ``root`` (so on the same file
    system) and every deletion is noted; :meth:`commit` moves the staged files into place
    (a missing folder is moved in whole, so a new job folder appears complete) and
    ``run.json`` last, then deletes. A command that fails before its commit (a late bad
    value, a full disk) calls :meth:`abort`: the folder is left byte for byte as it was,
    and a folder the transaction created is removed again. Paths must resolve inside
    ``root`` (:func:`check_inside`), so no write follows a symbolic link out of it.

    The run folder's lock (:func:`run_lock`) is taken at the first read or write through
    the transaction and held until it ends, so what it read is what it replaces. Use it as
    a context manager: commit on success, abort on an exception.
    """

    def __init__(self, root: Path):
        self.root = Path(root)
        # the highest folder this transaction may create (removed again on abort)
        self._created: Path | None = None
        missing = self.root.absolute()
        while not missing.exists() and missing.parent != missing:
            self._created, missing = missing, missing.parent
        self._stage: Path | None = None
        self._lock = None
        self._files: dict[Path, Path] = {}  # relative -> staged file, in writing order
        self._deleted: set[Path] = set()
        self._new_locks: list[Path] = []

    def __enter__(self) -> Transaction:
        return self

    def __exit__(self, kind, value, trace) -> None:
        if kind is None:
            self.commit()
        else:
            self.abort()

    # -- paths ----------------------------------------------------------------------

    def _begin(self) -> None:
        if self._lock is None:
            lock_path = self.root / LOCK_FILE
            if not lock_path.exists():
                self._new_locks.append(lock_path)
            self._lock = run_lock(self.root)
            self._lock.acquire()
            # Under the lock no other transaction is staging: a staging folder left here
            # is a killed command's, and nothing ever read it.
            import shutil

            for stale in self.root.glob(f".{STAGE_PREFIX}.*"):
                shutil.rmtree(stale, ignore_errors=True)

    def lock(self) -> None:
        """Take the run folder's lock now (it is held until the transaction ends): what
        the command checks from here on is what its commit replaces."""
        self._begin()

    def relative(self, path: Path) -> Path:
        """``path`` (absolute, or relative to the working folder as every path given to
        locbench is: ``run_dir / name``) relative to the resolved root.

        Raises:
            LocbenchError: it resolves outside the root.
        """
        target = check_inside(self.root, Path(path).absolute())
        return target.relative_to(self.root.resolve())

    def source(self, path: Path) -> Path | None:
        """Where the current content of ``path`` is read: its staged file, the file in the
        folder, or None when the transaction deleted it."""
        self._begin()
        relative = self.relative(path)
        if relative in self._deleted:
            return None
        return self._files.get(relative, self.root.resolve() / relative)

    def is_file(self, path: Path) -> bool:
        source = self.source(path)
        return source is not None and source.is_file()

    def listdir(self, path: Path) -> list[str]:
        """Names in the folder ``path``, on disk or staged (hidden staging folders left out)."""
        self._begin()
        relative = self.relative(path)
        names = set()
        on_disk = self.root.resolve() / relative
        if on_disk.is_dir():
            names |= {p.name for p in on_disk.iterdir()}
        depth = len(relative.parts)
        names |= {
            staged.parts[depth]
            for staged in self._files
            if len(staged.parts) > depth and staged.parts[:depth] == relative.parts
        }
        if not relative.parts:
            names = {n for n in names if not n.startswith(f".{STAGE_PREFIX}.")}
        return sorted(names)

    # -- writes ---------------------------------------------------------------------

    def write_bytes(self, path: Path, data: bytes) -> None:
        """Stage ``data`` as the new content of ``path``.

        Raises:
            LocbenchError: ``path`` resolves outside the root, or the disk is full
                (nothing of the folder has changed).
        """
        self._begin()
        relative = self.relative(path)
        current = self.root.resolve() / relative
        if relative not in self._files and relative not in self._deleted and _holds(current, data):
            return  # the same bytes are there already: nothing to move in
        if self._stage is None:
            self._stage = self._guard(self.root, lambda: make_temp_dir(self.root, STAGE_PREFIX))
        staged = self._stage / relative
        self._guard(path, lambda: _write_staged(staged, data))
        self._files.pop(relative, None)
        self._files[relative] = staged
        self._deleted.discard(relative)

    def write_text(self, path: Path, text: str) -> None:
        self.write_bytes(path, text.encode("utf-8"))

    def write_json(self, path: Path, value: Any) -> None:
        self.write_text(path, dumps_json(value))

    def write_csv(self, path: Path, frame: pd.DataFrame) -> None:
        self.write_text(path, csv_text(frame))

    def delete(self, path: Path) -> None:
        """Delete ``path`` at the commit (a file only)."""
        self._begin()
        relative = self.relative(path)
        staged = self._files.pop(relative, None)
        if staged is not None:
            staged.unlink(missing_ok=True)
        self._deleted.add(relative)

    def note_lock(self, path: Path) -> None:
        """A lock file this command is about to create (removed again on abort)."""
        if not Path(path).exists():
            self._new_locks.append(Path(path))

    @staticmethod
    def _guard(path: Path, action):
        try:
            return action()
        except OSError as exc:
            kind = DiskFull if exc.errno in _NO_SPACE else LocbenchError
            raise kind(
                f"{path}: cannot write ({exc.strerror or exc}); the run folder is left as it was"
            ) from None

    # -- the end --------------------------------------------------------------------

    def commit(self) -> None:
        """Move every staged file into place (``run.json`` last), then delete."""
        try:
            base = self.root.resolve()
            order = sorted(self._files, key=lambda r: r in _LAST)
            moved: list[Path] = []
            for relative in order:
                if any(m in relative.parents for m in moved):
                    continue  # inside a folder already moved in whole
                top = relative
                while not (base / top.parent).is_dir():
                    top = top.parent
                os.replace(self._stage / top, base / top)  # type: ignore[operator]
                if top != relative:
                    moved.append(top)
            for relative in sorted(self._deleted):
                (base / relative).unlink(missing_ok=True)
        finally:
            self._cleanup()

    def abort(self) -> None:
        """Forget every staged write: the folder is as it was (a new one is removed)."""
        self._cleanup()
        for lock in reversed(self._new_locks):
            lock.unlink(missing_ok=True)
            _remove_empty(lock.parent, self.root)
        if self._created is not None:
            _remove_empty(self.root.absolute(), self._created.parent)

    def _cleanup(self) -> None:
        if self._stage is not None:
            import shutil

            shutil.rmtree(self._stage, ignore_errors=True)
            self._stage = None
        if self._lock is not None:
            self._lock.release()
            self._lock = None
        self._files.clear()
        self._deleted.clear()


def _holds(path: Path, data: bytes) -> bool:
    try:
        return path.is_file() and path.stat().st_size == len(data) and path.read_bytes() == data
    except OSError:
        return False


def _write_staged(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | _O_BINARY, 0o666)
    with os.fdopen(fd, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())


def _remove_empty(folder: Path, stop: Path) -> None:
    """Remove ``folder`` and its empty parents up to (not including) ``stop``, if empty."""
    folder, stop = Path(folder), Path(stop)
    while folder != stop and stop in folder.parents:
        try:
            folder.rmdir()
        except OSError:
            return
        folder = folder.parent


def json_safe(value: Any) -> Any:
    """JSON has no inf/nan: store them as the strings "inf", "-inf", "nan"."""
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return json_safe(value.item())
    return value


def dumps_json(value: Any) -> str:
    return json.dumps(json_safe(value), indent=2, sort_keys=True) + "\n"


def write_json(path: Path, value: Any) -> None:
    """Write JSON atomically; non-finite floats become "inf"/"nan" strings."""
    write_text(path, dumps_json(value))


def read_json(path: Path) -> Any:
    """Read JSON written by :func:`write_json` (restoring inf/nan)."""
    return restore_non_finite(json.loads(Path(path).read_text(encoding="utf-8")))


def csv_text(frame: pd.DataFrame) -> str:
    """A DataFrame as CSV text, floats with full precision."""
    return frame.to_csv(index=False, float_format="%.17g", lineterminator="\n")


def write_csv(path: Path, frame: pd.DataFrame) -> None:
    """Write a DataFrame as CSV atomically (floats with full precision)."""
    write_text(path, csv_text(frame))


def read_csv(path: Path) -> pd.DataFrame:
    return pd.read_csv(path, keep_default_na=False, na_values=["", "nan", "NaN"])


def read_predictions(path: Path) -> pd.DataFrame:
    """A job's predictions.csv; ``localized`` as bool, errors as floats (inf for failures),
    ``sequence`` and ``frame`` as text even when they look like numbers."""
    frame = pd.read_csv(
        path,
        keep_default_na=False,
        na_values=["", "nan", "NaN"],
        dtype={"sequence": str, "frame": str, "info": str},
    )
    frame["localized"] = frame["localized"].astype(str).str.lower().isin(["true", "1"])
    return frame


def job_dir(run_dir: Path, job_id: str) -> Path:
    return Path(run_dir) / "jobs" / job_id


THUMBNAILS_DIR = "frames"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", str(text)).strip("-.") or "x"


def thumbnail_path(dataset: str, scene: str, index: int) -> str:
    """Where a scene's test frame ``index`` (its row in predictions.csv) keeps its
    thumbnail, relative to the run folder (POSIX): one per scene, shared by its jobs."""
    return f"{THUMBNAILS_DIR}/{_slug(dataset)}/{_slug(scene)}/{int(index):04d}.jpg"


def job_ids_on_disk(run_dir: Path, tx: Transaction | None = None) -> list[str]:
    """Job folders of a run that hold a job.json (staged in ``tx`` or on disk), sorted."""
    jobs = Path(run_dir) / "jobs"
    if tx is not None:
        return sorted(name for name in tx.listdir(jobs) if tx.is_file(jobs / name / JOB_FILE))
    if not jobs.is_dir():
        return []
    return sorted(p.name for p in jobs.iterdir() if (p / JOB_FILE).is_file())


def job_states(run_dir: Path) -> dict[str, tuple[int, int]]:
    """job id -> (mtime in ns, size) of its job.json: a change shows that a job finished."""
    out = {}
    for job_id in job_ids_on_disk(run_dir):
        info = (job_dir(run_dir, job_id) / JOB_FILE).stat()
        out[job_id] = (info.st_mtime_ns, info.st_size)
    return out


def remove_new_folder(run_dir: Path) -> None:
    """Remove a run folder this command created and that holds no finished job (what a
    failed start left: lock files, an executor's empty log folders)."""
    import shutil

    if Path(run_dir).is_dir() and not job_ids_on_disk(run_dir):
        shutil.rmtree(run_dir, ignore_errors=True)


def file_lock(path: Path):
    """An exclusive inter-process lock (``filelock``) held through the file ``path``."""
    from filelock import FileLock

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return FileLock(str(path))


def run_lock(run_dir: Path):
    """An exclusive lock on a run folder's aggregate files (run.json, metrics.csv, the
    report): hold it while re-scoring or rendering, so concurrent runs into one folder
    add to each other instead of overwriting."""
    return file_lock(Path(run_dir) / LOCK_FILE)


def job_lock(run_dir: Path, job_id: str):
    """An exclusive lock on one job folder: two processes never execute the same job."""
    return file_lock(Path(run_dir) / JOB_LOCKS_DIR / f"{job_id}.lock")


def not_a_folder(path: Path) -> bool:
    """``path`` is there (a file, a link to nothing) but is not a folder."""
    return (path.exists() or path.is_symlink()) and not path.is_dir()


def read_job(directory: Path, tx: Transaction | None = None) -> dict | None:
    """The job record if the job finished (its job.json exists), else None.

    Raises:
        locbench.records.DamagedRecord: job.json does not parse, holds a bad field, or
            names another job than its folder's name says (another dataset, scene,
            localizer or seed); the job folder is a file.
    """
    directory = Path(directory)
    path = directory / JOB_FILE
    if not_a_folder(directory):
        raise DamagedRecord(f"{directory}: is not a folder")
    source = tx.source(path) if tx is not None else path
    if source is None or not source.is_file():
        return None
    try:
        record = JobRecord.read(source)
    except OSError as exc:
        raise DamagedRecord(f"{path}: cannot be read ({exc.strerror})") from None
    except DamagedRecord as exc:  # named by its place in the run folder, not the stage
        raise DamagedRecord(str(exc).replace(str(source), str(path), 1)) from None
    data = record.to_json()
    named = records.job_id(record.dataset, record.scene, record.localizer, record.seed)
    if named != directory.name or data.get("job_id", named) != named:
        raise DamagedRecord(
            f"{path}: holds {record.localizer!r} on {record.dataset} {record.scene} "
            f"(seed {record.seed}), not the job its folder {directory.name} names"
        )
    return data


def poses_text(predictions: pd.DataFrame) -> str:
    """``poses.txt`` of a predictions table: one line per localized query."""
    from locbench.results import format_pose_lines

    done = predictions[predictions["localized"].astype(bool)]
    quats = done[["qw", "qx", "qy", "qz"]].to_numpy(dtype=np.float64)
    translations = done[["tx", "ty", "tz"]].to_numpy(dtype=np.float64)
    return format_pose_lines(zip(done["frame"].astype(str), quats, translations, strict=True))


def write_job(
    directory: Path,
    predictions: pd.DataFrame,
    metrics: dict,
    record: JobRecord | Mapping[str, Any],
    tx: Transaction | None = None,
    exports: Mapping[str, str] | None = None,
) -> dict:
    """Write a finished job; job.json goes last and marks it complete.

    ``exports``: more files of the job's poses for other tools (path relative to the
    job folder -> text, e.g. the kapture export), written with the others, before
    job.json.

    With ``tx`` the files are staged in the transaction (the folder appears whole at its
    commit); without, each file is written atomically in place.

    Args:
        record: the job's record (:meth:`locbench.records.JobRecord.new`) or its JSON.
    Returns:
        The record as written (checked as a :class:`locbench.records.JobRecord`):
        ``record`` plus the predictions' row count (``queries``) and
        ``predictions_sha256``, which :func:`load_predictions` checks before anything
        trusts the file.
    """
    directory = Path(directory)
    text = csv_text(predictions[PREDICTION_COLUMNS])
    record = {
        **(record.to_json() if isinstance(record, JobRecord) else record),
        "queries": len(predictions),
        "predictions_sha256": hashlib.sha256(text.encode("utf-8")).hexdigest(),
    }
    record = JobRecord.from_json(json_safe(record), directory / JOB_FILE).to_json()
    files = [
        (PREDICTIONS_FILE, text),
        (POSES_FILE, poses_text(predictions)),
        *(exports or {}).items(),
        (METRICS_FILE, dumps_json(metrics)),
        (JOB_FILE, dumps_json(record)),
    ]
    if tx is not None:
        for name, content in files:
            tx.write_text(directory / name, content)
        return record
    # all staged before any is moved in, job.json last: a full disk leaves the old job
    _write_files_atomic(directory, [(name, content.encode("utf-8")) for name, content in files])
    return record


class UnusableJob(LocbenchError):
    """A job folder whose files do not match its record (deleted, truncated, edited)."""


def load_predictions(directory: Path, record: dict, tx: Transaction | None = None) -> pd.DataFrame:
    """A finished job's predictions, checked against its record (read through ``tx``'s
    staged files when given).

    Raises:
        UnusableJob: the file is missing, unreadable, lacks columns, or its row
            count or sha256 differs from the record's (a record written before
            checksums were kept is checked for rows and columns only).
    """
    path = Path(directory) / PREDICTIONS_FILE
    source = tx.source(path) if tx is not None else path
    try:
        if source is None:
            raise FileNotFoundError(path)
        data = source.read_bytes()
    except OSError:
        raise UnusableJob(f"{path}: predictions file is missing or unreadable") from None
    expected = record.get("predictions_sha256")
    if expected and hashlib.sha256(data).hexdigest() != expected:
        raise UnusableJob(f"{path}: predictions file does not match its job.json (sha256)")
    try:
        frame = read_predictions(io.BytesIO(data))
    except (ValueError, KeyError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise UnusableJob(f"{path}: predictions file does not parse ({exc})") from None
    missing = [c for c in PREDICTION_COLUMNS if c not in frame.columns]
    if missing:
        raise UnusableJob(f"{path}: predictions file lacks column(s) {', '.join(missing)}")
    rows = record.get("queries")
    if rows is not None and len(frame) != int(rows):
        raise UnusableJob(f"{path}: {len(frame)} predictions, job.json says {rows}")
    if not len(frame):
        raise UnusableJob(f"{path}: predictions file has no rows")
    _check_prediction_rows(path, frame)
    return frame


def _check_prediction_rows(path: Path, frame: pd.DataFrame) -> None:
    """Each query once, and errors a scoring can have written: translation in [0, inf] m
    (inf: a failure), rotation in [0, 180]° (an edited file whose sha256 was updated is
    caught here)."""
    repeated = frame.duplicated(["sequence", "frame"])
    if repeated.any():
        row = frame[repeated].iloc[0]
        raise UnusableJob(
            f"{path}: row {int(np.flatnonzero(repeated)[0]) + 1}: query "
            f"{row['sequence']}/{row['frame']} is listed twice"
        )
    try:
        metres = frame["translation_error_m"].to_numpy(dtype=np.float64)
        degrees = frame["rotation_error_deg"].to_numpy(dtype=np.float64)
    except (TypeError, ValueError):
        raise UnusableJob(f"{path}: predictions file holds an error that is not a number") from None
    checks = [
        (~(metres >= 0), "translation_error_m is NaN or negative"),
        (~((degrees >= 0) & (degrees <= 180)), "rotation_error_deg is NaN or outside [0, 180]"),
    ]
    for bad, what in checks:
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise UnusableJob(
                f"{path}: row {row + 1}: {what} (query "
                f"{frame['sequence'].iloc[row]}/{frame['frame'].iloc[row]})"
            )


def write_model(directory: Path, stem: str, arrays: Mapping[str, Any], meta: dict) -> None:
    """A fitted model as ``<stem>.npz`` (arrays, uncompressed) and ``<stem>.json`` (meta).

    The JSON is written last, so a folder holding it holds a complete model.
    """
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    write_bytes(Path(directory) / f"{stem}.npz", buffer.getvalue())
    write_json(Path(directory) / f"{stem}.json", meta)


def read_model(
    directory: Path,
    stem: str,
    what: str,
    *,
    require_finite: bool = True,
    shapes: Mapping[str, tuple[int | None, ...]] | None = None,
    expect: Mapping[str, Any] | None = None,
) -> tuple[dict, dict[str, Any]]:
    """(meta, arrays) written by :func:`write_model`; LocbenchError names a broken folder.

    A loaded model is checked like a fresh one: with ``require_finite`` every floating
    array must be finite (a NaN would otherwise answer every query with a fallback), and
    each array named in ``shapes`` must exist with that shape (None: any length). Each
    entry of ``expect`` (e.g. the format version and ``Localizer.fit_fingerprint()``)
    must equal the meta's: a model fitted under another configuration is never used.
    """
    directory = Path(directory)
    try:
        meta = read_json(directory / f"{stem}.json")
        with np.load(directory / f"{stem}.npz") as npz:
            arrays = {key: npz[key] for key in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise LocbenchError(f"{directory}: cannot load the {what} ({exc})") from None
    if not isinstance(meta, dict):
        raise LocbenchError(f"{directory}: {stem}.json is not a model description")
    if any(meta.get(key) != value for key, value in (expect or {}).items()):
        raise LocbenchError(
            f"{directory}: the {what} was fitted with another configuration or format; "
            "delete it or use --overwrite"
        )
    if require_finite:
        for key, array in arrays.items():
            if array.dtype.kind in "fc" and not np.all(np.isfinite(array)):
                raise LocbenchError(
                    f"{directory}: {stem}.npz: array {key!r} of the {what} holds NaN or inf"
                )
    check_model_shapes(directory / f"{stem}.npz", what, arrays, shapes or {})
    return meta, arrays


def check_model_shapes(
    path: Path, what: str, arrays: Mapping[str, Any], shapes: Mapping[str, tuple[int | None, ...]]
) -> None:
    """Each array named in ``shapes`` exists with that shape (None: any length)."""
    for key, expected in shapes.items():
        if key not in arrays:
            raise LocbenchError(f"{path}: the {what} has no array {key!r}")
        got = tuple(arrays[key].shape)
        if len(got) != len(expected) or any(
            e is not None and e != g for e, g in zip(expected, got, strict=True)
        ):
            shown = "(" + ", ".join("*" if e is None else str(e) for e in expected) + ")"
            raise LocbenchError(
                f"{path}: array {key!r} of the {what} has shape {got}, expected {shown}"
            )


# --- verified cache entries ----------------------------------------------------------
#
# A cache entry (a fitted model, a learner's feature cache, a rendered scene) is a folder
# whose manifest, written last, lists the sha256 and size of every file in it. An entry
# is trusted only when its files match the manifest, so a damaged or hand-edited entry is
# rebuilt instead of answering wrongly.

CACHE_MANIFEST = "locbench_manifest.json"
_DIGEST_CHUNK = 1 << 20


class DamagedEntry(LocbenchError):
    """A cache entry whose files do not match its manifest, or that is not a folder."""


def file_sha256(path: Path) -> str:
    """The sha256 of a file's bytes (hex), read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(_DIGEST_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def file_digests(directory: Path, manifest: str = CACHE_MANIFEST) -> dict[str, dict[str, Any]]:
    """``{relative POSIX path: {"bytes": size, "sha256": hex}}`` of every file below
    ``directory`` (recursively, sorted), the manifest ``manifest`` itself left out."""
    directory = Path(directory)
    out = {}
    for path in sorted(p for p in directory.rglob("*") if p.is_file() or p.is_symlink()):
        name = path.relative_to(directory).as_posix()
        if name != manifest:
            out[name] = {"bytes": path.stat().st_size, "sha256": file_sha256(path)}
    return out


def _manifest_sha256(record: Mapping[str, Any]) -> str:
    """The sha256 of a manifest's own content (every key but this digest), canonical JSON."""
    body = {k: v for k, v in record.items() if k != "manifest_sha256"}
    return hashlib.sha256(dumps_json(body).encode("utf-8")).hexdigest()


def write_entry_manifest(
    directory: Path,
    meta: Mapping[str, Any],
    manifest: str = CACHE_MANIFEST,
    *,
    key: str | None = None,
) -> dict:
    """Write ``directory/manifest``: ``meta`` plus ``files`` (:func:`file_digests`) and
    ``manifest_sha256``, the digest of the rest, so an edited manifest is caught too.
    ``key`` (the cache key the entry is written for, e.g. the name of the folder it is
    moved to) is recorded as ``key``, so an entry moved to another key's place is caught.

    Call it last, once every other file of the entry is written; returns the record.
    """
    record: dict[str, Any] = {**meta, "files": file_digests(directory, manifest)}
    if key is not None:
        record["key"] = key
    record["manifest_sha256"] = _manifest_sha256(record)
    write_json(Path(directory) / manifest, record)
    return record


def verify_entry(
    directory: Path,
    manifest: str = CACHE_MANIFEST,
    *,
    extra_files: bool = False,
    key: str | None = None,
) -> dict:
    """The manifest of the cache entry ``directory``, once its files are checked against it.

    The manifest's own digest is checked first, then its ``key`` (when ``key`` is given:
    the entry was written for this key), then sizes, before any byte of the files is
    hashed (a truncated file costs one stat).
    With ``extra_files``, files the manifest does not list are allowed (a user's folder);
    otherwise they make the entry damaged too.

    Raises:
        DamagedEntry: ``directory`` is not a folder; the manifest is missing, does not
            parse, lists no files, was edited or was written for another key; a listed file
            is missing or differs in size or sha256; or an unlisted file is present. The
            message is one line.
    """
    directory = Path(directory)
    if directory.is_symlink() or not directory.is_dir():
        raise DamagedEntry(f"{directory}: is not a folder")
    path = directory / manifest
    try:
        record = read_json(path)
    except FileNotFoundError:
        raise DamagedEntry(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DamagedEntry(f"{path}: does not parse ({exc})") from None
    files = record.get("files") if isinstance(record, dict) else None
    if not isinstance(files, dict) or not all(
        isinstance(v, dict) and isinstance(v.get("bytes"), int) and isinstance(v.get("sha256"), str)
        for v in files.values()
    ):
        raise DamagedEntry(f"{path}: not a manifest (no files with bytes and sha256)")
    if record.get("manifest_sha256") != _manifest_sha256(record):
        raise DamagedEntry(f"{path}: its content differs from its manifest_sha256")
    if key is not None and record.get("key") != key:
        held = record.get("key")
        what = f"written for key {held}" if held else "names no key (an older entry)"
        raise DamagedEntry(f"{path}: {what}, not {key}")
    on_disk = {
        p.relative_to(directory).as_posix(): p
        for p in directory.rglob("*")
        if p.is_file() or p.is_symlink()
    }
    on_disk.pop(manifest, None)
    for name, expected in files.items():
        file = on_disk.get(name)
        if file is None or not file.is_file():
            raise DamagedEntry(f"{directory / name}: missing (listed in {manifest})")
        if file.stat().st_size != expected["bytes"]:
            raise DamagedEntry(f"{file}: size differs from {manifest}")
    if not extra_files and (extra := sorted(set(on_disk) - set(files))):
        raise DamagedEntry(f"{directory / extra[0]}: not listed in {manifest}")
    for name, expected in files.items():
        if file_sha256(on_disk[name]) != expected["sha256"]:
            raise DamagedEntry(f"{on_disk[name]}: sha256 differs from {manifest}")
    return record


def remove_entry(path: Path) -> None:
    """Delete a cache entry whatever it is (folder, file, link); absent is fine."""
    path = Path(path)
    if path.is_symlink() or path.is_file():
        path.unlink(missing_ok=True)
    elif path.exists():
        shutil.rmtree(path)


def move_into_place(tmp: Path, target: Path) -> None:
    """Rename the finished folder ``tmp`` to ``target``, replacing what is there (a folder,
    or a file in a folder's place): the old entry is moved aside first and deleted after,
    so ``target`` is at any moment the old entry, absent, or the new one."""
    tmp, target = Path(tmp), Path(target)
    old = None
    if target.exists() or target.is_symlink():
        old = _temp_name(target.parent, target.name, ".old")
        os.replace(target, old)
    try:
        os.replace(tmp, target)
    except OSError:
        if old is not None and not target.exists():
            os.replace(old, target)
            old = None
        raise
    finally:
        if old is not None:
            remove_entry(old)


def metrics_table(records: Iterable[dict]) -> pd.DataFrame:
    """One row per job: job identity, status, then every summary metric."""
    rows = []
    for record in records:
        row = {k: record.get(k) for k in JOB_COLUMNS}
        row.update(record.get("metrics") or {})
        row["units"] = record.get("units") or "m"  # a record written before units: metres
        row["fit_s"] = record.get("fit_s")
        row["localize_s"] = record.get("localize_s")
        row["message"] = record.get("message", "")
        rows.append(row)
    frame = pd.DataFrame(rows)
    if frame.empty:
        return pd.DataFrame(columns=[*METRICS_COLUMNS, "status"])
    # every METRICS_COLUMNS column, nan where no job has it (a run whose jobs all failed)
    first = list(METRICS_COLUMNS)
    # sorted, so a rerun whose records come back from job.json (sorted keys) writes the
    # same file as the run that computed them
    rest = sorted(c for c in frame.columns if c not in first)
    return frame.reindex(columns=first + rest)
