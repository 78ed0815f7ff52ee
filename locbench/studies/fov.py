"""``locbench study fov``: field of view against accuracy (the paper's Tables 3 and 4).

Every localizer is trained and tested on each world seen through each lens along
identical walks, so only the optics differ; one table per world (cameras as
rows, an Average row, localizers as columns) in the paper's layout.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from locbench import run_statistics
from locbench.datasets.synthetic import CAMERAS, WORLDS, scene_name
from locbench.report import literature, tables
from locbench.report.plots import localizer_color
from locbench.runfolder import RunFiles, load_run, read_metrics, run_block, run_query_errors
from locbench.runner import RunResult
from locbench.studies import formatting, output, pipeline
from locbench.studies.configuration import (
    MINIATURE_LOCALIZERS,
    MINIATURE_SCENE,
    STUDY_SCENE,
    StudyContext,
    check_localizers,
    check_names,
)
from locbench.studies.findings import (
    PAIRED_RULE,
    compare_cells,
    decide,
    family_note,
    seed_medians,
    verdict,
)
from locbench.studies.scenes import scene_names

name = "fov"
description = (
    "the paper's Tables 3 and 4: {urban-canyon, indoor} x {perspective-90, fisheye-130, "
    "fisheye-180}, one table per world"
)
default_conf: dict[str, Any] = {
    "worlds": list(WORLDS),
    "cameras": list(CAMERAS),
    "localizers": ["posenet", "lstm", "lstm-reg", "scr", "sfm-sift", "retrieval"],
    "scene": STUDY_SCENE,
}
presets: dict[str, dict[str, Any]] = {
    "full": {},
    "miniature": {
        "conf": {
            "cameras": ["perspective-90", "fisheye-180"],
            "localizers": ["posenet", "lstm-reg", "retrieval"],
            "scene": MINIATURE_SCENE,
        },
        "localizers": MINIATURE_LOCALIZERS,
    },
}

# `study fov --reference paper` sets the paper's Tables 3 and 4 beside the measured cells.
has_published_numbers = True

CAMERA_LABELS = {
    "perspective-90": "Perspective 90°",
    "fisheye-130": "Fisheye 130°",
    "fisheye-180": "Fisheye 180°",
}


def camera_label(camera: str) -> str:
    return CAMERA_LABELS.get(camera, camera)


def world_table(
    metrics: pd.DataFrame,
    world: str,
    conf: Mapping[str, Any],
    seeds: Sequence[int],
    reference: str | None = None,
    errors: run_statistics.CellErrors | None = None,
    block: run_statistics.Block = run_statistics.DEFAULT_BLOCK,
) -> tuple[run_statistics.Summary, pd.DataFrame, list[str]]:
    """The paper table of one world: cameras as rows (then Average), localizers as columns,
    ≈ marked by the paired rule from the cells' per-query ``errors``.

    With ``reference`` the published columns of that world (the paper's Table 3 for
    the urban canyon, Table 4 indoors, matched by world and lens) sit next to their
    measured twins; the columns keep the order of ``localizers`` when the user set
    it, else the paper's. Returns the cells (their ``job_set`` in the table's order), the
    table and the README legend of the published columns (empty without them).
    """
    scenes = tuple(scene_names([world], conf["cameras"]))
    job_set = run_statistics.JobSet("synthetic", scenes, tuple(conf["localizers"]), tuple(seeds))
    published = literature.published("synthetic", scenes, reference) if reference else []
    given = list(conf["localizers"]) != list(default_conf["localizers"])
    if not given:
        job_set = run_statistics.JobSet(
            job_set.dataset, scenes, tables.paper_order(job_set.localizers), job_set.seeds
        )
    summary = run_statistics.summarize(metrics, job_set, errors, block=block)
    table = tables.paper_table(summary, published=published, order_given=given)
    labels = {scene_name(world, c): camera_label(c) for c in conf["cameras"]}
    table["Scene"] = [labels.get(s, s) for s in table["Scene"]]
    first = world == conf["worlds"][0]
    legend = (
        tables.published_legend(published, job_set, reference, intro=first) if reference else []
    )
    return summary, table.rename(columns={"Scene": "Camera"}), legend


def findings(run_dir: Path, conf: Mapping[str, Any]) -> list[str]:
    """Per world and localizer: the camera with the lowest median and its margin over the
    runner-up and, when a fisheye lens has it, over the perspective lens (the paper's
    question), each judged by the paired rule (:func:`compare_cells`), all of them one
    family (:func:`locbench.studies.findings.decide`); a camera is called best, or a
    fisheye said to help, only when the family separates it."""
    metrics = read_metrics(run_dir)
    perspective = "perspective-90"
    # per (world, localizer): a line without comparisons, or (ranked, medians, compared)
    stated: list[tuple[str, str, Any]] = []
    for world in conf["worlds"]:
        for localizer in conf["localizers"]:
            medians = {
                camera: float(np.mean(seed_medians(metrics, localizer, scene_name(world, camera))))
                for camera in conf["cameras"]
            }
            ranked = sorted(conf["cameras"], key=medians.__getitem__)
            if len(ranked) < 2:
                continue
            if not np.isfinite(medians[ranked[0]]):
                stated.append((world, localizer, "no camera localized most queries"))
                continue
            others = [ranked[1]]
            if ranked[0] != perspective and perspective in ranked[2:]:
                others.append(perspective)
            best_cell = (localizer, scene_name(world, ranked[0]))
            compared = [
                (other, compare_cells(run_dir, best_cell, (localizer, scene_name(world, other))))
                for other in others
            ]
            stated.append((world, localizer, (ranked, medians, compared)))
    family = [c for *_, item in stated if not isinstance(item, str) for _, c in item[2]]
    decided = iter(decide(family))
    lines = []
    for world, localizer, item in stated:
        if isinstance(item, str):
            lines.append(f"{world}, {localizer}: {item}")
            continue
        ranked, medians, compared = item
        parts, apart = [], []
        for other, found in compared:
            finding = next(decided)
            apart.append(finding.separated)
            parts.append(
                f"{found.median_b_m - found.median_a_m:.3g} m below {camera_label(other)} "
                f"({found.median_b_m:.3g} m), {verdict(finding)}"
            )
        best = camera_label(ranked[0])
        head = f"best {best}" if apart[0] else f"no camera separated; lowest median with {best}"
        if len(compared) > 1:
            helps = "helps" if apart[1] else "is not shown to help"
            head += f"; the fisheye lens {helps} against Perspective 90°"
        lines.append(
            f"{world}, {localizer}: {head} ({medians[ranked[0]]:.3g} m), " + "; ".join(parts)
        )
    return lines


FAMILY = family_note(
    "per world and localizer, the camera with the lowest median against the runner-up, "
    "and against Perspective 90° too when a fisheye lens has the lowest median and "
    "Perspective 90° is not the runner-up; how many is data-dependent, each verdict says"
)


def error_figure(metrics: pd.DataFrame, conf: Mapping[str, Any]) -> Figure:
    """Median translation error per camera, one panel per world, one bar per localizer."""
    worlds, cameras, localizers = conf["worlds"], conf["cameras"], conf["localizers"]
    figure = Figure(figsize=(5 * len(worlds), 3.6))
    width = 0.8 / max(len(localizers), 1)
    for w, world in enumerate(worlds):
        ax = figure.add_subplot(1, len(worlds), w + 1)
        x = np.arange(len(cameras))
        for i, localizer in enumerate(localizers):
            values = [
                np.mean(seed_medians(metrics, localizer, scene_name(world, c))) for c in cameras
            ]
            heights = [v if np.isfinite(v) else np.nan for v in values]
            ax.bar(x + (i - (len(localizers) - 1) / 2) * width, heights, width,
                   label=localizer, color=localizer_color(i))  # fmt: skip
        ax.set_xticks(x, [camera_label(c) for c in cameras])
        ax.set_yscale("log")
        ax.set_ylabel("median translation error (m)")
        ax.set_title(world)
        ax.grid(axis="y", alpha=0.3, which="both")
    figure.axes[0].legend(fontsize=7)
    figure.tight_layout()
    return figure


def check(conf: Mapping[str, Any]) -> None:
    """Known worlds and cameras, each once; localizers that load, each once."""
    check_names("worlds", conf["worlds"], WORLDS)
    check_names("cameras", conf["cameras"], CAMERAS)
    check_localizers(conf["localizers"])


def variants(conf: Mapping[str, Any]) -> pipeline.Variants:
    """One variant, ``all``: every world through every lens."""
    scenes = tuple(scene_names(conf["worlds"], conf["cameras"]))
    return pipeline.Variants((pipeline.Variant("all", scenes, tuple(conf["localizers"])),))


@dataclass(frozen=True)
class Lenses:
    """What the variant folder holds: ``run``, the one variant (``all``), loaded."""

    conf: Mapping[str, Any]
    context: StudyContext
    results: tuple[RunResult, ...]
    run: RunFiles


def measure(conf: Mapping[str, Any], context: StudyContext, results: Sequence[RunResult]) -> Lenses:
    """The one variant's run folder."""
    (result,) = results
    return Lenses(conf, context, tuple(results), load_run(result.run_dir))


