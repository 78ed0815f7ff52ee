"""Render a run folder's report from its saved files alone.

Reads ``run.json``, ``metrics.csv`` and the job folders (through
:mod:`locbench.runfolder`) and writes the tables, plots, ``README.md`` and
``index.html`` (the results page, :mod:`locbench.report.page`) through a
:class:`locbench.store.Transaction`; the same saved files always give byte-identical
outputs. The files it writes: docs/run-folders.md, "The layout".
"""

from __future__ import annotations

import dataclasses
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from locbench import run_statistics, store
from locbench.metrics import DEFAULT_THRESHOLDS, METRES
from locbench.report import literature, page, plots, tables
from locbench.report.readme import PlotLink, TableSection, readme_text
from locbench.run_statistics import ordered_unique
from locbench.runfolder import (
    Predictions,
    RunFiles,
    load_run,
    prediction_centres,
    run_block,
    run_query_errors,
    scene_jobs,
)

_PLOTS_DIR = "plots"
# The page a finished command points the user to (a study folder has one too).
REPORT_PAGE = "index.html"
README_PAGE = "README.md"
TABLE_FILES = {
    "table.md": "the paper table (Markdown)",
    "table.tex": "the paper table (LaTeX, booktabs)",
    "table.csv": (
        "the paper table's numbers (one row per scene or Average and localizer; with "
        "`--reference paper` also one row per published number, status `published`, "
        "localizer `<method> (published)`, with a `source` column)"
    ),
    "details.md": "the wide table: localized fraction, intervals, recall, time (Markdown)",
    "details.tex": "the wide table (LaTeX, booktabs)",
    "details.csv": "the wide table's numbers",
}
_PLOT_PREFIXES = ("errors_", "trajectory_")


def localizers_given(manifest: Mapping[str, Any]) -> bool:
    """Whether the run's localizer order is one the user chose: its command names
    ``--localizers``, or no command was recorded (a run made through the API)."""
    command = manifest.get("command")
    if not command:
        return True
    try:
        words = shlex.split(command) if isinstance(command, str) else [str(w) for w in command]
    except ValueError:
        return True
    return any(w == "--localizers" or w.startswith("--localizers=") for w in words)


def run_job_sets(run: RunFiles) -> list[run_statistics.JobSet]:
    """The run's job sets, localizers in matrix order (``run.json``'s ``jobs`` list) when
    the user gave ``--localizers``, else in the paper's order (:func:`tables.paper_order`)."""
    order = [str(record.get("localizer")) for _, record in run.jobs if record.get("localizer")]
    sets = run_statistics.job_sets(run.metrics, run.manifest, localizer_order=order)
    if localizers_given(run.manifest):
        return sets
    return [dataclasses.replace(s, localizers=tables.paper_order(s.localizers)) for s in sets]


def _label(job_set: run_statistics.JobSet) -> str:
    return f"tab:locbench-{job_set.dataset}"


@dataclass(frozen=True)
class PaperTable:
    """One job set's paper table, with what the run's reference adds.

    Attributes:
        summary: the cells of :func:`locbench.run_statistics.summarize` as a frame, plus
            the published rows when a reference is set (the table.csv rows).
        table: the formatted table (published columns next to their measured twins).
        caption: what the cells mean.
        note: the short "Published numbers" note, empty without a reference.
        legend: the published columns' sources, ground truths and notes, Markdown
            lines for the run's README (empty without published columns).
        cells: the measured cells behind ``summary`` (their differences to the best feed
            the wide table).
    """

    summary: pd.DataFrame
    table: pd.DataFrame
    caption: str
    note: str
    legend: tuple[str, ...] = ()
    cells: run_statistics.Summary | None = None

    @property
    def footnote(self) -> str:
        """Caption and note, as printed under the Markdown table."""
        return f"{self.caption}\n\n{self.note}" if self.note else self.caption


def run_paper_table(
    run: RunFiles, job_set: run_statistics.JobSet, predictions: Predictions | None = None
) -> PaperTable:
    """The paper table of a job set; the manifest's ``reference`` says whether published
    numbers are set beside the measured ones (absent in older runs: no reference). The ≈
    marks come from the jobs' predictions (read through ``predictions`` when given)."""
    block = run_block(run)
    errors = run_query_errors(run, job_set, predictions)
    cells = run_statistics.summarize(run.metrics, job_set, errors, block=block)
    summary = cells.to_frame()
    caption = tables.table_caption(job_set, run.manifest.get("ground_truth"), block, cells)
    reference = run.manifest.get("reference")
    given = localizers_given(run.manifest)
    if reference is None:
        table = tables.paper_table(cells, order_given=given)
        return PaperTable(summary, table, caption, "", cells=cells)
    if reference not in literature.REFERENCES:
        known = ", ".join(literature.REFERENCES)
        note = (
            f"Published numbers: reference {reference!r} is not bundled with this locbench "
            f"(known: {known}); no published columns."
        )
        table = tables.paper_table(cells, order_given=given)
        return PaperTable(summary, table, caption, note, cells=cells)
    published = literature.published(job_set.dataset, job_set.scenes, reference)
    table = tables.paper_table(cells, published=published, order_given=given)
    note = tables.published_note(job_set.dataset, job_set.scenes, published, reference)
    legend = tuple(tables.published_legend(published, job_set, reference))
    if published:
        rows = tables.published_rows(published, job_set)
        summary = pd.concat([summary.assign(source=""), rows], ignore_index=True)
    return PaperTable(summary, table, caption, note, legend, cells)


