"""The README's reference table, copied from the committed default comparison.

``make reports`` runs ``python tools/reference_table.py`` (from the repository root)
after it has regenerated ``reports/compare``: the block between the README's two markers
becomes the table of ``reports/compare/table.md`` (its lines up to the caption), byte for
byte, so the README never shows numbers the landed code did not produce.
``--check`` only compares and exits 1 when they differ. Repository tooling: it is not part
of the installed package.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from locbench import store
from locbench.errors import LocbenchError

BEGIN = "<!-- reference table: copied from reports/compare/table.md by `make reports` -->"
END = "<!-- end of reference table -->"
ROOT = Path(__file__).resolve().parents[1]  # the repository root


def table_lines(table_md: str) -> str:
    """The Markdown table of a run's ``table.md``: its lines up to the first blank one."""
    table = table_md.lstrip("\n").split("\n\n", 1)[0].strip("\n")
    if not table.startswith("|"):
        raise LocbenchError("table.md does not start with a Markdown table")
    return table + "\n"


def block(readme: str, where: str = "README.md") -> tuple[int, int]:
    """Character offsets (start, end) of the text between the two markers."""
    start, end = readme.find(BEGIN), readme.find(END)
    if start < 0 or end < start:
        raise LocbenchError(f"{where}: no reference-table markers ({BEGIN!r} ... {END!r})")
    return start + len(BEGIN) + 1, end


def splice(readme: str, table: str, where: str = "README.md") -> str:
    """``readme`` with the block between its markers replaced by ``table``."""
    start, end = block(readme, where)
    return readme[:start] + table + readme[end:]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md")
    parser.add_argument("--table", type=Path, default=ROOT / "reports" / "compare" / "table.md")
    parser.add_argument("--check", action="store_true", help="compare only; exit 1 if stale")
    args = parser.parse_args(argv)
    try:
        readme = args.readme.read_text()
        table = table_lines(args.table.read_text())
        updated = splice(readme, table, str(args.readme))
    except (OSError, LocbenchError) as exc:
        print(f"reference_table: {exc}", file=sys.stderr)
        return 2
    if args.check:
        if updated != readme:
            print(f"{args.readme}: the reference table differs from {args.table}", file=sys.stderr)
            return 1
        return 0
    if updated != readme:
        store.write_text(args.readme, updated)
    return 0


if __name__ == "__main__":
    sys.exit(main())
