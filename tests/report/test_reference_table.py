"""The README's reference table is the committed default comparison's, byte for byte."""

from pathlib import Path

import pytest

from locbench.errors import LocbenchError
from locbench.report import reference_table

ROOT = Path(__file__).parents[2]


def test_readme_table_is_reports_compare_table():
    readme = (ROOT / "README.md").read_text()
    start, end = reference_table.block(readme)
    table = reference_table.table_lines((ROOT / "reports" / "compare" / "table.md").read_text())
    assert readme[start:end] == table


def test_splice_replaces_only_the_marked_block():
    text = f"intro\n{reference_table.BEGIN}\n| old |\n{reference_table.END}\noutro\n"
    table = reference_table.table_lines("| a | b |\n|:--|:--|\n| 1 | 2 |\n\ncaption text\n")
    assert table == "| a | b |\n|:--|:--|\n| 1 | 2 |\n"
    spliced = reference_table.splice(text, table)
    assert spliced == f"intro\n{reference_table.BEGIN}\n{table}{reference_table.END}\noutro\n"
    assert reference_table.splice(spliced, table) == spliced


def test_missing_markers_and_non_tables_are_errors():
    with pytest.raises(LocbenchError, match="README.md: no reference-table markers"):
        reference_table.block("no markers here")
    with pytest.raises(LocbenchError, match="does not start with a Markdown table"):
        reference_table.table_lines("caption first\n\n| a |\n")


def test_check_mode_reports_a_stale_readme(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"{reference_table.BEGIN}\n| old |\n{reference_table.END}\n")
    table = tmp_path / "table.md"
    table.write_text("| new |\n|:--|\n\ncaption\n")
    args = ["--readme", str(readme), "--table", str(table)]
    assert reference_table.main([*args, "--check"]) == 1
    assert reference_table.main(args) == 0
    assert reference_table.main([*args, "--check"]) == 0
    assert "| new |" in readme.read_text()
    assert reference_table.main(["--readme", str(tmp_path / "missing.md")]) == 2
