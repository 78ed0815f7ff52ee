"""Every shell block of README.md and docs/ either runs here on small data or says, on
the line before its fence, what it needs; every page is in the site's nav; every file
the README links to exists."""

from __future__ import annotations

import os
import re
import shlex
from pathlib import Path

import pytest
import yaml
from runfolders import call, write_results

from locbench.testing import write_cambridge_scene

ROOT = Path(__file__).parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
# What a block may need instead of running here (docs/index.md lists them for writers).
NEEDS = {"real data", "a cluster", "a long run", "network"}
FENCE = re.compile(r"^```(sh|bash|console)\s*$")
MARKER = re.compile(r"^<!-- (needs|run by): (.+?) -->$")


def shell_blocks(page: Path) -> list[tuple[int, str | None, list[str]]]:
    """(line number of the fence, the marker line before it or None, the block's lines)."""
    lines = page.read_text().splitlines()
    blocks, i = [], 0
    while i < len(lines):
        if FENCE.match(lines[i]):
            end = next(j for j in range(i + 1, len(lines)) if lines[j].startswith("```"))
            before = lines[i - 1] if i and MARKER.match(lines[i - 1]) else None
            blocks.append((i + 1, before, lines[i + 1 : end]))
            i = end
        i += 1
    return blocks


def commands(block: list[str]) -> list[list[str]]:
    """The block's command lines, comments dropped and ``\\`` continuations joined."""
    text = "\n".join(block).replace("\\\n", " ")
    return [shlex.split(line, comments=True) for line in text.splitlines() if line.strip()]


def _page_id(page: Path) -> str:
    return str(page.relative_to(ROOT))


def test_a_block_is_found_and_a_marker_read(tmp_path):
    page = tmp_path / "p.md"
    page.write_text(
        "x\n\n<!-- needs: real data -->\n```sh\na \\\n  b # c\n```\n\n```bash\nd\n```\n"
    )
    assert shell_blocks(page) == [
        (4, "<!-- needs: real data -->", ["a \\", "  b # c"]),
        (9, None, ["d"]),
    ]
    assert commands(["a \\", "  b # c"]) == [["a", "b"]]


@pytest.mark.parametrize("page", PAGES, ids=_page_id)
def test_every_marker_names_a_known_need_or_a_test_that_reads_the_page(page):
    for line, marker, _ in shell_blocks(page):
        if marker is None:
            continue
        kind, what = MARKER.match(marker).groups()
        if kind == "needs":
            assert what in NEEDS, f"{_page_id(page)}:{line}: needs {what!r}: one of {NEEDS}"
        else:  # run by a test of its own, which must read this page
            test = ROOT / what
            assert test.is_file(), f"{_page_id(page)}:{line}: no test {what}"
            assert _page_id(page) in test.read_text() or page.name in test.read_text()


RUNNABLE = [p for p in PAGES if any(marker is None for _, marker, _ in shell_blocks(p))]


@pytest.mark.parametrize("page", RUNNABLE, ids=_page_id)
def test_unmarked_blocks_run_on_a_toy_scene(page, tmp_path, monkeypatch, capsys):
    """The blocks with no marker, run as printed (in this process, as ``locbench``'s
    entry point would) in a home folder holding a toy Cambridge scene, KingsCollege,
    under ``~/data/Cambridge`` and a results file of its test poses, ``results.txt``."""
    runnable = [(line, block) for line, marker, block in shell_blocks(page) if marker is None]
    home = tmp_path / "home"
    scene = write_cambridge_scene(home / "data" / "Cambridge", "KingsCollege", frames=4)
    work = tmp_path / "work"
    work.mkdir()
    write_results(work / "results.txt", scene.test)
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("LOCBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(work)
    for line, block in runnable:
        for argv in commands(block):
            where = f"{_page_id(page)}:{line}: {shlex.join(argv)}"
            assert argv[0] == "locbench", f"{where}: not a locbench command; mark the block"
            code, _, err = call(capsys, *(os.path.expanduser(a) for a in argv[1:]))
            assert code == 0, f"{where}: exit code {code}\n{err}"


def test_every_page_is_in_the_nav():
    """mkdocs --strict warns of a page left out too (validation.omitted_files); this
    names it without a build."""
    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]

    def pages(entries):
        for entry in entries:
            value = next(iter(entry.values())) if isinstance(entry, dict) else entry
            yield from pages(value) if isinstance(value, list) else [value]

    listed = set(pages(nav))
    on_disk = {str(p.relative_to(ROOT / "docs")) for p in PAGES[1:]}
    assert on_disk - listed == set() and listed - on_disk == set()


def test_the_readmes_links_lead_to_files():
    """The site's links are checked by mkdocs --strict; the README's, read on GitHub and
    on disk, here."""
    text = (ROOT / "README.md").read_text()
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    missing = [t for t in targets if "://" not in t and not (ROOT / t).exists()]
    assert targets and missing == []
