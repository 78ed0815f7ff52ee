"""The one driver of every study: its declared steps run in order.

A study module declares ``name``, ``description``, ``default_conf``, ``presets`` and its
steps as a :class:`Pipeline` (check, variants, measure, tables, findings, readme,
facts). :func:`run` runs the variants' jobs, then :func:`decide`; :func:`redecide`
(``locbench report STUDY``) decides a study again from its recorded per-query errors,
fitting nothing. The steps in full: docs/studies.md, "How a study is built".
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, Generic, TypeVar

from matplotlib.figure import Figure

from locbench import store
from locbench.config import freeze
from locbench.errors import LocbenchError
from locbench.records import DamagedRecord, StudyManifest
from locbench.runner import RunResult
from locbench.studies import output, running
from locbench.studies.configuration import StudyContext

log = logging.getLogger(__name__)
Measured = TypeVar("Measured")


@dataclass(frozen=True)
class Variant:
    """One run folder of a study, ``<out>/runs/<label>``.

    Attributes:
        label: the folder's name (e.g. ``T3``).
        scenes: synthetic scene names ``<world>-<camera>``.
        localizers: localizer names.
        options: localizer options for this variant, on top of the context's.
    """

    label: str
    scenes: tuple[str, ...]
    localizers: tuple[str, ...]
    options: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class Variants:
    """What a study runs, in order.

    Attributes:
        variants: the run folders.
        sweep: the swept parameter's name (logged), when the variants are one
            localizer option swept on one scene with the same localizers.
    """

    variants: tuple[Variant, ...]
    sweep: str | None = None

    @property
    def folders(self) -> dict[str, str]:
        """``{label: folder relative to the study}``, for ``study.json``."""
        return {v.label: f"runs/{v.label}" for v in self.variants}


@dataclass(frozen=True)
class Tables:
    """A study's tables and plots.

    Attributes:
        files: ``{"table.md": text, "table.tex": text, "table.csv": text}``.
        plots: ``{"name.png": matplotlib Figure}``, written under ``plots/``.
        legend: README lines that explain the tables (the published columns' sources).
    """

    files: Mapping[str, str]
    plots: Mapping[str, Figure]
    legend: tuple[str, ...] = ()


@dataclass(frozen=True)
class Pipeline(Generic[Measured]):
    """A study's steps (see the module's docstring); ``Measured`` is what ``measure``
    reads from the variant folders and the later steps take."""

    check: Callable[[Mapping[str, Any]], None]
    variants: Callable[[Mapping[str, Any]], Variants]
    measure: Callable[[Mapping[str, Any], StudyContext, Sequence[RunResult]], Measured]
    tables: Callable[[Measured], Tables]
    findings: Callable[[Measured], list[str]]
    readme: Callable[[Measured, Tables, list[str]], str]
    facts: Callable[[Measured], Mapping[str, Any]] | None = None

    def plan(self, conf: Mapping[str, Any]) -> Variants:
        """``check`` then ``variants``: what a study with ``conf`` runs (or ran)."""
        self.check(conf)
        return self.variants(conf)


def run_variants(
    context: StudyContext, plan: Variants, scene_conf: Mapping[str, Any]
) -> list[RunResult]:
    """Every variant of ``plan`` on the scenes of ``scene_conf`` (generator options), as
    one matrix; the results in the plan's order."""
    if plan.sweep is not None:
        labels = [v.label for v in plan.variants]
        log.info("%s: %d variants, %s", plan.sweep, len(labels), ", ".join(labels))
    runners = [
        running.variant_runner(
            context,
            v.label,
            scenes=v.scenes,
            localizers=v.localizers,
            scene_conf=scene_conf,
            options=v.options,
        )
        for v in plan.variants
    ]
    return running.run_variants(context, runners)


