"""Tables in the paper's layout, from the metrics DataFrame (``metrics.csv``). No I/O.

The numbers come from :mod:`locbench.run_statistics`; this module only formats them:
:func:`paper_table` and :func:`format_details` (Markdown / LaTeX), in the column order
of :func:`column_order`, with published numbers (:mod:`locbench.report.literature`)
beside their measured twin. The numeric tables (CSV) are
:meth:`locbench.run_statistics.Summary.to_frame` and
:meth:`locbench.run_statistics.Details.to_frame`. What a cell and a mark mean:
docs/methods/metrics.md, "The tables".
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence

import pandas as pd

from locbench.metrics import DEFAULT_THRESHOLDS, METRES, MODEL_UNITS, threshold_text
from locbench.report import literature
from locbench.report.literature import Published
from locbench.run_statistics import (
    AUTO,
    AVERAGE,
    BEST,
    CELL_COLUMNS,
    DEFAULT_BLOCK,
    WITHIN_NOISE,
    Block,
    Cell,
    DetailRow,
    Details,
    JobSet,
    Summary,
    Threshold,
    mean_over_scenes,
    ordered_unique,
)

MISSING_CELL = "—"
FAILED_CELL = "failed"
PUBLISHED_STATUS = "published"

SUMMARY_COLUMNS = CELL_COLUMNS  # table.csv's columns (published rows add ``source``)


# --- formatting -----------------------------------------------------------------------------

_LATEX_SPECIALS = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "°": r"$^\circ$",
    "±": r"$\pm$",
    "—": "---",
    "≤": r"$\leq$",
    "<": r"$<$",  # text-mode < is an inverted ! in LaTeX's default font encoding
    ">": r"$>$",
    "≈": r"$\approx$",
    "δ": r"$\delta$",
    "|": r"\textbar{}",  # text-mode | is an em dash in LaTeX's default font encoding
    "\n": " ",
}
_LATEX_RE = re.compile("|".join(re.escape(key) for key in _LATEX_SPECIALS))


def _latex_cell(text: str) -> str:
    """A formatted cell in LaTeX: Markdown bold (the best cell) becomes ``\\textbf``."""
    text = str(text)
    if len(text) > 4 and text.startswith("**") and text.endswith("**"):
        return r"\textbf{" + latex_escape(text[2:-2]) + "}"
    return latex_escape(text)


def latex_escape(text: str) -> str:
    """Escape text for LaTeX, in one pass (so ``\\`` does not re-escape what it produced)."""
    return _LATEX_RE.sub(lambda match: _LATEX_SPECIALS[match.group(0)], str(text))


def format_percent(fraction: float, decimals: int = 0) -> str:
    """A fraction as a percentage rounded *down*: 342/343 shows 99%, never 100%."""
    scale = 10**decimals
    value = math.floor(fraction * 100 * scale + 1e-9) / scale
    return f"{value:.{decimals}f}%"


def _number(value: float, std: float, unit: str, digits: int) -> str:
    if not math.isfinite(value):
        return "inf"
    if 0 < abs(value) < 0.095:  # centimetre-level results keep a significant digit
        digits += 1
    spread = f"±{std:.{digits}f}" if math.isfinite(std) else ""
    return f"{value:.{digits}f}{spread}{unit}"


def _markers(cell: Cell | DetailRow) -> str:
    out = ""
    if cell.scenes_done < cell.scenes:
        out += f" [{cell.scenes_done}/{cell.scenes} scenes]"
    if cell.seeds > 1 and cell.seeds_done < cell.seeds:
        out += f" [{cell.seeds_done}/{cell.seeds} seeds]"
    return out


def format_cell(cell: Cell, *, digits: int = 2) -> str:
    """One paper-table cell (a :class:`~locbench.run_statistics.Cell`).

    ``1.42m, 6.20°``; ``1.42m, 6.20° (97%)`` when not every query was localized;
    ``1.42u, 6.20°`` for a scene in model units (:attr:`Cell.units`);
    ``1.42±0.05m, 6.20±0.30°`` across seeds; ``inf (12%)`` when the median
    itself is a failure; ``failed`` / ``—`` for a failed / missing job.
    Fewer successful seeds or scenes than planned are marked, e.g. ``[1/2 seeds]``.
    The row's best cell is set in Markdown bold (``**…**``), one within noise of it
    gets a leading ``≈ `` (:func:`to_latex` turns both into LaTeX).
    """
    if cell.status == "missing":
        return MISSING_CELL
    if cell.status == "failed":
        return FAILED_CELL
    t, r = float(cell.median_translation_m), float(cell.median_rotation_deg)
    if math.isfinite(t):
        text = (
            f"{_number(t, float(cell.median_translation_std_m), cell.units, digits)}, "
            f"{_number(r, float(cell.median_rotation_std_deg), '°', digits)}"
        )
    else:  # more than half the queries failed: the rotation median is the 180° sentinel
        text = "inf"
    fraction = float(cell.localized_fraction)
    if math.isfinite(fraction) and fraction < 1:
        text += f" ({format_percent(fraction)})"
    text += _markers(cell)
    if cell.mark == BEST:
        return f"**{text}**"
    return f"≈ {text}" if cell.mark == WITHIN_NOISE else text


def localizer_rank(name: str) -> int:
    """Column rank of a localizer in the paper's order: 2D-3D matching (``sfm-sift``),
    PoseNet, Bayesian PoseNet, LSTM, LSTM-Reg, then any other localizer, then image
    retrieval and the mean-pose floor."""
    if name in literature.PAPER_ORDER:
        return literature.PAPER_ORDER.index(name)
    if name in literature.TRAILING_ORDER:
        return len(literature.PAPER_ORDER) + 1 + literature.TRAILING_ORDER.index(name)
    return len(literature.PAPER_ORDER)


def paper_order(localizers: Sequence[str]) -> tuple[str, ...]:
    """Localizers in the paper's column order (:func:`localizer_rank`; ties keep their order)."""
    return tuple(sorted(localizers, key=localizer_rank))


