"""A study's variants, each a comparison into ``<out>/runs/<variant>``, run as one matrix."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from locbench.config import merge
from locbench.runner import RunConfig, Runner, RunResult, run_matrix
from locbench.studies.configuration import StudyContext, options_for
from locbench.studies.scenes import prepare_scenes, scene_root, synthetic_config


def variant_runner(
    context: StudyContext,
    label: str,
    *,
    scenes: Sequence[str],
    localizers: Sequence[str],
    scene_conf: Mapping[str, Any],
    options: Mapping[str, Any] | None = None,
) -> Runner:
    """The comparison of one variant of the study, into ``<out>/runs/<label>``.

    Args:
        label: the variant's folder name (e.g. ``T3``).
        scenes: synthetic scene names ``<world>-<camera>``.
        localizers: localizer names.
        scene_conf: generator options (:class:`SyntheticConfig` fields).
        options: localizer options for this variant, on top of the context's.
    """
    config = synthetic_config(scene_conf)
    root = scene_root(context.workdir, config)
    prepare_scenes(root, scenes, config)
    overrides = merge(
        options_for(context.localizer_options, localizers), options or {}, strict=False
    )
    return Runner(
        RunConfig(
            dataset="synthetic",
            root=root,
            scenes=tuple(scenes),
            localizers=tuple(localizers),
            seeds=context.seeds,
            overrides=overrides,
            device=context.device,
            out=Path(context.out) / "runs" / label,
            workdir=Path(context.workdir),
            overwrite=context.overwrite,
            command=context.command,
            reference=context.reference,
            block=context.block,
        )
    )


def run_variants(context: StudyContext, runners: Sequence[Runner]) -> list[RunResult]:
    """Every variant's jobs as one matrix through the context's executor
    (:func:`~locbench.runner.run_matrix`), then each variant's folder aggregated and its
    report rendered. After a failure the variants where a job finished are aggregated and
    the others left as they were (a new one removed), and the exception goes on.

    Returns:
        Per variant, its folder's records of the jobs it planned, in matrix order.
    """
    from locbench.report import render_report

    matrix = run_matrix(runners, context.executor)
    results = []
    for runner, found in zip(runners, matrix.folders, strict=True):
        results.append(variant_result(runner.run_dir, found.records, runner.job_ids()))
    for result in results:
        render_report(result.run_dir)
    return results


def variant_result(
    run_dir: Path, records: Sequence[Mapping[str, Any]], job_ids: Sequence[str]
) -> RunResult:
    """A variant's result: its folder's ``records`` (job.json records, aggregated) of the
    jobs it planned (``job_ids``, matrix order), in that order; what the later steps read,
    after the study's jobs and when the study is decided again."""
    scored = {r["job_id"]: r for r in records}
    return RunResult(run_dir, [scored[j] for j in job_ids if j in scored])