@dataclass(frozen=True)
class Decision:
    """What a study decides from its variants' files: everything but ``study.json``'s
    record of the run.

    Attributes:
        readme: the README's text.
        tables: the tables and plots.
        findings: the findings, in the README's words.
        facts: more for ``study.json`` (the ``facts`` step's).
    """

    readme: str
    tables: Tables
    findings: list[str]
    facts: Mapping[str, Any] = field(default_factory=dict)

    @property
    def extra(self) -> dict[str, Any]:
        """The fields of ``study.json`` that the decision writes."""
        return {"findings": list(self.findings), **self.facts}

    @property
    def files(self) -> dict[str, Any]:
        """The study folder's own files, as :mod:`locbench.studies.output` writes them
        (``readme``, ``tables``, ``plots``)."""
        return {"readme": self.readme, "tables": self.tables.files, "plots": self.tables.plots}


def decide(
    pipeline: Pipeline[Any],
    conf: Mapping[str, Any],
    context: StudyContext,
    results: Sequence[RunResult],
) -> Decision:
    """The steps after the jobs: measure, tables, findings, readme, facts, from the variant
    folders of ``results`` (aggregated); the one path of :func:`run` and :func:`redecide`."""
    measured = pipeline.measure(conf, context, results)
    tables = pipeline.tables(measured)
    found = pipeline.findings(measured)
    readme = pipeline.readme(measured, tables, found)
    facts = pipeline.facts(measured) if pipeline.facts is not None else {}
    # the block option its variants were decided with (each run.json's), for study.json
    from locbench.aggregate import read_manifest
    from locbench.runfolder import manifest_block

    blocks = list(dict.fromkeys(manifest_block(read_manifest(r.run_dir)) for r in results))
    facts = {"bootstrap_block": blocks[0] if len(blocks) == 1 else blocks, **facts}
    return Decision(readme, tables, found, dict(facts))


def run(name: str, pipeline: Pipeline[Any], conf: Mapping[str, Any], context: StudyContext) -> Path:
    """Run study ``name``'s steps in order and write its folder; returns its README path.

    Args:
        conf: the study's frozen configuration (:func:`configuration.resolve_conf`);
            its ``scene`` holds the generator options of every variant's scenes.
    """
    started = time.time()
    plan = pipeline.plan(conf)
    results = run_variants(context, plan, conf["scene"])
    decided = decide(pipeline, conf, context, results)
    return output.write_study(
        context, name, conf, started=started, results=results, variants=plan.folders,
        extra=decided.extra, **decided.files,
    )  # fmt: skip


@dataclass(frozen=True)
class Redecided:
    """A re-decided study folder.

    Attributes:
        readme: its README path.
        findings: the findings, decided again.
        variants: how many variant run folders were re-aggregated.
        jobs: how many jobs' per-query errors they hold.
    """

    readme: Path
    findings: list[str]
    variants: int
    jobs: int