def column_order(
    localizers: Sequence[str], published: Sequence[Published], *, order_given: bool = True
) -> list[str]:
    """Measured and published column names in display order.

    Each published column follows its measured twin (``Published.twin``). With
    ``order_given`` (``--localizers``) the measured columns keep their order and a
    published column whose twin is absent comes after them; otherwise everything
    is in the paper's order (:func:`localizer_rank`), a published column in its
    twin's place.
    """
    labels = ordered_unique(r.column for r in published)
    twin = {r.column: r.twin for r in published}
    present = set(localizers)
    if order_given:
        out: list[str] = []
        for name in localizers:
            out += [name, *(label for label in labels if twin[label] == name)]
        rest = [label for label in labels if twin[label] not in present]
        return out + sorted(rest, key=lambda label: localizer_rank(twin[label]))
    items = [(localizer_rank(n), 0, i, n) for i, n in enumerate(localizers)]
    items += [(localizer_rank(twin[label]), 1, i, label) for i, label in enumerate(labels)]
    return [name for *_, name in sorted(items)]


def paper_table(
    summary: Summary,
    *,
    digits: int = 2,
    published: Sequence[Published] | None = None,
    order_given: bool = True,
) -> pd.DataFrame:
    """The formatted paper table: a ``Scene`` column (scenes, then Average), one per localizer.

    Args:
        summary: from :func:`locbench.run_statistics.summarize` (its job set gives the rows
            and columns).
        digits: decimals of the medians.
        published: :func:`locbench.report.literature.published` for the job set's
            scenes, or None; each becomes a column next to its measured twin
            (:func:`column_order`, :func:`published_columns`).
        order_given: whether ``job_set.localizers`` is an order the user chose; if
            not, the columns are set in the paper's order.
    """
    job_set = summary.job_set
    cells = {(c.scene, c.localizer): format_cell(c, digits=digits) for c in summary.cells}
    index = list(job_set.rows)  # no Average row where metres meet model units
    data: dict[str, list[str]] = {
        localizer: [cells.get((scene, localizer), MISSING_CELL) for scene in index]
        for localizer in job_set.localizers
    }
    data.update(published_columns(published or (), job_set))
    order = column_order(job_set.localizers, published or (), order_given=order_given)
    return pd.DataFrame({"Scene": index, **{name: data[name] for name in order}})