def format_markdown_table(run_dir: Path, tx: store.Transaction | None = None) -> str:
    """The paper table(s) of a run as Markdown, each under its dataset's name: what a
    command prints at the end. The captions (about 1,000 characters of method text) are
    left to the files (table.md, table.tex, README.md), so the table stays in sight."""
    run = load_run(run_dir, tx)
    return "\n".join(
        _printed(job_set, tables.to_markdown(run_paper_table(run, job_set).table))
        for job_set in run_job_sets(run)
    )


def _printed(job_set: run_statistics.JobSet, markdown: str) -> str:
    """One job set's part of :func:`format_markdown_table`."""
    return f"{job_set.dataset}\n\n{markdown}\n"


def run_thresholds(run: RunFiles) -> tuple[run_statistics.Threshold, ...]:
    """The recall thresholds the run is scored with: the defaults and run.json's."""
    return run_statistics.recall_thresholds(run.manifest.get("thresholds") or ())


def _scene_jobs(
    run: RunFiles, job_set: run_statistics.JobSet, scene: str
) -> list[tuple[str, str, int, str]]:
    """(localizer, job_id, seed, colour) of the scene's finished jobs, in column then seed order."""
    column = {name: i for i, name in enumerate(job_set.localizers)}
    return [
        (name, job_id, seed, plots.localizer_color(column[name]))
        for name, job_id, seed in scene_jobs(run, job_set, scene)
    ]


def _scene_plots(
    run: RunFiles,
    job_set: run_statistics.JobSet,
    scene: str,
    predictions: Predictions,
    thresholds: Sequence[tuple[float, float]],
) -> list[tuple[PlotLink, bytes]]:
    jobs = [
        (name, job_id, seed, colour, frame)
        for name, job_id, seed, colour in _scene_jobs(run, job_set, scene)
        if (frame := predictions.get(job_id)) is not None
    ]
    if not jobs:
        return []
    section = f"{job_set.dataset} / {scene}"
    stem = f"{page.slug(job_set.dataset)}_{page.slug(scene)}"
    out = []
    unit = job_set.unit(scene)
    if unit != METRES:  # the default recalls are metres: not for a scene in model units
        thresholds = [t for t in thresholds if tuple(t) not in DEFAULT_THRESHOLDS]
    # Centres are stored in the scene's own units; a scaled scene is drawn in metres.
    scale = float((run.manifest.get("metres_per_unit") or {}).get(scene, 1.0))

    curves = []
    for name, colour in dict.fromkeys((j[0], j[3]) for j in jobs):
        frames = [j[4] for j in jobs if j[0] == name]
        # Rotation failures are stored as the 180° sentinel; as inf they are never
        # "within" any error, like translation failures.
        rotations = [np.where(f["localized"], f["rotation_error_deg"], np.inf) for f in frames]
        translations = [np.where(f["localized"], f["translation_error_m"], np.inf) for f in frames]
        curves.append(plots.ErrorCurves(name, translations, rotations, colour))
    figure = plots.error_cdf_figure(
        f"{section}: error CDFs over all queries", curves, thresholds=thresholds, unit=unit
    )
    out.append(
        (
            PlotLink(section, f"{section}: error CDFs", f"{_PLOTS_DIR}/errors_{stem}.png"),
            plots.figure_png(figure),
        )
    )

    # Every job of a scene has the same test frames: the first one's ground truth serves.
    reference = jobs[0][4]
    view = plots.top_view(scale * prediction_centres(reference, "gt_"))
    first_seed = {}
    for name, _, seed, colour, frame in jobs:
        first_seed.setdefault(name, (seed, colour, frame))
    several_seeds = len(job_set.seeds) > 1
    for sequence in dict.fromkeys(reference["sequence"]):
        truth = reference[reference["sequence"] == sequence]
        estimates = []
        for name, (seed, colour, frame) in first_seed.items():
            rows = frame[frame["sequence"] == sequence].set_index("frame")
            rows = rows.reindex(truth["frame"])  # align by frame name; absent -> NaN
            centres = scale * prediction_centres(rows)
            centres[~rows["localized"].fillna(False).to_numpy(dtype=bool)] = np.nan
            label = f"{name} (seed {seed})" if several_seeds else name
            estimates.append(plots.TrajectoryEstimate(label, centres, colour))
        figure = plots.trajectory_figure(
            f"{section} / {sequence}: top view, ground truth in grey",
            scale * prediction_centres(truth, "gt_"),
            estimates,
            view,
            unit=unit,
        )
        caption = f"{section} / {sequence}: trajectories"
        path = f"{_PLOTS_DIR}/trajectory_{stem}_{page.slug(sequence)}.png"
        out.append((PlotLink(section, caption, path), plots.figure_png(figure)))
    return out


