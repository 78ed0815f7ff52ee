"""The run folder's records, typed: ``job.json``, ``run.json`` and ``study.json``.

Each record is a frozen dataclass that both reads and writes its file: ``from_json``
checks every field it knows (type and range) and keeps the fields it does not know as
``extra``, so a record round-trips unchanged; ``to_json`` is what is written. A record
that is not JSON, not an object, or has a missing, mistyped or out-of-range field is a
:class:`DamagedRecord`: one line naming the file and the field, exit code 1 (a damaged
run, not a user's option).
"""

from __future__ import annotations

import json
import math
import types
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path, PurePosixPath
from typing import Annotated, Any, TypeVar, Union, get_args, get_origin, get_type_hints

from locbench import __version__
from locbench.config import digest, thaw
from locbench.errors import LocbenchError

JOB_STATUSES = ("done", "failed")


class DamagedRecord(LocbenchError):
    """A run-folder record that does not parse or holds a bad field (exit code 1)."""

    exit_code = 1


def restore_non_finite(value: Any) -> Any:
    """Parsed JSON with the strings ``"inf"``, ``"-inf"``, ``"nan"`` as floats again (the
    inverse of :func:`locbench.store.json_safe`)."""
    if value in ("inf", "-inf", "nan"):
        return float(value)
    if isinstance(value, dict):
        return {k: restore_non_finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [restore_non_finite(v) for v in value]
    return value


# -- field checks: each returns the value (possibly normalized) or raises ValueError -----


def _str(value: Any) -> str:
    if not isinstance(value, str):
        raise ValueError("expected a string")
    return value


def _int(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError("expected an integer")
    return value


def _non_negative_int(value: Any) -> int:
    if _int(value) < 0:
        raise ValueError("expected a non-negative integer")
    return value


def _positive_int(value: Any) -> int:
    if _int(value) < 1:
        raise ValueError("expected a positive integer")
    return value


def _block(value: Any) -> int | str:
    """A block option: a positive number of frames, or ``auto`` (chosen from the data)."""
    return value if value == "auto" else _positive_int(value)


def _seconds(value: Any) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError("expected a number of seconds")
    if not (math.isfinite(value) and value >= 0):
        raise ValueError("expected a finite, non-negative number of seconds")
    return value


def _bool(value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValueError("expected true or false")
    return value


def _object(value: Any) -> dict:
    if not isinstance(value, dict):
        raise ValueError("expected a JSON object")
    return value


def _list_of(check: Callable[[Any], Any]) -> Callable[[Any], list]:
    def run(value: Any) -> list:
        if not isinstance(value, list):
            raise ValueError("expected a list")
        for i, item in enumerate(value):
            try:
                check(item)
            except ValueError as exc:
                raise ValueError(f"item {i + 1}: {exc}") from None
        return value

    return run


def _map_of(check: Callable[[Any], Any]) -> Callable[[Any], dict]:
    def run(value: Any) -> dict:
        for key, item in _object(value).items():
            try:
                check(item)
            except ValueError as exc:
                raise ValueError(f"entry {key!r}: {exc}") from None
        return value

    return run


def _threshold(value: Any) -> list:
    if not isinstance(value, list) or len(value) != 2:
        raise ValueError("expected [metres, degrees]")
    for number in value:
        if isinstance(number, bool) or not isinstance(number, int | float):
            raise ValueError("expected [metres, degrees]")
        if not (math.isfinite(number) and number > 0):
            raise ValueError("expected positive finite [metres, degrees]")
    return value


def _units(value: Any) -> str:
    if value not in ("m", "u"):
        raise ValueError("expected m (metres) or u (model units)")
    return value


def _scale(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError("expected a number")
    if not (math.isfinite(value) and value > 0):
        raise ValueError("expected a positive finite number")
    return value


def _command(value: Any) -> str | list:
    if isinstance(value, list):
        return _list_of(_str)(value)
    return _str(value)


def _status(value: Any) -> str:
    if value not in JOB_STATUSES:
        raise ValueError(f"expected one of {', '.join(JOB_STATUSES)}")
    return value


def variant_path(value: Any) -> str:
    """A study variant's folder: a relative POSIX path below the study, without ``..``."""
    text = _str(value)
    path = PurePosixPath(text)
    if not text or path.is_absolute() or "\\" in text or ".." in path.parts or text != str(path):
        raise ValueError("expected a folder below the study (relative, without '..')")
    if str(path) == ".":
        raise ValueError("expected a folder below the study, not the study itself")
    return text


# -- checks from declared types -----------------------------------------------------------

# A field's check comes from its type: str, int, bool, a JSON object (``dict[str, Any]``),
# ``list[T]``, ``dict[str, T]``, ``T | None``; a narrower value (a range, a set of words)
# names its check with ``Annotated[T, check]``.
_PLAIN: dict[Any, Callable[[Any], Any]] = {str: _str, int: _int, bool: _bool}


def _optional(check: Callable[[Any], Any]) -> Callable[[Any], Any]:
    return lambda value: None if value is None else check(value)


def _checker(hint: Any) -> Callable[[Any], Any]:
    """The check of a record field declared as ``hint`` (see above)."""
    origin, args = get_origin(hint), get_args(hint)
    if origin is Annotated:
        return args[1]
    if origin in (Union, types.UnionType):
        (inner, *more) = [a for a in args if a is not type(None)]
        if more or len(args) != 2:
            raise TypeError(f"{hint}: a union other than T | None needs Annotated[..., check]")
        return _optional(_checker(inner))
    if origin is list:
        return _list_of(_checker(args[0]))
    if origin in (dict, Mapping):
        return _object if args[1] is Any else _map_of(_checker(args[1]))
    return _PLAIN[hint]


R = TypeVar("R", bound=type)


def _checked_by_type(cls: R) -> R:
    """Give a record dataclass its ``CHECKS`` (name -> (check, required)) from its fields'
    types; a field without a default is required."""
    hints = get_type_hints(cls, include_extras=True)
    cls.CHECKS = {
        f.name: (_checker(hints[f.name]), f.default is MISSING)
        for f in fields(cls)
        if f.name != "extra"
    }
    return cls


# -- the records -------------------------------------------------------------------------


def _check(cls, data: Any, path: Path | str) -> dict[str, Any]:
    """The known fields of ``data`` checked against ``cls.CHECKS``; the unknown in extra."""
    if not isinstance(data, dict):
        raise DamagedRecord(f"{path}: not a {cls.WHAT} (a JSON object)")
    values: dict[str, Any] = {}
    for name, (check, required) in cls.CHECKS.items():
        if name not in data:
            if required:
                raise DamagedRecord(f"{path}: field {name!r} is missing")
            continue
        try:
            values[name] = check(data[name])
        except ValueError as exc:
            raise DamagedRecord(
                f"{path}: field {name!r}: {exc}, got {_shown(data[name])}"
            ) from None
    values["extra"] = {k: v for k, v in data.items() if k not in cls.CHECKS}
    return values


def _shown(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, float) else repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


class _Record:
    # name -> (check, required), from the fields' types (:func:`_checked_by_type`)
    CHECKS: dict[str, tuple[Callable[[Any], Any], bool]] = {}
    WHAT = "record"

    @classmethod
    def from_json(cls, data: Any, path: Path | str = "<record>"):
        """The record of parsed JSON ``data`` (``path`` names it in errors).

        Raises:
            DamagedRecord: not an object, or a field missing, mistyped or out of range.
        """
        return cls(**_check(cls, data, path))

    @classmethod
    def read(cls, path: Path):
        """The record in the file ``path`` (non-finite floats restored:
        :func:`restore_non_finite`).

        Raises:
            DamagedRecord: the file does not parse or is not a valid record.
            OSError: it cannot be read.
        """
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except (ValueError, UnicodeDecodeError) as exc:
            raise DamagedRecord(f"{path}: not valid JSON ({_first_line(exc)})") from None
        return cls.from_json(restore_non_finite(data), path)

    def to_json(self) -> dict[str, Any]:
        """The record as written: its known fields that are set, then the extra ones."""
        out = dict(self.extra)  # type: ignore[attr-defined]
        for f in fields(self):  # type: ignore[arg-type]
            if f.name == "extra":
                continue
            value = getattr(self, f.name)
            if value is not _UNSET:
                out[f.name] = value
        return out


def _first_line(exc: BaseException) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


class _Unset:
    def __repr__(self) -> str:
        return "UNSET"


_UNSET: Any = _Unset()  # a field the file does not have (written back as absent)


def job_id(dataset: str, scene: str, localizer: str, seed: int) -> str:
    """The job's folder name under ``<run>/jobs``: one name per (dataset, scene, localizer,
    seed). A localizer name that is not a safe file name (``a/b``, ``my method``) is
    written safely and suffixed with a digest of the name itself, so two names never share
    a folder (``a/b`` and ``a_b``); a safe name is kept as it is."""
    safe = "".join(
        ch if ch.isascii() and (ch.isalnum() or ch in "-_.") else "_" for ch in localizer
    )
    if safe != localizer or safe in ("", ".", ".."):
        safe = f"{safe}-{digest('localizer', localizer, length=8)}"
    return f"{dataset}__{scene}__{safe}__seed{seed}"


@_checked_by_type
@dataclass(frozen=True)
class JobRecord(_Record):
    """``jobs/<job_id>/job.json``: one finished (``done``) or ``failed`` job.

    Attributes:
        dataset, scene, localizer: what the job measured (localizer: its column name).
        seed: the job's seed.
        status: ``done`` or ``failed``.
        job_id: the job's folder name.
        spec: what loaded the localizer (entry point, ``module:Class``, ``results file``).
        identity: the localizer's identity (:func:`locbench.jobs.class_identity` or
            :func:`locbench.jobs.results_identity`);
            absent in records written before it was kept.
        key: the digest of everything the result depends on.
        queries: rows of ``predictions.csv``; predictions_sha256: its digest.
        fit_s, localize_s: seconds.
        runtime_info: the localizer's facts (a JSON object).
        conf: the resolved configuration; preset: the preset, or None.
        message: the failure's message ("" when done).
        units: ``m`` (errors in metres) or ``u`` (model units: a non-metric scene);
            metres_per_unit: the factor its poses were multiplied by before scoring.
            Both absent in records written before scenes had units (metres).
        extra: every other field, as written.
    """

    dataset: str
    scene: str
    localizer: str
    seed: int
    status: Annotated[str, _status]
    job_id: str = _UNSET
    spec: str = _UNSET
    identity: str = _UNSET
    key: str = _UNSET
    queries: Annotated[int, _non_negative_int] = _UNSET
    predictions_sha256: str = _UNSET
    fit_s: Annotated[float | None, _seconds] = _UNSET
    localize_s: Annotated[float | None, _seconds] = _UNSET
    runtime_info: dict[str, Any] = _UNSET
    conf: dict[str, Any] = _UNSET
    preset: str | None = _UNSET
    message: str = _UNSET
    units: Annotated[str, _units] = _UNSET
    metres_per_unit: Annotated[float, _scale] = _UNSET
    extra: Mapping[str, Any] = field(default_factory=dict)

    WHAT = "job record"

    @classmethod
    def new(
        cls,
        *,
        job_id: str,
        dataset: str,
        scene: str,
        localizer: str,
        seed: int,
        spec: str,
        preset: str | None,
        conf: Mapping[str, Any],
        status: str,
        message: str,
        identity: str = "",
        device: str | None = None,
        fit_s: float = 0.0,
        localize_s: float = 0.0,
        **facts: Any,
    ) -> JobRecord:
        """The record a job writes (:func:`locbench.jobs.execute` and
        :func:`locbench.evaluate.evaluate` alike); :func:`locbench.store.write_job` adds
        ``queries`` and ``predictions_sha256`` and checks every field.

        Args:
            conf: the resolved configuration (written as plain JSON).
            identity: the localizer's identity ("": not recorded).
            device: where the job ran (None: not recorded, as for a results file).
            facts: further fields in the order given: ``key``, ``runtime_info``, the
                scene's facts (:func:`locbench.jobs.scene_facts`), a fit's
                (``fit_cached``, ``model_dir``), ``source``, ``finished``, ...
        """
        data: dict[str, Any] = {
            "job_id": job_id,
            "dataset": dataset,
            "scene": scene,
            "localizer": localizer,
            "seed": seed,
            "spec": spec,
            "preset": preset,
            "conf": thaw(conf),
            **({"identity": identity} if identity else {}),
            **({"device": device} if device is not None else {}),
            "locbench_version": __version__,
            "fit_s": fit_s,
            "localize_s": localize_s,
            **facts,
            "status": status,
            "message": message,
        }
        known = {f.name for f in fields(cls)} - {"extra"}
        return cls(
            **{k: v for k, v in data.items() if k in known},
            extra={k: v for k, v in data.items() if k not in known},
        )


@_checked_by_type
@dataclass(frozen=True)
class RunManifest(_Record):
    """``run.json``: what a run folder holds (every field optional: a run made through the
    API, or before a field was kept, lacks some).

    Attributes:
        jobs: job folder names in matrix order.
        thresholds: extra recall thresholds, ``[metres, degrees]`` each (positive).
        bootstrap_block: the ≈ rule's block length in frames (positive), or ``auto``:
            chosen from the data per comparison.
        scored_on: scene -> what its jobs are scored on (``fingerprint``,
            ``ground_truth``, ``root``): one ground truth per table.
        units, metres_per_unit: scene -> ``m`` or ``u`` and its scale (its jobs').
        extra: every other field, as written.
    """

    dataset: str = _UNSET
    root: str = _UNSET
    command: Annotated[str | list[str], _command] = _UNSET
    history: list[dict[str, Any]] = _UNSET
    created: str = _UNSET
    updated: str = _UNSET
    scenes: list[str] = _UNSET
    seeds: list[int] = _UNSET
    jobs: list[str] = _UNSET
    localizers: dict[str, dict[str, Any]] = _UNSET
    thresholds: list[Annotated[list[float], _threshold]] = _UNSET
    bootstrap_block: Annotated[int | str, _block] = _UNSET
    notes: list[str] = _UNSET
    ground_truth: dict[str, str] = _UNSET
    ground_truth_files: dict[str, str] = _UNSET
    dropped_frames: dict[str, dict[str, list[str]]] = _UNSET
    units: dict[str, Annotated[str, _units]] = _UNSET
    metres_per_unit: dict[str, Annotated[float, _scale]] = _UNSET
    unusable_jobs: list[dict[str, Any]] = _UNSET
    scored_on: dict[str, dict[str, Any]] = _UNSET
    preset: str | None = _UNSET
    device: str | None = _UNSET
    reference: str | None = _UNSET
    machine: dict[str, Any] | None = _UNSET
    versions: dict[str, Any] | None = _UNSET
    wall_s: Annotated[float | None, _seconds] = _UNSET
    job_s: Annotated[float | None, _seconds] = _UNSET
    finished: bool = _UNSET
    locbench_version: str = _UNSET
    extra: Mapping[str, Any] = field(default_factory=dict)

    WHAT = "run manifest"


@_checked_by_type
@dataclass(frozen=True, kw_only=True)  # keyword-only: the required variants come second
class StudyManifest(_Record):
    """``study.json``: a study folder.

    Attributes:
        study: the study's name.
        variants: label -> its run folder, a relative path below the study folder.
        command: the command that wrote it.
        extra: every other field, as written.
    """

    study: str = _UNSET
    variants: dict[str, Annotated[str, variant_path]]
    command: Annotated[str | list[str], _command] = _UNSET
    seeds: list[int] = _UNSET
    failed_jobs: list[str] = _UNSET
    extra: Mapping[str, Any] = field(default_factory=dict)

    WHAT = "study manifest"