def _published_average(
    records: Sequence[Published], scenes: Sequence[str]
) -> tuple[float, float, Published | None]:
    """A published column's Average cell: the source's own Average row when it averages
    exactly the table's scenes, else the mean over the table's scenes when each has a
    number, else nan. Returns (t, r, the source's Average record or None)."""
    for record in records:
        if record.scene == AVERAGE and set(record.averaged_over) == set(scenes):
            return record.median_translation_m, record.median_rotation_deg, record
    by_scene = {
        r.scene: (r.median_translation_m, r.median_rotation_deg)
        for r in records
        if r.scene != AVERAGE
    }
    return (*mean_over_scenes(by_scene, scenes), None)


def _by_column(published: Sequence[Published]) -> dict[str, list[Published]]:
    out: dict[str, list[Published]] = {}
    for record in published:
        out.setdefault(record.column, []).append(record)
    return out


def published_columns(published: Sequence[Published], job_set: JobSet) -> dict[str, list[str]]:
    """One formatted column per published (method, source): header ``<method> (published: tag)``.

    Rows are the job set's scenes then Average, each number with the decimals its
    source printed; ``—`` where the source has no number for the scene. The Average
    cell is the source's own Average row when it averages the same scenes as the
    table, else the mean over the table's scenes when every one has a number, else
    ``—``. Published cells are never marked best or within noise.
    """
    columns: dict[str, list[str]] = {}
    for label, records in _by_column(published).items():
        by_scene = {r.scene: r.cell() for r in records if r.scene != AVERAGE}
        t, r, own = _published_average(records, job_set.scenes)
        if own is not None:
            by_scene[AVERAGE] = own.cell()
        elif math.isfinite(t):
            td, rd = (max(d) for d in zip(*(x.decimals() for x in records), strict=True))
            by_scene[AVERAGE] = f"{t:.{td}f}m, {r:.{rd}f}°"
        columns[label] = [by_scene.get(scene, MISSING_CELL) for scene in job_set.rows]
    return columns


def published_rows(published: Sequence[Published], job_set: JobSet) -> pd.DataFrame:
    """The published numbers as summary rows, for table.csv.

    One row per (scene, column) with a number and an Average row per column when
    the table shows one (:func:`published_columns`); ``localizer`` is the column
    header, ``status`` is ``published``, ``source`` the citation; spread, fraction
    and noise columns are nan (the sources give medians only).
    """
    rows = []
    for label, records in _by_column(published).items():
        entries = [(r.scene, r.median_translation_m, r.median_rotation_deg, r.source)
                   for r in records if r.scene != AVERAGE]  # fmt: skip
        t, r, own = _published_average(records, job_set.scenes)
        if math.isfinite(t):
            entries.append((AVERAGE, t, r, records[0].source))
        for scene, t, r, source in entries:
            n_scenes = len(job_set.scenes) if scene == AVERAGE else 1
            rows.append(
                {
                    **dict.fromkeys(SUMMARY_COLUMNS, math.nan),
                    "dataset": job_set.dataset,
                    "scene": scene,
                    "localizer": label,
                    "status": PUBLISHED_STATUS,
                    "seeds": 0,
                    "seeds_done": 0,
                    "scenes": n_scenes,
                    "scenes_done": n_scenes,
                    "median_translation_m": float(t),
                    "median_rotation_deg": float(r),
                    "mark": "",
                    "units": METRES,  # published numbers are metres (literature.py converts)
                    "source": literature.SOURCES[source].citation,
                }
            )
    return pd.DataFrame(rows, columns=[*SUMMARY_COLUMNS, "source"])


def _remarks(dataset: str) -> str:
    text = f"Compare with care: {literature.GOOGLENET_REMARK}"
    if dataset == "synthetic":
        text += f"; {literature.SYNTHETIC_REMARK}"
    return text + "."


