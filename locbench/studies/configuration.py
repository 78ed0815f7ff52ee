"""A study's configuration: its scenes' options, presets merged with ``--set``, the context.

A study declares ``default_conf`` (plain data) and ``presets`` (each ``conf``, the
study options, and ``localizers``, localizer options); :func:`resolve_conf` merges
them with the user's ``--set`` values and freezes the result, so a misspelled key is
an error. :class:`StudyContext` is where and how the study runs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from locbench.config import freeze, merge
from locbench.datasets.synthetic import SyntheticConfig
from locbench.errors import ConfigError, LocbenchError

if TYPE_CHECKING:
    from locbench.executors import Executor

SCENE_DEFAULTS: dict[str, Any] = SyntheticConfig().to_dict()
# The studies' scenes: the default worlds and walks at half the image size and about half
# the frames, so that all four studies finish in about 40 minutes on a 2-core CPU (the
# learners' quick preset sees 128-pixel images either way).
STUDY_SCENE: dict[str, Any] = {
    **SCENE_DEFAULTS,
    "width": 320,
    "height": 240,
    "train_frames": 40,
    "test_frames": 25,
}

# The miniature preset (smoke tests, a first look at a new machine): a tiny world,
# a few frames, one training epoch. Its numbers mean nothing; its files are complete.
MINIATURE_SCENE: dict[str, Any] = {
    "width": 64,
    "height": 48,
    "supersample": 1,
    "train_sequences": 2,
    "train_frames": 6,
    "test_sequences": 1,
    "test_frames": 6,
}
MINIATURE_LEARNING: dict[str, Any] = {
    "backbone": {"freeze_until": "all", "cached_crops": 0, "calibration_frames": 8},
    "input": {"resize": 32, "crop": 32},
    "train": {"epochs": 1, "val_fraction": 0.5},
    "inference_batch": 8,
}
MINIATURE_LOCALIZERS: dict[str, Any] = {
    name: MINIATURE_LEARNING for name in ("posenet", "bayesian-posenet", "lstm", "lstm-reg")
}
MINIATURE_LOCALIZERS["bayesian-posenet"] = {**MINIATURE_LEARNING, "mc_samples": 2}


@dataclass(frozen=True)
class StudyContext:
    """Where and how a study runs (the CLI builds it from its options).

    Attributes:
        out: the study folder.
        workdir: the model cache shared with ``locbench compare``.
        device: ``auto``, ``cpu`` or ``cuda``.
        seeds: one job per seed in every variant.
        preset: the study preset's name (recorded).
        localizer_options: ``--set`` values for localizers, ``{"lstm": {...}}`` or
            ``{"key": v}`` for every selected localizer declaring ``key``.
        overwrite: redo finished jobs and refit cached models.
        command: the command line (recorded).
        executor: where the jobs run (:mod:`locbench.executors`; None: this process).
        reference: published numbers to set beside the study's tables (``--reference``,
            a key of :data:`locbench.report.literature.REFERENCES`), or None.
        block: moving-block length (frames) of the paired rule behind the ≈ marks and
            the findings (``--block``; None: the variant folders', else the default).
        recorded: when a study is decided again from its folder
            (:func:`locbench.studies.pipeline.redecide`), its ``study.json``: what a step
            read from the scenes when it ran (e.g. the occluded frames) is read from
            there, since the scenes need not be on disk; None when the study runs.
    """

    out: Path
    workdir: Path
    device: str = "auto"
    seeds: tuple[int, ...] = (0, 1, 2)
    preset: str = "full"
    localizer_options: Mapping[str, Any] | None = None
    overwrite: bool = False
    command: str = ""
    executor: Executor | None = None
    reference: str | None = None
    block: int | str | None = None
    recorded: Mapping[str, Any] | None = None


def resolve_conf(
    default_conf: Mapping[str, Any],
    presets: Mapping[str, Mapping[str, Any]],
    preset: str,
    assignments: Mapping[str, Any],
) -> tuple[Mapping[str, Any], dict[str, Any]]:
    """Split ``--set`` values into the study's options and localizer options.

    Keys the study declares configure the study (``cameras=[fisheye-180]``); any
    other key is a localizer option (``lstm.train.epochs=5``), checked by the
    runner. A preset holds ``conf`` (study options) and ``localizers``.

    Returns:
        (frozen study configuration, localizer options).
    """
    if preset not in presets:
        known = ", ".join(presets)
        raise ConfigError(f"option --preset: unknown study preset {preset!r} (known: {known})")
    chosen = presets[preset]
    study_user = {k: v for k, v in assignments.items() if k in default_conf}
    localizer_user = {k: v for k, v in assignments.items() if k not in default_conf}
    conf = merge(merge(default_conf, chosen.get("conf", {})), study_user, where="--set ")
    return freeze(conf), merge(chosen.get("localizers", {}), localizer_user, strict=False)


def options_for(localizer_options: Mapping[str, Any] | None, names: Sequence[str]) -> dict:
    """The localizer options that concern a variant running ``names``: the shared keys and
    the sections of those localizers (a section for an installed localizer the variant does
    not run is left out, so one ``--set lstm.window=4`` can serve a whole study)."""
    from locbench.localizer import list_localizers

    known = {name for name, _, _ in list_localizers()} | set(names)
    options = dict(localizer_options or {})
    return {k: v for k, v in options.items() if k not in known or k in names}


def check_names(option: str, values: Sequence[str], known: Sequence[str]) -> None:
    """Raise a one-line error for a value of ``option`` outside ``known``, or repeated."""
    for value in values:
        if value not in known:
            raise ConfigError(
                f"option --set {option}: unknown value {value!r} (known: {', '.join(known)})"
            )
    if not values:
        raise ConfigError(f"option --set {option}: needs at least one value")
    check_unique(option, values)


def check_localizers(values: Sequence[str]) -> None:
    """Raise a one-line error naming the ``localizers`` option for an empty list, a
    localizer that does not load (a registered name or a ``package.module:Class``
    path) or one listed twice."""
    from locbench.localizer import load_localizer_class

    if not values:  # an empty selection is a mistake, never every installed localizer
        raise ConfigError("option --set localizers: needs at least one value")
    for value in values:
        try:
            load_localizer_class(value)
        except LocbenchError as exc:
            raise ConfigError(f"option --set localizers: {exc}") from None
    check_unique("localizers", values)


def check_unique(option: str, values: Sequence[Any]) -> None:
    """Raise a one-line error when list option ``option`` holds a value twice (a study
    runs each value once: a second copy would only repeat the first's jobs)."""
    seen: list[Any] = []
    for value in values:
        if value in seen:
            raise ConfigError(f"option --set {option}: {value!r} is listed twice")
        seen.append(value)


def sweep_values(
    conf: Mapping[str, Any], option: str, kind: type[int] | type[float], minimum: float
) -> list[Any]:
    """The values of a study's swept list option ``option``: finite numbers of ``kind``
    (an ``int`` option takes whole numbers only), each at least ``minimum``, each once,
    at least one; else a one-line error naming the option."""
    values = conf[option]
    what = "whole numbers" if kind is int else "numbers"
    need = f"option --set {option}: needs a list of {what} >= {minimum:g}, each once"
    if not isinstance(values, Sequence) or isinstance(values, str) or not values:
        raise ConfigError(f"{need}, got {values!r}")
    out = []
    for value in values:
        number = value if isinstance(value, int | float) and not isinstance(value, bool) else None
        if number is None or not math.isfinite(number) or number < minimum:
            raise ConfigError(f"{need}, got {value!r}")
        if kind is int and number != int(number):
            raise ConfigError(f"{need}, got {value!r}")
        out.append(kind(number))
    check_unique(option, out)
    return out


WINDOWINGS = {"sliding": "sliding windows", "blocks": "blocks of T frames"}


def test_windowings(conf: Mapping[str, Any]) -> list[str]:
    """A study's ``test_windows`` option: the LSTMs' test windowings, in order, once each;
    the first is the one its findings are stated for."""
    windowings = list(dict.fromkeys(conf["test_windows"]))
    if not windowings or set(windowings) - set(WINDOWINGS):
        raise ConfigError(f"option --set test_windows: a list of {' and/or '.join(WINDOWINGS)}")
    return windowings
