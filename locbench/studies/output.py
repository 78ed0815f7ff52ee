"""The study folder: its tables, plots, README and ``study.json``, written all or nothing.

A study folder holds ``study.json``, ``README.md``, ``index.html`` (linking each
variant's), ``table.md|.tex|.csv``, ``plots/`` and one run folder per variant under
``runs/``, of which the files a verdict rests on are committed so that ``locbench
report <out>`` re-decides the study (:func:`locbench.studies.pipeline.redecide`).
The layout: docs/studies.md.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from locbench import __version__, store
from locbench.aggregate import job_seconds as runner_job_seconds
from locbench.config import thaw
from locbench.machine import machine_info, package_versions, resolve_device
from locbench.records import StudyManifest
from locbench.report import page
from locbench.report.plots import figure_png
from locbench.report.render import REPORT_PAGE
from locbench.runfolder import STUDY_FILE
from locbench.runner import RunResult
from locbench.studies.configuration import StudyContext

PLOTS_DIR = "plots"


def write_study(
    context: StudyContext,
    name: str,
    conf: Mapping[str, Any],
    *,
    started: float,
    readme: str,
    tables: Mapping[str, str],
    plots: Mapping[str, Any],
    variants: Mapping[str, str],
    results: Sequence[RunResult],
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write the study folder's files (all or nothing) and return its README path.

    Args:
        tables: ``{"table.md": text, ...}``.
        plots: ``{"name.png": matplotlib Figure}`` written under ``plots/``.
        variants: ``{label: run folder relative to out}``.
        results: the variants' run results (for the jobs' time and failures).
        extra: more facts for ``study.json`` (e.g. the occluded frames).
    """
    out = Path(context.out)
    manifest = _study_manifest(context, name, conf, started, variants, results, extra)
    with store.Transaction(out) as tx:  # all or nothing, never outside the study folder
        write_study_files(tx, out, readme=readme, tables=tables, plots=plots, manifest=manifest)
    return out / "README.md"


def write_study_files(
    tx: store.Transaction,
    out: Path,
    *,
    readme: str,
    tables: Mapping[str, str],
    plots: Mapping[str, Any],
    manifest: Mapping[str, Any],
) -> None:
    """Stage the study folder's own files in ``tx``: tables, ``plots/*.png``, README.md,
    index.html and ``study.json`` (``manifest``, checked as a :class:`StudyManifest` first)."""
    checked = StudyManifest.from_json(store.json_safe(dict(manifest)), Path(out) / STUDY_FILE)
    for relative, text in tables.items():
        tx.write_text(out / relative, text)
    for relative, figure in plots.items():
        tx.write_bytes(out / PLOTS_DIR / relative, figure_png(figure))
    tx.write_text(out / "README.md", readme)
    tx.write_text(out / REPORT_PAGE, study_page_text(readme, tables, plots, checked.variants))
    tx.write_json(out / STUDY_FILE, checked.to_json())


def study_page_text(
    readme: str, tables: Mapping[str, str], plots: Mapping[str, Any], variants: Mapping[str, str]
) -> str:
    """The study folder's index.html: its table.md, its plots and a relative link to every
    variant's page (``<variant folder>/index.html``)."""
    title = readme.split("\n", 1)[0].lstrip("# ").strip() or "locbench study"
    return page.study_page_html(
        page.StudyPage(
            title,
            tables.get("table.md", ""),
            tuple(page.Plot("", name, f"{PLOTS_DIR}/{name}") for name in plots),
            tuple((label, f"{folder}/{REPORT_PAGE}") for label, folder in variants.items()),
            readme,
        )
    )


def redecided_manifest(recorded: StudyManifest, extra: Mapping[str, Any]) -> dict[str, Any]:
    """``study.json`` of a re-decided study: the recorded one (the configuration, times,
    machine and versions of the run that fitted) with ``extra`` (its findings and facts,
    decided again) in place of the recorded values."""
    return {**recorded.to_json(), **extra}


def _study_manifest(
    context: StudyContext,
    name: str,
    conf: Mapping[str, Any],
    started: float,
    variants: Mapping[str, str],
    results: Sequence[RunResult],
    extra: Mapping[str, Any] | None,
) -> dict[str, Any]:
    manifest = {
        "study": name,
        "locbench_version": __version__,
        "command": context.command,
        "created": datetime.fromtimestamp(started, timezone.utc).isoformat(timespec="seconds"),
        "preset": context.preset,
        "conf": thaw(conf),
        "localizer_options": thaw(context.localizer_options or {}),
        "seeds": list(context.seeds),
        "device": resolve_device(context.device),  # resolved, as in run.json
        "reference": context.reference,
        "variants": dict(variants),
        "machine": machine_info(resolve_device(context.device)),
        "versions": package_versions(),
        "wall_s": time.time() - started,  # this invocation (short when jobs are reused)
        "job_s": job_seconds(results),
        "failed_jobs": failed_notes(results),
        **(extra or {}),
    }
    return manifest


def failed_notes(results: Sequence[RunResult]) -> list[str]:
    """One line per failed job of the study's runs (they count as failures in the tables)."""
    return [
        f"{r['scene']} {r['localizer']} seed {r['seed']}: {r.get('message')}"
        for result in results
        for r in result.failed
    ]


def job_seconds(results: Sequence[RunResult]) -> float:
    """:func:`locbench.aggregate.job_seconds` over every variant of the study."""
    return runner_job_seconds([r for result in results for r in result.records])


def readme_header(
    title: str, description: str, context: StudyContext, results: Sequence[RunResult]
) -> str:
    """The opening lines of a study README: what it is and how to regenerate it (the
    device resolved, as ``study.json`` records it)."""
    command = context.command or "locbench study ..."
    device = resolve_device(context.device)
    return (
        f"# {title}\n\n{description}\n\n"
        f"Regenerate with `{command}` (finished jobs are reused; add `--overwrite` to redo "
        f"them). Preset `{context.preset}`, seeds {', '.join(map(str, context.seeds))}, "
        f"device {device}; the jobs took {job_seconds(results) / 60:.1f} min to fit "
        "and localize (scene rendering not included; a model already in the cache counts "
        "0). Each variant is a run folder under `runs/`; its per-query errors are kept "
        "(each job's `predictions.csv`), so `locbench report` on this folder re-decides the "
        "study from them in seconds, fitting nothing, and renders each variant's own "
        "README, tables and plots; `study.json` records the configuration and versions.\n"
    )