def published_note(
    dataset: str, scenes: Sequence[str], published: Sequence[Published], reference: str = "paper"
) -> str:
    """The short "Published numbers" note under a table with ``--reference`` (two sentences;
    the legend is :func:`published_legend`, in the run's README)."""
    if not published:
        return (
            f"Published numbers ({reference}): none are bundled for {dataset} "
            f"({', '.join(scenes) or 'no scenes'}), so the table has no published columns."
        )
    names = []
    for key in literature.sources_of(published):
        source = literature.SOURCES[key]
        table = re.search(r"Table \d+", source.citation)
        names.append(f"{source.tag} {table.group(0)}" if table else source.tag)
    tables_ = ", ".join(dict.fromkeys(names))
    return (
        f"Published numbers ({reference}): columns headed (published: <source>) are copied "
        f"from the literature, not measured here ({tables_}); sources, ground truths and notes "
        f"are in the run's README. {_remarks(dataset)}"
    )


def published_legend(
    published: Sequence[Published], job_set: JobSet, reference: str = "paper", *, intro: bool = True
) -> list[str]:
    """The README's legend of the published columns: Markdown lines, one item per source
    (its columns, where it was read, its ground truth, remarks, row names and notes),
    then the known disagreements between sources; ``intro`` adds the opening paragraph."""
    if not published:
        return []
    lines = []
    if intro:
        lines += [
            f"Reference `{reference}`: {literature.REFERENCES[reference]}. A published column "
            "is copied from its source, not measured in this run, and sits next to the "
            "localizer that measures the same method; its numbers keep the decimals the "
            "source printed. Rows are matched by scene name (case, spaces and punctuation "
            "ignored). Average: the source's own Average row when it averages exactly this "
            "table's scenes, else the mean over this table's scenes when each has a number, "
            f"else —. {_remarks(job_set.dataset)}",
            "",
        ]
    for key in literature.sources_of(published):
        source = literature.SOURCES[key]
        records = [r for r in published if r.source == key]
        pairs = dict.fromkeys((r.column, r.twin) for r in records)
        columns = ", ".join(f"**{column}** (next to `{twin}`)" for column, twin in pairs)
        item = (
            f"- {source.citation}: {columns}. Read in {source.read_in}. Ground truth: "
            f"{source.ground_truth}."
        )
        if source.remark:
            item += f" {source.remark[0].upper()}{source.remark[1:]}."
        renamed = dict.fromkeys(
            f"{r.scene} = {r.source_scene}"
            for r in records
            if r.scene != AVERAGE and r.scene != r.source_scene
        )
        if renamed:
            item += f" Rows as the source names them: {', '.join(renamed)}."
        for record in records:
            shown = record.scene != AVERAGE or set(record.averaged_over) == set(job_set.scenes)
            if record.note and shown:
                item += f" {record.method}, {record.scene}: {record.note}."
        lines.append(item)
    for text in literature.DISAGREEMENTS.get(job_set.dataset, ()):
        lines.append(f"- Sources disagree: {text}")
    return [*lines, ""]


def chosen_blocks(summary: Summary | None) -> tuple[int, ...]:
    """The block lengths (frames, ascending, each once) the table's comparisons used."""
    if summary is None:
        return ()
    found = {b for c in summary.cells if c.difference is not None for b in c.difference.blocks}
    return tuple(sorted(found))


def blocks_phrase(block: Block, lengths: Sequence[int] = ()) -> str:
    """How the ≈ rule's query bootstrap cut the test walks: ``block`` frames, or chosen
    from the data (``lengths``: the lengths it chose)."""
    if block != AUTO:
        return f"in blocks of {block} consecutive frames within each test walk"
    span = ""
    if lengths:
        low, high = min(lengths), max(lengths)
        span = f"of {low} " if low == high else f"of {low}-{high} "
    return (
        f"in blocks {span}consecutive frames within each test walk, chosen from the data "
        "(per walk and comparison: four times the correlation length of the paired "
        "differences, Politis & White 2004; with one seed a cell the interval is also at "
        "least the t interval of the spread between the walks' segments)"
    )


def paired_rule_sentence(block: Block = DEFAULT_BLOCK, lengths: Sequence[int] = ()) -> str:
    """The ≈ rule (:func:`locbench.run_statistics.mark_within_noise`) and what a mark
    claims, in two sentences; ``lengths``: the block lengths chosen with ``auto``."""
    return (
        "Bold: the row's lowest median translation error; ≈: a cell whose differences to "
        "the bold one, of the median translation and of the median rotation error, both "
        "have a paired bootstrap 95% interval that contains 0 (both cells resampled at the "
        f"same queries, {blocks_phrase(block, lengths)}, and "
        "each cell's seeds resampled; a cell's median is the mean of its per-seed medians; "
        "Average: the mean of the per-scene differences, only when every scene has a "
        "result), so the table cannot tell the two apart; failed cells and inf medians are "
        f"never marked. {MARKS_PER_CELL}"
    )