def make_tables(m: Lenses) -> pipeline.Tables:
    """One paper table per world (with ``--reference``, the published columns beside the
    measured ones) and the errors per camera."""
    conf, context, run = m.conf, m.context, m.run
    metrics, block = run.metrics, run_block(run)
    md, tex, csv, legends = [], [], [], []
    for world in conf["worlds"]:
        scenes = tuple(scene_names([world], conf["cameras"]))
        errors = run_query_errors(
            run,
            run_statistics.JobSet("synthetic", scenes, tuple(conf["localizers"]), context.seeds),
        )
        cells, table, legend = world_table(
            metrics, world, conf, context.seeds, context.reference, errors, block
        )
        job_set, summary = cells.job_set, cells.to_frame()
        caption = f"{world}: " + tables.table_caption(job_set, block=block, summary=cells)
        if context.reference:
            published = literature.published("synthetic", job_set.scenes, context.reference)
            note = tables.published_note("synthetic", job_set.scenes, published, context.reference)
            caption += f" {note}"
            md.append(f"### {world}\n\n{formatting.markdown_table(table)}\n{note}\n")
            rows = tables.published_rows(published, job_set)
            summary = pd.concat([summary.assign(source=""), rows], ignore_index=True)
            legends += [f"### {world}\n", *legend]
        else:
            md.append(f"### {world}\n\n{formatting.markdown_table(table)}")
        tex.append(formatting.latex_table(table, caption, f"tab:fov-{world}"))
        csv.append(summary)
    return pipeline.Tables(
        {
            "table.md": "\n".join(md),
            "table.tex": "\n".join(tex),
            "table.csv": pd.concat(csv).to_csv(index=False, lineterminator="\n"),
        },
        {"errors_by_camera.png": error_figure(metrics, conf)},
        legend=tuple(legends),
    )


def make_findings(m: Lenses) -> list[str]:
    """:func:`findings` of the one variant."""
    return findings(m.run.run_dir, m.conf)


def make_readme(m: Lenses, tables: pipeline.Tables, found: list[str]) -> str:
    """The study's README: the tables, the published numbers' sources, the findings."""
    return "\n".join(
        [
            output.readme_header(
                "Study: field of view",
                f"{description[0].upper()}{description[1:]}.",
                m.context,
                m.results,
            ),
            "## Tables\n",
            tables.files["table.md"],
            formatting.cell_note(m.context.seeds) + "\n",
            *(["## Published numbers\n", *tables.legend] if tables.legend else []),
            "## Findings\n",
            "Which camera gives each localizer its lowest median translation error, and "
            "whether its margin over the runner-up (and over the perspective lens when a "
            f"fisheye has it) is separated. {PAIRED_RULE} {FAMILY}\n",
            *[f"- {line}" for line in found],
            "",
            *[f"- failed: {line}" for line in output.failed_notes(m.results)],
            "\n![median translation error per camera](plots/errors_by_camera.png)\n",
        ]
    )


steps = pipeline.Pipeline(check, variants, measure, make_tables, make_findings, make_readme)
