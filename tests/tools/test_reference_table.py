"""The README's reference table is the committed default comparison's, byte for byte."""

import importlib.util
from pathlib import Path

import pytest

from locbench.errors import LocbenchError

ROOT = Path(__file__).parents[2]
TOOL = ROOT / "tools" / "reference_table.py"


def _load_tool():
    """tools/ is repository tooling, not an installed package: import the file by path."""
    spec = importlib.util.spec_from_file_location("reference_table", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


reference_table = _load_tool()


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


def test_make_reports_runs_the_tool_from_tools_and_the_package_does_not_ship_it(
    tmp_path, monkeypatch
):
    """The Makefile's command; from any directory its defaults are the repository's files."""
    assert "\t$(BIN)/python tools/reference_table.py\n" in (ROOT / "Makefile").read_text()
    assert reference_table.ROOT == ROOT
    monkeypatch.chdir(tmp_path)
    assert reference_table.main(["--check"]) == 0
    assert not (ROOT / "locbench" / "report" / "reference_table.py").exists()