MARKS_PER_CELL = (
    "Each mark is per cell, at 95%: the marks describe the table and claim no finding, so "
    "no correction for the many cells compared is made."
)


def _compared(summary: Summary) -> int:
    """How many cells the ≈ rule judged (the best ones and those compared with them)."""
    return sum(1 for c in summary.cells if c.mark == BEST or _against_best(c))


def one_seed_cells(summary: Summary) -> list[Cell]:
    """The cells whose ≈ interval rests on one seed: compared cells (best or not) with
    exactly one successful seed, so training noise is not in their interval."""
    compared = {c.scene for c in summary.cells if c.mark == BEST}
    return [
        c
        for c in summary.cells
        if c.scene in compared and c.seeds_done == 1 and c.status in ("done", "partial")
    ]


def _seed_note(job_set: JobSet, summary: Summary | None) -> str:
    """:func:`one_seed_note` of a table: its one-seed cells, or without its cells, every
    cell when the run has one seed."""
    if summary is None:
        return one_seed_note(every=len(job_set.seeds) == 1)
    single = one_seed_cells(summary)
    return one_seed_note(single, every=bool(single) and len(single) == _compared(summary))


def one_seed_note(cells: Sequence[Cell | DetailRow] = (), *, every: bool = False) -> str:
    """The note that an interval of one seed covers the test queries only: for ``cells``
    (empty: no note), or ``every`` compared cell."""
    if not cells and not every:
        return ""
    why = (
        "the interval covers which test queries were drawn, not training noise: another "
        "training run can move a learned cell by more than its interval"
    )
    if every:
        return f"One seed: {why}."
    names = ", ".join(dict.fromkeys(f"{c.localizer} ({c.scene})" for c in cells))
    return f"One seed in {names}: there {why}."


def table_caption(
    job_set: JobSet,
    ground_truth: Mapping[str, str] | None = None,
    block: Block = DEFAULT_BLOCK,
    summary: Summary | None = None,
) -> str:
    """What the paper table's cells mean (the footnote under Markdown, the LaTeX caption).

    Args:
        job_set: the table's jobs.
        ground_truth: scene -> the ground truth that scored it, for scenes not scored
            with the dataset's own poses (``run.json``'s ``ground_truth``).
        block: the moving-block length (frames, or ``auto``) of the ≈ rule.
        summary: the table's cells; with it, the caption names the compared cells that
            rest on one seed (:func:`one_seed_note`), without it a run of one seed says so.
    """
    text = (
        f"{job_set.dataset}: median translation and rotation error over all test queries "
        "of each scene (np.median: the mean of the two middle values for an even count; "
        f"a query that was not localized counts as {failure_text(job_set)}, 180°); in "
        "parentheses the fraction of queries localized, rounded down, when below 100%. "
        "inf: more than half the queries were not localized; failed: the job failed; "
        "—: no result."
    )
    if job_set.table_unit:
        text += (
            " Average: the mean over scenes of each localizer's per-scene "
            "medians (the paper's convention), not the median of all queries pooled."
        )
    units = units_note(job_set)
    text += f" {units}" if units else ""
    scored = {s: g for s, g in (ground_truth or {}).items() if s in job_set.scenes and g}
    for description in dict.fromkeys(scored.values()):
        scenes = ", ".join(s for s, g in scored.items() if g == description)
        # a run folder holds one ground truth per scene (locbench.aggregate.check_scored_on)
        text += f" Ground truth of {scenes}: {description} (every column)."
    if len(job_set.seeds) > 1:
        text += (
            f" {len(job_set.seeds)} seeds ({', '.join(map(str, job_set.seeds))}): mean ± "
            "standard deviation (ddof=1) across seeds of the per-seed medians (inf when "
            "any seed's median is); "
            "[k/n seeds] marks cells where fewer seeds succeeded."
        )
    if len(job_set.localizers) > 1:
        text += " " + paired_rule_sentence(block, chosen_blocks(summary))
        note = _seed_note(job_set, summary)
        text += f" {note}" if note else ""
    return text


