"""Reports: paper-layout tables (Markdown, LaTeX, CSV), plots and a README per run folder.

Everything is rendered from the files :mod:`locbench.store` wrote, so
``locbench report RUN_DIR`` reproduces a run's report byte for byte. The run
manifest's ``reference`` (``compare --reference paper``) sets the bundled
published numbers of :mod:`locbench.report.literature` beside the measured ones. The
numbers themselves (cells across seeds, noise intervals, marks) are
:mod:`locbench.run_statistics`'; this package formats and draws them.
"""

from locbench.report.literature import REFERENCES, published
from locbench.report.render import (
    REPORT_PAGE,
    PaperTable,
    RunFiles,
    format_markdown_table,
    load_run,
    render_and_format,
    render_report,
    run_paper_table,
)
from locbench.report.tables import (
    format_cell,
    format_details,
    latex_escape,
    paper_table,
    published_columns,
    table_caption,
    to_latex,
    to_markdown,
)

__all__ = [
    "REFERENCES",
    "REPORT_PAGE",
    "PaperTable",
    "RunFiles",
    "format_cell",
    "format_details",
    "format_markdown_table",
    "latex_escape",
    "load_run",
    "paper_table",
    "published",
    "published_columns",
    "render_and_format",
    "render_report",
    "run_paper_table",
    "table_caption",
    "to_latex",
    "to_markdown",
]
