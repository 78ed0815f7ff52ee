"""The one driver of every study: its declared steps run in order.

A study module declares ``name``, ``description``, ``default_conf`` and ``presets``
(plain data, see :mod:`locbench.studies.configuration`) and its steps as a
:class:`Pipeline`::

    check(conf)                           the options the frozen merge cannot check
    variants(conf) -> Variants            what to run: one run folder per variant
    (run)                                 every variant's jobs as one matrix
                                          (:mod:`locbench.studies.running`)
    measure(conf, context, results) -> M  what the variant folders hold, read once
    tables(M) -> Tables                   the study's tables and plots
    findings(M) -> [line]                 what the paired rule separates, in words
    readme(M, tables, findings) -> text   the study's README
    facts(M) -> {key: value}              more for ``study.json`` (optional)
    (write)                               the study folder (:mod:`locbench.studies.output`)

Each variant is a complete run folder ``<out>/runs/<label>`` (finished jobs are reused,
so an interrupted study resumes); the tables are written from those folders' files.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

from matplotlib.figure import Figure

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


def run(name: str, pipeline: Pipeline[Any], conf: Mapping[str, Any], context: StudyContext) -> Path:
    """Run study ``name``'s steps in order and write its folder; returns its README path.

    Args:
        conf: the study's frozen configuration (:func:`configuration.resolve_conf`);
            its ``scene`` holds the generator options of every variant's scenes.
    """
    started = time.time()
    pipeline.check(conf)
    plan = pipeline.variants(conf)
    results = run_variants(context, plan, conf["scene"])
    measured = pipeline.measure(conf, context, results)
    tables = pipeline.tables(measured)
    found = pipeline.findings(measured)
    readme = pipeline.readme(measured, tables, found)
    facts = pipeline.facts(measured) if pipeline.facts is not None else {}
    return output.write_study(
        context,
        name,
        conf,
        started=started,
        readme=readme,
        tables=tables.files,
        plots=tables.plots,
        results=results,
        variants=plan.folders,
        extra={"findings": found, **facts},
    )