def short_caption(job_set: JobSet) -> str:
    """The paper table's caption in one sentence, for the results page (the full
    :func:`table_caption` one click away): only what the table shows."""
    text = (
        "Median translation and rotation error over all test queries (a query not "
        f"localized counts as {failure_text(job_set)}, 180°)"
    )
    if len(job_set.seeds) > 1:
        text += f"; mean ± standard deviation over {len(job_set.seeds)} seeds"
    if len(job_set.localizers) > 1:
        text += "; bold: the row's lowest median translation error; ≈: within noise of it"
    return text + "."


def failure_text(job_set: JobSet) -> str:
    """What a query that was not localized counts as, in the table's length unit."""
    unit = job_set.table_unit
    return "inf m" if unit == METRES else "inf (model units)" if unit else "inf"


def model_unit_scenes(job_set: JobSet) -> list[str]:
    """The scenes of a table whose lengths are in model units."""
    return [scene for scene in job_set.scenes if job_set.unit(scene) == MODEL_UNITS]


def units_note(job_set: JobSet) -> str:
    """The caption's sentence on lengths in model units ("" when every scene is metric):
    which scenes, why, that the default recalls in metres are left out for them, and for a
    table of both units why it has no Average row."""
    scenes = model_unit_scenes(job_set)
    if not scenes:
        return ""
    why = (
        "those scenes' poses have no known scale (a COLMAP or kapture scene whose "
        'locbench_scene.json gives neither "metric": true nor "metres_per_unit", run '
        "without --metres-per-unit), so "
        "the default recall thresholds, which are metres, are left out for them and a "
        "--threshold is read in their units"
    )
    if job_set.table_unit:
        return f"Lengths are in model units (u): {why}."
    return (
        f"Lengths of {', '.join(scenes)} are in model units (u), the other scenes' in "
        f"metres (m): {why}; there is no Average row, which would pool metres with model "
        "units."
    )


def recall_label(threshold: Threshold, unit: str | None = METRES) -> str:
    """``<0.25m, 2°``; ``<0.25u, 2°`` in model units, ``<0.25m|u, 2°`` for a table of
    both (``unit`` None: each scene's own)."""
    unit = unit or f"{METRES}|{MODEL_UNITS}"
    return f"<{threshold_text(threshold.metres)}{unit}, {threshold_text(threshold.degrees)}°"


def _format_ms(value: float) -> str:
    if not math.isfinite(value):
        return MISSING_CELL
    return f"{value:.0f}" if value >= 100 else f"{value:.1f}" if value >= 10 else f"{value:.2f}"


def _pair(t: float, r: float, digits: int, unit: str = METRES) -> str:
    if not math.isfinite(t):
        return "inf" if not math.isnan(t) else MISSING_CELL
    return f"{_number(t, math.nan, unit, digits)}, {_number(r, math.nan, '°', digits)}"


def _interval(row: DetailRow, digits: int) -> str:
    t_low, t_high = row.median_translation_ci_low_m, row.median_translation_ci_high_m
    r_low, r_high = row.median_rotation_ci_low_deg, row.median_rotation_ci_high_deg
    if math.isnan(t_low):
        return MISSING_CELL

    def bound(value: float, unit: str) -> str:
        return _number(value, math.nan, unit, digits)

    m = row.units
    return f"[{bound(t_low, m)}, {bound(t_high, m)}], [{bound(r_low, '°')}, {bound(r_high, '°')}]"


DIFFERENCE_HEADER = "Difference to best (95% intervals)"
SEED_MEDIANS_HEADER = "Seed medians"


def _signed(value: float, unit: str, digits: int) -> str:
    if not math.isfinite(value):
        return "-inf" if value < 0 else "+inf"
    text = _number(value, math.nan, unit, digits)
    return text if text.startswith("-") else f"+{text}"


def _against_best(row: Cell | DetailRow) -> bool:
    """Whether a cell was compared with its row's best (an interval to show)."""
    return row.difference is not None and not math.isnan(row.difference.low_m)