def _failed_jobs(metrics: pd.DataFrame) -> list[dict[str, Any]]:
    if metrics.empty or "status" not in metrics.columns:
        return []
    failed = metrics[metrics["status"] == "failed"]
    columns = ["dataset", "scene", "localizer", "seed", "message"]
    return [{c: row.get(c, "") for c in columns} for row in failed.to_dict("records")]


@dataclass(frozen=True)
class Rendered:
    """What :func:`render_and_format` did: the ``written`` paths, in writing order, and
    the ``table`` text :func:`format_markdown_table` gives."""

    written: list[Path]
    table: str


def render_report(run_dir: Path, tx: store.Transaction | None = None) -> list[Path]:
    """Write every table, plot, the README.md and index.html of a run into its folder.

    Args:
        run_dir: the run folder.
        tx: the transaction to write through (and read its staged files); None: one of
            its own, so that a failure (a full disk) leaves the folder as it was.
    Returns:
        The written paths, in writing order.
    Raises:
        LocbenchError: the folder is not a run folder, or a path to write resolves
            outside it (a ``plots`` link to another folder).
    """
    return render_and_format(run_dir, tx).written


def render_and_format(run_dir: Path, tx: store.Transaction | None = None) -> Rendered:
    """:func:`render_report`, with the text of :func:`format_markdown_table` from the same
    tables (the paired bootstraps behind their marks are made once, not twice)."""
    if tx is None:
        with store.Transaction(run_dir) as own:
            return render_and_format(run_dir, own)
    run = load_run(run_dir, tx)
    run_dir = run.run_dir
    written: list[Path] = []

    def write(relative: str, data: str | bytes) -> None:
        path = run_dir / relative
        tx.write_bytes(path, data if isinstance(data, bytes) else data.encode("utf-8"))
        written.append(path)

    sets = run_job_sets(run)
    sections, summaries, details_frames, md, tex, details_md, details_tex = (
        [],
        [],
        [],
        [],
        [],
        [],
        [],
    )
    predictions = Predictions(run)
    printed = []
    paper_tables: list[tuple[pd.DataFrame, str, str, tuple[str, ...]]] = []
    for job_set in sets:
        paper = run_paper_table(run, job_set, predictions)
        printed.append(_printed(job_set, tables.to_markdown(paper.table)))
        details = run_statistics.details(run.metrics, job_set, run_thresholds(run), paper.cells)
        summaries.append(paper.summary)
        paper_tables.append(
            (paper.table, tables.short_caption(job_set), paper.footnote, paper.legend)
        )
        details_frames.append(details.to_frame())
        wide = tables.format_details(details)
        wide_caption = tables.details_caption(job_set, paper.cells)
        section = TableSection(
            job_set.dataset,
            tables.to_markdown(paper.table),
            paper.footnote,
            tables.to_markdown(wide),
            wide_caption,
            paper.legend,
        )
        sections.append(section)
        heading = f"## {job_set.dataset}\n\n" if len(sets) > 1 else ""
        md.append(f"{heading}{section.table_md}\n{paper.footnote}\n")
        details_md.append(f"{heading}{section.details_md}\n{wide_caption}\n")
        tex_caption = f"{paper.caption} {paper.note}" if paper.note else paper.caption
        tex.append(tables.to_latex(paper.table, caption=tex_caption, label=_label(job_set)))
        details_tex.append(
            tables.to_latex(wide, caption=wide_caption, label=f"{_label(job_set)}-details")
        )
    write("table.md", "\n".join(md))
    write("table.tex", "\n".join(tex))
    write("table.csv", _csv(tables.summary_to_csv_frame(summaries)))
    write("details.md", "\n".join(details_md))
    write("details.tex", "\n".join(details_tex))
    write("details.csv", _csv(tables.summary_to_csv_frame(details_frames)))

    thresholds = [t.pair() for t in run_thresholds(run)]
    links = []
    for job_set in sets:
        for scene in job_set.scenes:
            for link, png in _scene_plots(run, job_set, scene, predictions, thresholds):
                write(link.path, png)
                links.append(link)
    _remove_stale_plots(tx, run_dir / _PLOTS_DIR, set(written))

    readme = readme_text(
        run.manifest,
        sections,
        links,
        _failed_jobs(run.metrics),
        files=TABLE_FILES,
        localizer_order=ordered_unique(*(js.localizers for js in sets)),
    )
    write(README_PAGE, readme)
    title = readme.split("\n", 1)[0].lstrip("# ").strip()
    html_sections = [
        page.PaperSection(
            s.title,
            _html_table(table),
            short,
            "\n\n".join([footnote, *legend]),
        )
        for s, (table, short, footnote, legend) in zip(sections, paper_tables, strict=True)
    ]
    results_page = page.RunPage(
        title,
        tuple(html_sections),
        jobs_table(run.metrics),
        tuple(page.Plot(link.section, link.caption, link.path) for link in links),
        tuple(_page_jobs(run, sets, predictions, tx)),
    )
    write(REPORT_PAGE, page.run_page_html(results_page))
    return Rendered(written, "\n".join(printed))