def redecide(
    study_dir: Path,
    *,
    block: int | str | None = None,
    thresholds: Sequence[tuple[float, float]] | None = None,
) -> Redecided:
    """Decide a finished study again from the files it keeps, fitting nothing.

    Each variant is re-scored from its jobs' ``predictions.csv``
    (:func:`locbench.aggregate.aggregate`) and its report rendered, then the study's
    :func:`decide` runs on them and its README, tables, plots and ``study.json``'s
    findings and facts are rewritten; ``study.json`` keeps the configuration, times,
    machine and versions of the run that fitted. Neither the scenes nor the models are
    read: a fresh clone of the committed files is enough. The variants are re-decided
    in a scratch copy and everything is written into the study folder in one
    transaction, so a failure leaves the folder as it was.

    Args:
        study_dir: the study folder (its ``study.json``).
        block: moving-block length (frames) of the paired rule (``--block``; None:
            each variant's recorded one).
        thresholds: extra recall thresholds for the variants' reports (None: theirs).

    Raises:
        LocbenchError: the folder's data are incomplete (a variant or a job's record or
            predictions missing or not matching): one line naming what is missing.
        DamagedRecord: ``study.json`` or a record does not parse.
    """
    from locbench.runfolder import read_study_variants

    study_dir = Path(study_dir)
    with store.Transaction(study_dir) as tx:  # the study's lock from here to the commit
        if not tx.is_file(study_dir / output.STUDY_FILE):  # (takes the study's lock)
            raise LocbenchError(f"{study_dir}: not a study folder (no {output.STUDY_FILE})")
        recorded, _ = read_study_variants(study_dir)  # each inside the study, a run folder
        study, conf = recorded_conf(study_dir, recorded)
        plan = study.steps.plan(conf)
        context = recorded_context(study_dir, recorded)
        check_complete(study_dir, recorded, plan, context.seeds)
        # The steps read the variant folders from disk, not through a transaction: they
        # read re-scored copies, which this transaction then moves in with the study files.
        with tempfile.TemporaryDirectory(prefix="locbench-redecide-") as scratch:
            runs = [(study_dir / "runs" / v.label, Path(scratch) / "runs" / v.label, v)
                    for v in plan.variants]  # fmt: skip
            results = [
                _rescored(run_dir, copy, planned_jobs(variant, context.seeds), thresholds, block)
                for run_dir, copy, variant in runs
            ]
            decided = decide(study.steps, conf, context, results)
            for run_dir, copy, _ in runs:
                _stage_variant(tx, copy, run_dir)
            manifest = output.redecided_manifest(recorded, decided.extra)
            output.write_study_files(tx, study_dir, manifest=manifest, **decided.files)
    return Redecided(
        study_dir / "README.md",
        decided.findings,
        len(plan.variants),
        sum(len(r.records) for r in results),
    )


def recorded_conf(study_dir: Path, recorded: StudyManifest) -> tuple[ModuleType, Mapping[str, Any]]:
    """The study module and frozen configuration that a study's ``study.json`` records.

    Raises:
        LocbenchError: it names an unknown study.
        DamagedRecord: its ``conf`` is not that study's options.
    """
    from locbench.studies import load_study

    path = Path(study_dir) / output.STUDY_FILE
    try:
        study = load_study(str(recorded.study))
    except LocbenchError as exc:
        raise LocbenchError(f"{path}: {exc}") from None
    conf = recorded.extra.get("conf")
    if not isinstance(conf, Mapping) or set(conf) != set(study.default_conf):
        raise DamagedRecord(
            f"{path}: conf: not the {study.name} study's options "
            f"({', '.join(sorted(study.default_conf))})"
        )
    return study, freeze(conf)


def _rescored(
    run_dir: Path,
    copy: Path,
    job_ids: Sequence[str],
    thresholds: Sequence[tuple[float, float]] | None,
    block: int | str | None,
) -> RunResult:
    """A variant's folder ``run_dir`` copied to ``copy``, re-scored from its predictions and
    its report rendered there; its result as the study command makes it
    (:func:`running.variant_result`)."""
    from locbench.aggregate import aggregate
    from locbench.report import render_report

    _copy_variant(run_dir, copy)
    found = aggregate(copy, thresholds=thresholds, block=block)
    if found.unusable:  # check_complete read them: changed since
        raise LocbenchError(f"{run_dir.parent.parent}: {found.unusable[0][1]}")
    render_report(copy)
    return running.variant_result(copy, found.records, job_ids)


def recorded_context(study_dir: Path, recorded: StudyManifest) -> StudyContext:
    """The :class:`StudyContext` that a study's ``study.json`` records (its seeds, preset,
    device, options, command), for deciding it again from the folder ``study_dir``."""
    extra = recorded.extra
    return StudyContext(
        out=Path(study_dir),
        workdir=store.default_cache_dir(),  # read by no step when re-deciding
        device=str(extra.get("device") or "cpu"),
        seeds=tuple(int(s) for s in recorded.seeds or ()),
        preset=str(extra.get("preset") or "full"),
        localizer_options=freeze(extra.get("localizer_options") or {}),
        command=str(recorded.command or ""),
        reference=extra.get("reference"),
        recorded=recorded.to_json(),
    )