def format_difference(row: Cell | DetailRow, *, digits: int = 2) -> str:
    """A cell's difference to its row's best and both paired 95% intervals:
    ``+0.42m [0.10m, 0.80m], +1.20° [-0.30°, 2.50°]``; ``best`` for the best cell, ``—``
    for a cell not compared."""
    if row.mark == BEST:
        return "best"
    if not _against_best(row):
        return MISSING_CELL
    d = row.difference

    def bound(value: float, unit: str) -> str:
        return "-inf" if value == -math.inf else _number(value, math.nan, unit, digits)

    m = row.units
    t = f"{_signed(d.difference_m, m, digits)} [{bound(d.low_m, m)}, {bound(d.high_m, m)}]"
    r = (
        f"{_signed(d.rotation_difference_deg, '°', digits)} "
        f"[{bound(d.rotation_low_deg, '°')}, {bound(d.rotation_high_deg, '°')}]"
    )
    return f"{t}, {r}"


def format_seed_medians(row: DetailRow, *, digits: int = 2) -> str:
    """Each successful seed's medians in seed order: ``12.65, 8.68, 9.75m; 3.10, 2.90,
    3.00°``; ``—`` without any."""
    if not row.seed_medians:
        return MISSING_CELL

    def values(k: int, unit: str) -> str:
        texts = [_number(m[k], math.nan, "", digits) for m in row.seed_medians]
        return ", ".join(texts) + unit

    return f"{values(1, row.units)}; {values(2, '°')}"


def format_details(details: Details, *, digits: int = 2) -> pd.DataFrame:
    """The formatted wide table (:func:`locbench.run_statistics.details`): one row per
    (scene, localizer); the difference to the row's best when the job set has several
    localizers, each seed's medians when it has several seeds."""
    multi_seed = bool(details.rows) and max(row.seeds for row in details.rows) > 1
    compared = len(details.job_set.localizers) > 1
    unit = details.job_set.table_unit

    def label_unit(threshold: Threshold) -> str | None:
        # a table of both units recalls its model-unit scenes at the given thresholds only
        default = unit is None and threshold.pair() in DEFAULT_THRESHOLDS
        return METRES if default else unit

    out = []
    for row in details.rows:
        cells: dict[str, str] = {"Scene": row.scene, "Localizer": row.localizer}
        if multi_seed:
            cells["Seeds"] = f"{row.seeds_done}/{row.seeds}"
        if row.status in ("missing", "failed"):
            first = FAILED_CELL if row.status == "failed" else MISSING_CELL
            rest = ["Median (all)", "95% CI of median", "Median (localized)"]
            cells["Localized"] = first
            cells.update(dict.fromkeys(rest, MISSING_CELL))
            cells.update(
                {
                    f"Recall {recall_label(t, label_unit(t))}": MISSING_CELL
                    for t in details.thresholds
                }
            )
            cells["Time (ms/frame)"] = MISSING_CELL
            if compared:
                cells[DIFFERENCE_HEADER] = MISSING_CELL
            if multi_seed:
                cells[SEED_MEDIANS_HEADER] = MISSING_CELL
            out.append(cells)
            continue
        localized = format_percent(float(row.localized_fraction), 1)
        if row.scenes_done < row.scenes:
            localized += f" [{row.scenes_done}/{row.scenes} scenes]"
        cells["Localized"] = localized
        cells["Median (all)"] = _pair(
            row.median_translation_m, row.median_rotation_deg, digits, row.units
        )
        cells["95% CI of median"] = _interval(row, digits)
        cells["Median (localized)"] = _pair(
            row.median_translation_localized_m, row.median_rotation_localized_deg, digits, row.units
        )
        for threshold, value in row.recall:
            cells[f"Recall {recall_label(threshold, label_unit(threshold))}"] = (
                f"{100 * value:.1f}%" if math.isfinite(value) else MISSING_CELL
            )
        cells["Time (ms/frame)"] = _format_ms(float(row.median_time_ms))
        if compared:
            cells[DIFFERENCE_HEADER] = format_difference(row, digits=digits)
        if multi_seed:
            cells[SEED_MEDIANS_HEADER] = format_seed_medians(row, digits=digits)
        out.append(cells)
    return pd.DataFrame(out)