def _html_table(table: pd.DataFrame) -> page.HtmlTable:
    """A formatted table (cells are text) for the page."""
    rows = tuple(tuple(str(v) for v in row) for row in table.itertuples(index=False))
    return page.HtmlTable(tuple(str(c) for c in table.columns), rows)


def jobs_table(metrics: pd.DataFrame) -> page.HtmlTable:
    """metrics.csv as the page's jobs table: every row and column in file order; numbers
    as :func:`locbench.report.page.number` shows them, each cell keeping its full value
    as its sort key."""
    columns = tuple(str(c) for c in metrics.columns)
    rows, values = [], []
    for record in metrics.itertuples(index=False):
        cells, keys = [], []
        for value in record:
            if isinstance(value, str):
                cells.append(value)
                keys.append(None)
            else:
                number = float(value)
                cells.append(page.number(number))
                keys.append(repr(number) if np.isfinite(number) else page.number(number) or "nan")
        rows.append(tuple(cells))
        values.append(tuple(keys))
    return page.HtmlTable(columns, tuple(rows), tuple(values))


def _page_jobs(
    run: RunFiles,
    sets: Sequence[run_statistics.JobSet],
    predictions: Predictions,
    tx: store.Transaction,
) -> list[page.JobFrames]:
    """Every finished job's frames for the CDFs and the frame browser, in table order."""
    out = []
    for job_set in sets:
        several_seeds = len(job_set.seeds) > 1
        for scene in job_set.scenes:
            unit = job_set.unit(scene)
            thumbs: list[str] | None = None  # a scene's jobs share its test frames
            for name, job_id, seed, colour in _scene_jobs(run, job_set, scene):
                frame = predictions.get(job_id)
                if frame is None:
                    continue
                localized = frame["localized"].to_numpy(dtype=bool)
                names = tuple(frame["frame"].astype(str))
                if thumbs is None or len(thumbs) != len(names):
                    paths = [
                        store.thumbnail_path(job_set.dataset, scene, i) for i in range(len(names))
                    ]
                    thumbs = [p if tx.is_file(run.run_dir / p) else "" for p in paths]
                out.append(
                    page.JobFrames(
                        job_id=job_id,
                        label=f"{name} (seed {seed})" if several_seeds else name,
                        section=f"{job_set.dataset} / {scene}",
                        localizer=name,
                        colour=colour,
                        unit=unit,
                        names=names,
                        translation=np.where(
                            localized, frame["translation_error_m"].to_numpy(float), np.inf
                        ),
                        rotation=np.where(
                            localized, frame["rotation_error_deg"].to_numpy(float), np.inf
                        ),
                        gt_centre=prediction_centres(frame, "gt_"),
                        est_centre=np.where(localized[:, None], prediction_centres(frame), np.nan),
                        thumbnails=tuple(thumbs),
                    )
                )
    return out


def _csv(frame: pd.DataFrame) -> str:
    """Full-precision CSV text; inf/nan as ``inf`` / ``nan`` (as metrics.csv writes them)."""
    return frame.to_csv(index=False, float_format="%.17g", lineterminator="\n", na_rep="nan")


def _remove_stale_plots(tx: store.Transaction, directory: Path, keep: set[Path]) -> None:
    """Drop plots of an earlier render that this one did not write (e.g. a renamed scene)."""
    for name in tx.listdir(directory):
        path = directory / name
        if name.startswith(_PLOT_PREFIXES) and name.endswith(".png") and path not in keep:
            tx.delete(path)
