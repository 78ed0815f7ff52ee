"""Reports: paper-layout tables (Markdown, LaTeX, CSV), plots and a README per run folder.

Everything is rendered from the files :mod:`locbench.store` wrote, so
``locbench report RUN_DIR`` reproduces a run's report byte for byte.
"""

from locbench.report.render import RunFiles, format_markdown_table, load_run, render_report
from locbench.report.tables import (
    AVERAGE,
    JobSet,
    details_table,
    format_cell,
    format_details,
    job_sets,
    latex_escape,
    paper_table,
    summary_table,
    table_caption,
    to_latex,
    to_markdown,
)

__all__ = [
    "AVERAGE",
    "JobSet",
    "RunFiles",
    "details_table",
    "format_cell",
    "format_details",
    "format_markdown_table",
    "job_sets",
    "latex_escape",
    "load_run",
    "paper_table",
    "render_report",
    "summary_table",
    "table_caption",
    "to_latex",
    "to_markdown",
]
