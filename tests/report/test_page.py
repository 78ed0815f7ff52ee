"""The results page (index.html): what it holds, escaped, relative, deterministic."""

from __future__ import annotations

import json
import math
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd

from locbench.report import page
from locbench.report.render import REPORT_PAGE
from locbench.studies.output import study_page_text


class _Page(HTMLParser):
    """Tables (by id: header texts and rows of cell texts), links, script blocks."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.tables: dict[str, tuple[list[str], list[list[str]]]] = {}
        self.links: list[str] = []
        self.scripts: dict[str, str] = {}
        self.circles: list[dict[str, str]] = []
        self._table: str | None = None
        self._cell: list[str] | None = None
        self._row: list[str] | None = None
        self._script: str | None = None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        for name in ("href", "src"):
            if name in attrs:
                self.links.append(attrs[name])
        if tag == "table":
            self._table = attrs.get("id", f"table-{len(self.tables)}")
            self.tables[self._table] = ([], [])
        elif tag == "tr" and self._table:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = []
        elif tag == "script":
            self._script = attrs.get("id", "")
            self.scripts[self._script] = ""
        elif tag == "circle":
            self.circles.append(attrs)

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self._row.append("".join(self._cell))
            self._cell = None
        elif tag == "tr" and self._row is not None:
            header, rows = self.tables[self._table]
            (rows if header else header).extend([self._row] if header else self._row)
            self._row = None
        elif tag == "table":
            self._table = None
        elif tag == "script":
            self._script = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)
        if self._script is not None:
            self.scripts[self._script] += data


def parse(text: str) -> _Page:
    parser = _Page()
    parser.feed(text)
    return parser


def test_the_jobs_table_holds_every_metrics_row_and_column(rendered_run):
    text = (rendered_run.run_dir / REPORT_PAGE).read_text()
    header, rows = parse(text).tables["jobs-table"]
    # every cell as the file's text: a number compares as a number, the rest verbatim
    metrics = pd.read_csv(rendered_run.run_dir / "metrics.csv", dtype=str, keep_default_na=False)
    assert header == list(metrics.columns)
    assert len(rows) == len(metrics)
    for row, (_, expected) in zip(rows, metrics.iterrows(), strict=True):
        for column, cell in zip(header, row, strict=True):
            assert _same(cell, expected[column]), (column, cell, expected[column])


def _same(cell: str, value: str) -> bool:
    """A page cell shows the metrics.csv text ``value``: numbers at 6 significant digits,
    NaN as an empty cell."""
    try:
        number = float(value)
    except ValueError:
        return cell == value
    if math.isnan(number):
        return cell == ""
    return float(cell) == float(f"{number:.6g}")


def test_every_frame_is_in_the_page_failures_included(rendered_run):
    parsed = parse((rendered_run.run_dir / REPORT_PAGE).read_text())
    frames = json.loads(parsed.scripts["frames-data"])
    done = {k: v for k, v in rendered_run.errors.items()}
    assert len(frames) == len(done)  # every finished job; the failed job has no frames
    for (scene, localizer, _), (translation, _, localized) in done.items():
        (job,) = [
            j for j in frames.values() if j["section"].endswith(scene) and localizer in j["label"]
        ]
        assert len(job["frames"]) == len(translation)
        shown = np.array([np.inf if f[1] is None else f[1] for f in job["frames"]])
        assert np.all(np.isinf(shown) == ~localized)  # failed frames kept, as failures
        np.testing.assert_allclose(shown[localized], translation[localized], rtol=1e-5)
        assert all(f[4] is None for f, ok in zip(job["frames"], localized, strict=True) if not ok)
    # every frame of every job is one point on each of its two CDFs
    points = [(c["data-job"], c["data-frame"]) for c in parsed.circles]
    assert len(points) == 2 * sum(len(j["frames"]) for j in frames.values())
    assert set(points) == {(j, str(i)) for j, v in frames.items() for i in range(len(v["frames"]))}
    failures = sum(int((~ok).sum()) for _, _, ok in done.values())
    assert failures and sum(c.get("class") == "failed" for c in parsed.circles) == 2 * failures


def test_links_are_relative_and_nothing_is_fetched(rendered_run):
    text = (rendered_run.run_dir / REPORT_PAGE).read_text()
    assert not re.search(r"https?://", text)
    links = parse(text).links
    assert links and all(not re.match(r"[a-z]+:|/", link) for link in links if link[0] != "#")
    for link in links:  # every file it links is in the folder
        if link[0] != "#":
            assert (rendered_run.run_dir / link).is_file(), link
    assert f'content="{page.CSP}"' in text and "default-src 'none'" in page.CSP


def _job(name: str, errors: list[float]) -> page.JobFrames:
    n = len(errors)
    return page.JobFrames(
        job_id="job</script>&1",
        label=name,
        section="<b>scene</b>",
        localizer=name,
        colour="#1f77b4",
        unit="m",
        names=tuple(f"seq/<img src=x>{i}.png" for i in range(n)),
        translation=np.array(errors),
        rotation=np.array(errors),
        gt_centre=np.zeros((n, 3)),
        est_centre=np.zeros((n, 3)),
    )


def test_text_is_escaped_everywhere():
    hostile = "<script>alert(1)</script>"
    results = page.RunPage(
        title=f"run {hostile}",
        sections=(
            page.PaperSection(hostile, page.HtmlTable((hostile,), ((hostile,),)), hostile, hostile),
        ),
        jobs_table=page.HtmlTable(("a&b",), (("x<y",),), ((None,),)),
        plots=(page.Plot(hostile, hostile, 'plots/a"b.png'),),
        jobs=(_job(hostile, [0.5, np.inf, 0.0]),),
    )
    text = page.run_page_html(results)
    assert hostile not in text and "<img src=x>" not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text and "x&lt;y" in text
    assert 'src="plots/a&quot;b.png"' in text
    # the embedded JSON cannot end its <script> block, and reads back as given
    parsed = parse(text)
    frames = json.loads(parsed.scripts["frames-data"])
    assert frames["job</script>&1"]["frames"][0][0] == "seq/<img src=x>0.png"
    assert frames["job</script>&1"]["frames"][1][1] is None  # inf: a failure
    assert text.count("<script") == text.count("</script>") == 2
    assert page.run_page_html(results) == text  # the same inputs, the same bytes


def test_a_study_page_links_every_variant(tmp_path: Path):
    variants = {"delta0": "runs/delta0", "delta<2>": "runs/delta2"}
    text = study_page_text(
        "# Study: a <sweep>\n\nfindings\n",
        {"table.md": "### world\n\n| δ | a \\| b |\n|:--|:--|\n| 0 | **1.0m** |\n\nCells: x.\n"},
        {"sweep.png": None},
        variants,
    )
    parsed = parse(text)
    assert "runs/delta0/index.html" in parsed.links and "runs/delta2/index.html" in parsed.links
    assert "plots/sweep.png" in parsed.links and "<sweep>" not in text
    (table,) = parsed.tables.values()
    assert table == (["δ", "a | b"], [["0", "1.0m"]]) and "<strong>1.0m</strong>" in text
    assert not re.search(r"https?://", text)


def test_a_long_test_set_draws_fewer_points_and_every_failure():
    errors = [*np.linspace(0.1, 10.0, 1990), *[np.inf] * 10]
    svg = page.cdf_svg([_job("long", errors)], "translation", "t")
    frames = [int(f) for f in re.findall(r'data-frame="(\d+)"', svg)]
    assert len(frames) <= page.MAX_POINTS + 10 + 1 and 0 in frames
    assert set(range(1990, 2000)) <= set(frames)  # the failures, each one
    assert svg.count('class="failed"') == 10
    # the curve itself keeps every finite frame (two corners per step)
    (points,) = re.findall(r'<polyline points="([^"]+)"', svg)
    assert len(points.split()) == 1 + 2 * 1990