def details_caption(job_set: JobSet, summary: Summary | None = None) -> str:
    """What the wide table's columns mean; ``summary``: the paper table's cells, to name
    the compared cells that rest on one seed (:func:`one_seed_note`)."""
    text = (
        f"{job_set.dataset}, per scene and localizer: fraction of queries localized "
        "(rounded down); median error over all queries and its bootstrap 95% interval "
        "(translation; rotation); median over localized queries only; recall = fraction "
        "of all queries with both errors strictly below the thresholds (as hloc counts); "
        "median localization time per frame."
    )
    if job_set.table_unit:
        text += " Average rows: the mean over scenes of the per-scene values."
    units = units_note(job_set)
    text += f" {units}" if units else ""
    if len(job_set.seeds) > 1:
        text += (
            " Several seeds: every value is the mean over the successful seeds, except the "
            "95% interval, which runs from the lowest lower to the highest upper bound over "
            "the seeds. Seed medians: each successful seed's median translation and rotation "
            "error over all queries, in seed order (Average: the mean over scenes, for the "
            "seeds with a result in every scene)."
        )
    if len(job_set.localizers) > 1:
        text += (
            " Difference to best: the cell's median translation and rotation error minus "
            "those of the row's bold cell in the paper table, each with its paired bootstrap "
            "95% interval (the intervals behind the ≈ marks: ≈ when both contain 0). "
            f"{MARKS_PER_CELL}"
        )
        note = _seed_note(job_set, summary)
        text += f" {note}" if note else ""
    return text


# --- export ---------------------------------------------------------------------------------


def markdown_escape(text: str) -> str:
    """A cell or header for a Markdown table: a ``|`` would end the cell and a line break
    the row, so they become ``\\|`` and a space."""
    return str(text).replace("|", "\\|").replace("\r", " ").replace("\n", " ")


def to_markdown(table: pd.DataFrame) -> str:
    """A formatted table as a GitHub Markdown table (cells kept verbatim, not re-parsed,
    except :func:`markdown_escape`)."""
    escaped = table.map(markdown_escape)
    escaped.columns = [markdown_escape(c) for c in table.columns]
    # disable_numparse: tabulate would otherwise re-format cells like "0.10" as numbers.
    return escaped.to_markdown(index=False, disable_numparse=True) + "\n"


def to_latex(table: pd.DataFrame, *, caption: str, label: str) -> str:
    """A formatted table as a booktabs LaTeX table; every cell, header and the caption escaped.

    A cell's Markdown bold becomes ``\\textbf{…}`` and ``≈`` becomes ``$\\approx$``.

    Row groups are set off by ``\\midrule``: the Average row of the paper table,
    each scene's block of the wide table.
    """
    escaped = table.map(_latex_cell)
    escaped.columns = [latex_escape(c) for c in table.columns]
    left = 2 if "Localizer" in table.columns else 1
    text = escaped.to_latex(
        index=False,
        escape=False,
        column_format="l" * left + "c" * (len(table.columns) - left),
        caption=latex_escape(caption),
        label=re.sub(r"[^A-Za-z0-9:._-]+", "-", label),
    )
    lines = text.splitlines()
    first_row = lines.index(r"\midrule") + 1  # the header ends with the first \midrule
    keys = list(table.iloc[:, 0]) if len(table.columns) else []
    for i in reversed(range(1, len(keys))):
        if keys[i] != keys[i - 1] and (left == 2 or keys[i] == AVERAGE):
            lines.insert(first_row + i, r"\midrule")
    return "\n".join(lines) + "\n"


def summary_to_csv_frame(summaries: Sequence[pd.DataFrame]) -> pd.DataFrame:
    """Concatenate per-job-set numeric tables for one CSV (the union of their columns).

    Text columns a job set lacks (``source`` where only some have published rows)
    are empty, not nan.
    """
    frames = [frame for frame in summaries if len(frame)]
    if not frames:
        return summaries[0] if summaries else pd.DataFrame(columns=SUMMARY_COLUMNS)
    joined = pd.concat(frames, ignore_index=True)
    for column in ("mark", "source"):
        if column in joined.columns:
            joined[column] = joined[column].fillna("")
    return joined