def planned_jobs(variant: Variant, seeds: Sequence[int]) -> list[str]:
    """The job ids of a variant, in matrix order (as :meth:`locbench.runner.Runner.job_ids`;
    a study's scenes are synthetic)."""
    from locbench.jobs import matrix_job_ids

    return list(matrix_job_ids("synthetic", variant.scenes, variant.localizers, seeds))


def check_complete(
    study_dir: Path, recorded: StudyManifest, plan: Variants, seeds: Sequence[int]
) -> None:
    """Every file a re-decision reads is there: the variants of ``study.json`` are the ones
    of the study's configuration (each a run folder:
    :func:`locbench.runfolder.read_study_variants`), each planned job has its
    ``job.json``, each finished one its ``predictions.csv``, matching the record.

    Raises:
        LocbenchError: one line naming the missing files (the first few and how many).
    """
    path = Path(study_dir) / output.STUDY_FILE
    if dict(recorded.variants or {}) != plan.folders:
        recorded_folders = dict(sorted((recorded.variants or {}).items()))
        raise LocbenchError(
            f"{path}: variants {recorded_folders} are not the ones its configuration "
            f"gives ({dict(sorted(plan.folders.items()))})"
        )
    missing: list[str] = []
    for variant in plan.variants:
        run_dir = Path(study_dir) / "runs" / variant.label
        for job in planned_jobs(variant, seeds):
            directory = store.job_dir(run_dir, job)
            relative = f"runs/{variant.label}/{directory.relative_to(run_dir)}"
            record = store.read_job(directory)
            if record is None:
                missing.append(f"{relative}/{store.JOB_FILE}")
            elif record.get("status", "done") == "done":
                try:
                    store.load_predictions(directory, record)
                except store.UnusableJob as exc:
                    missing.append(f"{relative}/{store.PREDICTIONS_FILE} ({_reason(exc)})")
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        command = recorded.command or f"locbench study {recorded.study} --out {study_dir}"
        raise LocbenchError(
            f"{study_dir}: the study's per-query data are incomplete, so it cannot be decided "
            f"again without fitting: {'; '.join(missing[:3])}{more} (rerun `{command}` to "
            "redo them)"
        )


def _reason(exc: Exception) -> str:
    """An :class:`~locbench.store.UnusableJob`'s reason without the path it starts with."""
    text = str(exc)
    return text.split(": ", 1)[1] if ": " in text else text


_NOT_COPIED = (store.LOCK_FILE, store.JOB_LOCKS_DIR)


def _copied(name: str) -> bool:
    return name not in _NOT_COPIED and not name.startswith(f".{store.STAGE_PREFIX}.")


def _copy_variant(source: Path, target: Path) -> None:
    """A variant's run folder copied for re-deciding (its locks and any staging left out)."""
    shutil.copytree(
        source,
        target,
        ignore=lambda _, names: [n for n in names if not _copied(n)],
    )


def _files(folder: Path) -> set[Path]:
    """The files below ``folder`` that a re-decision may replace (locks left out)."""
    return {
        p.relative_to(folder)
        for p in Path(folder).rglob("*")
        if p.is_file() and all(_copied(part) for part in p.relative_to(folder).parts)
    }


def _stage_variant(tx: store.Transaction, copy: Path, run_dir: Path) -> None:
    """Stage in ``tx`` the re-decided copy of a variant over its folder ``run_dir``: each
    file written (the same bytes are skipped), each file the copy no longer has deleted."""
    written = _files(copy)
    for relative in sorted(written):
        tx.write_bytes(run_dir / relative, (copy / relative).read_bytes())
    for relative in sorted(_files(run_dir) - written):
        tx.delete(run_dir / relative)
