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


CELL_NOTE = (
    "Cells: median translation and rotation error over all test queries (a query that was "
    "not localized counts as inf m, 180°), the localized fraction in parentheses when below "
    "100%; with several seeds, mean ± standard deviation of the per-seed medians. Average: "
    "the mean over rows of the per-row medians (the paper's convention). Bold: the row's "
    "lowest median translation error; ≈: a cell whose differences to the bold one, of the "
    "median translation and of the median rotation error, both have a paired bootstrap 95% "
    "interval that contains 0 (both resampled at the same queries, in blocks of consecutive "
    "frames within each test walk, and each cell's seeds resampled; Average: the mean of the "
    "per-row differences), so the table cannot tell the two apart. Each mark is per cell, "
    "at 95%: the marks describe the table and claim no finding (the findings below are "
    "corrected as a family)."
)

ONE_SEED_NOTE = (
    "One seed: the intervals cover which test queries were drawn, not training noise: "
    "another training run can move a learned cell by more than its interval."
)


def cell_note(seeds: Sequence[int]) -> str:
    """:data:`CELL_NOTE`, and with one seed :data:`ONE_SEED_NOTE`."""
    return f"{CELL_NOTE} {ONE_SEED_NOTE}" if len(seeds) == 1 else CELL_NOTE


def cell_text(metrics: pd.DataFrame, scene: str, localizer: str, seeds: Sequence[int]) -> str:
    """A table cell in the run tables' format (seeds, failures, localized fraction)."""
    from locbench.report import tables

    job_set = run_statistics.JobSet("synthetic", (scene,), (localizer,), tuple(seeds))
    cell = run_statistics.summarize(metrics, job_set).cell(scene, localizer)
    return tables.format_cell(cell) if cell is not None else tables.MISSING_CELL
