"""The text of a study's tables: cells in the run tables' format, Markdown and LaTeX."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from locbench import run_statistics


def markdown_table(frame: pd.DataFrame) -> str:
    return frame.to_markdown(index=False, disable_numparse=True) + "\n"


def latex_table(frame: pd.DataFrame, caption: str, label: str) -> str:
    """The run tables' LaTeX (booktabs; bold and ``≈`` marks carried over)."""
    from locbench.report import tables

    return tables.to_latex(frame, caption=caption, label=label) + "\n"


def format_pair(t_m: float, r_deg: float) -> str:
    """``1.23 m, 4.56°``; failures (inf) as ``inf``."""
    if not np.isfinite(t_m):
        return "failed" if np.isnan(t_m) else "inf"
    return f"{t_m:.2f} m, {r_deg:.2f}°"


CELL_NOTE_CELLS = (
    "Cells: median translation and rotation error over all test queries (a query that was "
    "not localized counts as inf m, 180°), the localized fraction in parentheses when below "
    "100%; with several seeds, mean ± standard deviation of the per-seed medians."
)
CELL_NOTE_AVERAGE = " Average: the mean over rows of the per-row medians (the paper's convention)."


def _marks_note(average: bool) -> str:
    average_rule = "; Average: the mean of the per-row differences" if average else ""
    return (
        " Bold: the row's lowest median translation error; ≈: a cell whose differences to "
        "the bold one, of the median translation and of the median rotation error, both have "
        "a paired bootstrap 95% interval that contains 0 (both resampled at the same queries, "
        "in blocks of consecutive frames within each test walk, and each cell's seeds "
        f"resampled{average_rule}), so the table cannot tell the two apart. Each mark is per "
        "cell, at 95%: the marks describe the table and claim no finding (the findings below "
        "are corrected as a family)."
    )


CELL_NOTE = CELL_NOTE_CELLS + CELL_NOTE_AVERAGE + _marks_note(average=True)

ONE_SEED_NOTE = (
    "One seed: the intervals cover which test queries were drawn, not training noise: "
    "another training run can move a learned cell by more than its interval."
)


def cell_note(seeds: Sequence[int], *, average: bool = True, marks: bool = True) -> str:
    """What a study table's cells are (:data:`CELL_NOTE` for a table with an Average row
    and several localizers a row), with one seed :data:`ONE_SEED_NOTE`.

    Args:
        seeds: the study's seeds.
        average: the table has an Average row.
        marks: a row has several localizers' cells, so bold and ≈ can mark it.
    """
    note = CELL_NOTE_CELLS + (CELL_NOTE_AVERAGE if average else "")
    note += _marks_note(average) if marks else ""
    return f"{note} {ONE_SEED_NOTE}" if len(seeds) == 1 else note


def cell_texts(
    metrics: pd.DataFrame,
    scene: str,
    localizers: Sequence[str],
    seeds: Sequence[int],
    errors: run_statistics.CellErrors | None = None,
    block: run_statistics.Block = run_statistics.DEFAULT_BLOCK,
) -> list[str]:
    """One table row's cells in the run tables' format (seeds, failures, localized
    fraction), one per localizer of ``scene``: the row's best in bold and ≈ marked as
    the run's own table marks them (:func:`locbench.run_statistics.mark_within_noise`
    from the cells' per-query ``errors``, blocks of ``block`` frames; without errors,
    or with one localizer, no mark)."""
    from locbench.report import tables

    job_set = run_statistics.JobSet("synthetic", (scene,), tuple(localizers), tuple(seeds))
    summary = run_statistics.summarize(metrics, job_set, errors, block=block)
    cells = [summary.cell(scene, localizer) for localizer in localizers]
    return [tables.format_cell(c) if c is not None else tables.MISSING_CELL for c in cells]
