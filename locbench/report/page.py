"""The results page (``index.html``) of a run folder or a study folder.

Pure: typed inputs (the same formatted tables the Markdown gets, the jobs table, the
per-frame errors) in, HTML text out; no I/O. The page is one self-contained file: inline
CSS, a small hand-written script (sortable tables, the frame browser), the CDFs as inline
SVG, and only relative links to files in the folder (``plots/*.png``, thumbnails under
``frames/``, a study's variants' pages), so it works opened from disk, from a static web
server and after the folder is moved. A Content-Security-Policy meta tag forbids every
network request. Output is deterministic (fixed float formatting, stable order, no time),
so re-rendering the same files gives the same bytes.
"""

from __future__ import annotations

import html
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

# Images from the folder itself only ('self' for a web server, file: opened from disk);
# no connect, font, frame or remote image source: the page can fetch nothing.
CSP = (
    "default-src 'none'; img-src 'self' file: data:; style-src 'unsafe-inline'; "
    "script-src 'unsafe-inline'"
)

_SVG_W, _SVG_H = 460, 250
MAX_POINTS = 300  # clickable points per CDF curve at most
_MARGIN = {"left": 46, "right": 52, "top": 12, "bottom": 34}  # right: the "failed" band


@dataclass(frozen=True)
class HtmlTable:
    """A table of already formatted text cells.

    Attributes:
        columns: header texts.
        rows: one tuple of cell texts per row (Markdown ``**bold**`` becomes <strong>).
        values: per row, per cell, a sort key (a float as text: ``inf``, ``nan``...) or
            None for a text cell; empty: every cell sorts as text.
    """

    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    values: tuple[tuple[str | None, ...], ...] = ()


@dataclass(frozen=True)
class PaperSection:
    """One job set's paper table: ``caption`` short, ``details`` the full method text."""

    title: str
    table: HtmlTable
    caption: str
    details: str


@dataclass(frozen=True)
class Plot:
    """A plot image, ``path`` relative to the folder (POSIX)."""

    section: str
    caption: str
    path: str


@dataclass(frozen=True)
class JobFrames:
    """One job's test frames, in test order (N frames).

    Attributes:
        job_id: the job's folder name.
        label: what the page calls it (``localizer`` or ``localizer (seed s)``).
        section: its job set and scene, e.g. ``synthetic / urban-canyon``.
        localizer: the localizer's name (its CDF curve's legend).
        colour: its curves' colour (``#rrggbb``).
        unit: the translation unit (``m`` or ``u``: model units).
        names: (N,) frame names (``seq1/frame00001.png``).
        translation: (N,) translation errors in ``unit``; inf where not localized.
        rotation: (N,) rotation errors, degrees; inf where not localized.
        gt_centre: (N, 3) ground-truth camera centres, ``unit``.
        est_centre: (N, 3) estimated camera centres, NaN where not localized.
        thumbnails: (N,) relative thumbnail paths, "" where the folder has none.
    """

    job_id: str
    label: str
    section: str
    localizer: str
    colour: str
    unit: str
    names: tuple[str, ...]
    translation: np.ndarray
    rotation: np.ndarray
    gt_centre: np.ndarray
    est_centre: np.ndarray
    thumbnails: tuple[str, ...] = ()


@dataclass(frozen=True)
class RunPage:
    """Everything a run folder's page shows."""

    title: str
    sections: tuple[PaperSection, ...]
    jobs_table: HtmlTable
    plots: tuple[Plot, ...]
    jobs: tuple[JobFrames, ...]
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class StudyPage:
    """Everything a study folder's page shows.

    Attributes:
        title: the study's title.
        tables_md: the study's table.md text (headings, pipe tables, paragraphs).
        plots: its plots.
        variants: (label, relative link to the variant's ``index.html``).
        readme: the study's README.md text, shown verbatim one click away.
    """

    title: str
    tables_md: str
    plots: tuple[Plot, ...]
    variants: tuple[tuple[str, str], ...]
    readme: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)


def number(value: float) -> str:
    """A number as the page shows it: 6 significant digits, ``inf`` / ``-inf``, "" for NaN."""
    value = float(value)
    if math.isnan(value):
        return ""
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.6g}"


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _cell(text: str) -> str:
    """Escaped cell text, Markdown bold as <strong>."""
    return re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", _e(text))


def table_html(table: HtmlTable, *, table_id: str = "", sortable: bool = False) -> str:
    """An escaped <table>; ``sortable``: clicking a header sorts by that column."""
    attrs = f' id="{_e(table_id)}"' if table_id else ""
    attrs += ' class="sortable"' if sortable else ""
    head = "".join(f'<th scope="col">{_e(c)}</th>' for c in table.columns)
    body = []
    for r, row in enumerate(table.rows):
        keys = table.values[r] if table.values else (None,) * len(row)
        cells = "".join(
            f'<td data-v="{_e(k)}">{_cell(c)}</td>' if k is not None else f"<td>{_cell(c)}</td>"
            for c, k in zip(row, keys, strict=True)
        )
        body.append(f"<tr>{cells}</tr>")
    return (
        f'<div class="scroll"><table{attrs}><thead><tr>{head}</tr></thead>'
        f"<tbody>\n{chr(10).join(body)}\n</tbody></table></div>"
    )


def _ticks(lo: float, hi: float) -> list[float]:
    return [10.0**k for k in range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1)]


def _tick_label(value: float) -> str:
    return f"{value:g}"


def cdf_svg(jobs: Sequence[JobFrames], which: str, axis_label: str) -> str:
    """An error CDF over all queries as inline SVG: one step curve per job, one point per
    frame (``data-job``, ``data-frame``: its row in the job's test frames) that opens the
    frame browser (for a long test set every ``ceil(N / MAX_POINTS)``-th rank and every
    failure). x: log scale; an error of 0 sits at the left end; a failed frame
    (inf) sits in the "failed" band at the right, at its rank, never dropped.

    Args:
        which: ``translation`` or ``rotation`` (the :class:`JobFrames` field).
    """
    series = [np.asarray(getattr(j, which), dtype=np.float64) for j in jobs]
    finite = np.concatenate([s[np.isfinite(s) & (s > 0)] for s in series] or [np.zeros(0)])
    lo = float(finite.min()) / 2 if len(finite) else 0.1
    hi = float(finite.max()) * 1.5 if len(finite) else 1.0
    hi = max(hi, lo * 10)
    left, right = _MARGIN["left"], _SVG_W - _MARGIN["right"]
    top, bottom = _MARGIN["top"], _SVG_H - _MARGIN["bottom"]
    span = math.log10(hi) - math.log10(lo)

    def x_of(v: float) -> float:
        if not math.isfinite(v):
            return right + 26  # the failed band
        return left + (math.log10(max(v, lo)) - math.log10(lo)) / span * (right - left)

    def y_of(fraction: float) -> float:
        return bottom - fraction * (bottom - top)

    parts = [
        f'<svg class="cdf" viewBox="0 0 {_SVG_W} {_SVG_H}" width="{_SVG_W}" height="{_SVG_H}" '
        f'role="img" aria-label="{_e(axis_label)} CDF">',
        f'<rect x="{left}" y="{top}" width="{right - left}" height="{bottom - top}" '
        'class="frame"/>',
        f'<rect x="{right + 8}" y="{top}" width="36" height="{bottom - top}" class="failband"/>',
        f'<text x="{right + 26}" y="{bottom + 14}" class="tick" text-anchor="middle">failed</text>',
    ]
    for tick in _ticks(lo, hi):
        if lo <= tick <= hi:
            x = x_of(tick)
            parts.append(
                f'<line x1="{x:.1f}" y1="{top}" x2="{x:.1f}" y2="{bottom}" class="grid"/>'
                f'<text x="{x:.1f}" y="{bottom + 14}" class="tick" text-anchor="middle">'
                f"{_e(_tick_label(tick))}</text>"
            )
    for fraction in (0.0, 0.25, 0.5, 0.75, 1.0):
        y = y_of(fraction)
        parts.append(
            f'<line x1="{left}" y1="{y:.1f}" x2="{right}" y2="{y:.1f}" class="grid"/>'
            f'<text x="{left - 4}" y="{y + 4:.1f}" class="tick" text-anchor="end">'
            f"{fraction:g}</text>"
        )
    parts.append(
        f'<text x="{(left + right) / 2:.1f}" y="{_SVG_H - 4}" class="label" '
        f'text-anchor="middle">{_e(axis_label)}</text>'
    )
    for job, errors in zip(jobs, series, strict=True):
        n = len(errors)
        if not n:
            continue
        order = np.argsort(errors, kind="stable")
        steps = [f"{left},{y_of(0):.1f}"]
        points = []
        # A long test set (7-Scenes: 2,000 frames a scene) draws every stride-th rank as a
        # point (the last and every failure too), so the page stays a few MB; the curve
        # keeps every frame.
        stride = max(1, math.ceil(n / MAX_POINTS))
        for rank, index in enumerate(order):
            value = float(errors[index])
            y = y_of((rank + 1) / n)
            x = x_of(value)
            if math.isfinite(value):
                steps.append(f"{x:.1f},{y_of(rank / n):.1f} {x:.1f},{y:.1f}")
            if math.isfinite(value) and rank % stride and rank != n - 1:
                continue  # (a failed frame is always a point)
            # (no <title> per point: the frame browser names it; the page stays small)
            failed = "" if math.isfinite(value) else ' class="failed"'
            points.append(
                f'<circle cx="{x:.1f}" cy="{y:.1f}" r="3"{failed} '
                f'data-job="{_e(job.job_id)}" data-frame="{int(index)}"/>'
            )
        parts.append(
            f'<polyline points="{" ".join(steps)}" fill="none" stroke="{_e(job.colour)}" '
            'stroke-width="1.3"/>'
        )
        parts.append(f'<g class="pts" fill="{_e(job.colour)}">{"".join(points)}</g>')
    parts.append("</svg>")
    return "\n".join(parts)


def _legend(jobs: Sequence[JobFrames]) -> str:
    seen = dict.fromkeys((j.localizer, j.colour) for j in jobs)
    items = "".join(
        f'<span class="key"><i style="background:{_e(colour)}"></i>{_e(name)}</span>'
        for name, colour in seen
    )
    return f'<p class="legend">{items}</p>'


def _json_number(value: float) -> float | None:
    """A float for the embedded JSON at 6 significant digits; None for inf / NaN."""
    value = float(value)
    return float(f"{value:.6g}") if math.isfinite(value) else None


def _frames_json(jobs: Sequence[JobFrames]) -> str:
    data = {}
    for job in jobs:
        thumbs = job.thumbnails or ("",) * len(job.names)
        frames = []
        for i, name in enumerate(job.names):
            est = [_json_number(v) for v in job.est_centre[i]]
            frames.append(
                [
                    name,
                    _json_number(job.translation[i]),
                    _json_number(job.rotation[i]),
                    [_json_number(v) for v in job.gt_centre[i]],
                    est if all(v is not None for v in est) else None,
                    thumbs[i],
                ]
            )
        data[job.job_id] = {
            "label": job.label,
            "section": job.section,
            "unit": job.unit,
            "frames": frames,
        }
    text = json.dumps(data, sort_keys=True, ensure_ascii=False, separators=(",", ":"))
    # Inside <script>: no "</script>" or "<!--" can end it early.
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


_CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;margin:0 auto;
max-width:1180px;padding:0 18px 40px;color:#1d232a}
h1{font-size:22px;margin:18px 0 6px}h2{font-size:18px;margin:26px 0 8px;
border-bottom:1px solid #d0d7de;padding-bottom:3px}h3{font-size:15px;margin:16px 0 6px}
nav a{margin-right:12px}
.scroll{overflow-x:auto;max-width:100%}
table{border-collapse:collapse;font-size:13px;margin:6px 0}
th,td{border:1px solid #d0d7de;padding:3px 7px;text-align:left;white-space:nowrap}
thead th{background:#f3f5f7;position:sticky;top:0}
table.sortable th{cursor:pointer;user-select:none}
table.sortable th[aria-sort=ascending]::after{content:" \\25B2"}
table.sortable th[aria-sort=descending]::after{content:" \\25BC"}
tbody tr:nth-child(even){background:#fafbfc}
.caption{color:#444;max-width:900px}details{margin:6px 0}summary{cursor:pointer;color:#0a58ca}
details p,details pre{max-width:1000px}pre{white-space:pre-wrap;font-size:12px}
.plots img{max-width:100%;border:1px solid #e3e6e9;margin:4px 0}
.cdfs{display:flex;flex-wrap:wrap;gap:10px}
svg.cdf{background:#fff}svg .frame{fill:none;stroke:#888}svg .grid{stroke:#e5e5e5}
svg .failband{fill:#fbeaea}svg .tick{font-size:10px;fill:#555}svg .label{font-size:11px}
svg .pts circle{cursor:pointer;fill-opacity:.75}
svg .pts circle:hover{stroke:#000;stroke-width:1.5}
.legend .key{margin-right:14px;white-space:nowrap}
.legend i{display:inline-block;width:12px;height:12px;margin-right:4px;vertical-align:-1px}
#browser{display:flex;gap:18px;flex-wrap:wrap;align-items:flex-start}
#fb-view{min-width:330px}#fb-view td:first-child{color:#555}
#fb-thumb{width:160px;height:120px;object-fit:contain;background:#eee;border:1px solid #ccc}
#fb-nothumb{width:160px;height:120px;background:#eee;border:1px solid #ccc;color:#777;
display:flex;align-items:center;justify-content:center;font-size:12px}
#fb-list{max-height:420px;overflow-y:auto}
#fb-list tr{cursor:pointer}#fb-list tr.current{background:#fff3bf}
.fail{color:#b42318;font-weight:600}[hidden]{display:none!important}
"""

_JS = r"""
(function () {
  "use strict";
  function key(td) {
    var v = td.getAttribute("data-v");
    if (v === null) return {n: false, s: td.textContent};
    var f = v === "inf" ? Infinity : v === "-inf" ? -Infinity : parseFloat(v);
    return {n: true, f: isNaN(f) ? null : f};
  }
  function compare(a, b) {
    if (a.n && b.n) {
      if (a.f === null || b.f === null) return (a.f === null) - (b.f === null);
      return a.f < b.f ? -1 : a.f > b.f ? 1 : 0;
    }
    return a.n !== b.n ? (a.n ? -1 : 1) : a.s.localeCompare(b.s);
  }
  document.querySelectorAll("table.sortable").forEach(function (table) {
    table.querySelectorAll("thead th").forEach(function (th, col) {
      th.addEventListener("click", function () {
        var down = th.getAttribute("aria-sort") === "ascending";
        table.querySelectorAll("thead th").forEach(function (h) {
          h.removeAttribute("aria-sort");
        });
        th.setAttribute("aria-sort", down ? "descending" : "ascending");
        var body = table.tBodies[0];
        var rows = Array.prototype.slice.call(body.rows).map(function (row, i) {
          return {row: row, k: key(row.cells[col]), i: i};
        });
        rows.sort(function (a, b) {
          var c = compare(a.k, b.k);
          if (down && !(a.k.n && b.k.n && (a.k.f === null || b.k.f === null))) c = -c;
          return c || a.i - b.i;
        });
        rows.forEach(function (r) { body.appendChild(r.row); });
      });
    });
  });

  var source = document.getElementById("frames-data");
  if (!source) return;
  var data = JSON.parse(source.textContent);
  var select = document.getElementById("fb-job");
  var slider = document.getElementById("fb-slider");
  var list = document.getElementById("fb-list-body");
  var current = {job: select.value, frame: 0};
  function fmt(v) { return v === null ? "failed" : String(v); }
  function vec(v) { return v === null ? "not localized" : "(" + v.join(", ") + ")"; }
  function set(id, text, fail) {
    var el = document.getElementById(id);
    el.textContent = text;
    el.className = fail ? "fail" : "";
  }
  function fill() {
    var job = data[current.job];
    list.textContent = "";
    job.frames.forEach(function (f, i) {
      var tr = document.createElement("tr");
      tr.setAttribute("data-frame", String(i));
      [String(i + 1), f[0], fmt(f[1]), fmt(f[2])].forEach(function (text, c) {
        var td = document.createElement("td");
        td.textContent = text;
        if (c > 1 && text === "failed") td.className = "fail";
        tr.appendChild(td);
      });
      tr.addEventListener("click", function () { show(current.job, i); });
      list.appendChild(tr);
    });
    slider.max = String(job.frames.length - 1);
  }
  function show(jobId, frame, quiet) {
    if (jobId !== current.job || !list.rows.length) {
      current.job = jobId;
      select.value = jobId;
      fill();
    }
    var job = data[jobId];
    frame = Math.max(0, Math.min(frame, job.frames.length - 1));
    current.frame = frame;
    var f = job.frames[frame];
    slider.value = String(frame);
    set("fb-label", job.label + " \u2014 " + job.section);
    set("fb-index", (frame + 1) + " of " + job.frames.length);
    set("fb-name", f[0]);
    set("fb-terr", f[1] === null ? "failed (not localized)" : f[1] + " " + job.unit, f[1] === null);
    set("fb-rerr", f[2] === null ? "failed (not localized)" : f[2] + "\u00b0", f[2] === null);
    set("fb-gt", vec(f[3]));
    set("fb-est", vec(f[4]), f[4] === null);
    var img = document.getElementById("fb-thumb");
    var none = document.getElementById("fb-nothumb");
    if (f[5]) { img.src = f[5]; img.alt = f[0]; img.hidden = false; none.hidden = true; }
    else { img.removeAttribute("src"); img.hidden = true; none.hidden = false; }
    Array.prototype.forEach.call(list.rows, function (tr, i) {
      tr.className = i === frame ? "current" : "";
    });
    var row = list.rows[frame];
    // Not on the page's first show: opening the page starts at its top.
    if (!quiet && row && row.scrollIntoView) row.scrollIntoView({block: "nearest"});
  }
  select.addEventListener("change", function () { show(select.value, 0); });
  slider.addEventListener("input", function () { show(current.job, parseInt(slider.value, 10)); });
  document.getElementById("fb-prev").addEventListener("click", function () {
    show(current.job, current.frame - 1);
  });
  document.getElementById("fb-next").addEventListener("click", function () {
    show(current.job, current.frame + 1);
  });
  document.querySelectorAll("svg .pts circle").forEach(function (pt) {
    pt.addEventListener("click", function () {
      show(pt.getAttribute("data-job"), parseInt(pt.getAttribute("data-frame"), 10));
      document.getElementById("frames").scrollIntoView();
    });
  });
  show(current.job, 0, true);
})();
"""


def _document(title: str, body: str, script: bool) -> str:
    js = f"<script>{_JS}</script>\n" if script else ""
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f'<meta http-equiv="Content-Security-Policy" content="{CSP}">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{_e(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        f"{body}\n{js}</body>\n</html>\n"
    )


def _plots_html(plots: Sequence[Plot]) -> str:
    out = []
    section = None
    for plot in plots:
        if plot.section != section:
            section = plot.section
            if section:
                out.append(f"<h3>{_e(section)}</h3>")
        out.append(
            f'<figure><img src="{_e(plot.path)}" alt="{_e(plot.caption)}" loading="lazy">'
            f"<figcaption>{_e(plot.caption)}</figcaption></figure>"
        )
    return f'<div class="plots">{"".join(out)}</div>' if out else "<p>No plots.</p>"


def _browser_html(jobs: Sequence[JobFrames]) -> str:
    options = "".join(
        f'<option value="{_e(j.job_id)}">{_e(j.label)} — {_e(j.section)}</option>' for j in jobs
    )
    rows = "".join(
        f'<tr><td>{label}</td><td id="{ident}"></td></tr>'
        for label, ident in (
            ("job", "fb-label"),
            ("frame", "fb-index"),
            ("name", "fb-name"),
            ("translation error", "fb-terr"),
            ("rotation error", "fb-rerr"),
            ("ground-truth centre", "fb-gt"),
            ("estimated centre", "fb-est"),
        )
    )
    return (
        f'<p><label>Job <select id="fb-job">{options}</select></label> '
        '<button id="fb-prev" type="button">&larr; previous</button> '
        '<input id="fb-slider" type="range" min="0" max="0" value="0" aria-label="frame"> '
        '<button id="fb-next" type="button">next &rarr;</button></p>'
        '<div id="browser"><div id="fb-view">'
        '<img id="fb-thumb" alt="" hidden><div id="fb-nothumb">no thumbnail</div>'
        f"<table><tbody>{rows}</tbody></table></div>"
        '<div id="fb-list" class="scroll"><table><thead><tr><th>#</th><th>frame</th>'
        "<th>translation</th><th>rotation (°)</th></tr></thead>"
        '<tbody id="fb-list-body"></tbody></table></div></div>'
    )


def run_page_html(page: RunPage) -> str:
    """The run folder's ``index.html`` text."""
    nav = ['<a href="#tables">tables</a>', '<a href="#jobs">jobs</a>']
    if page.jobs:
        nav += ['<a href="#cdfs">error CDFs</a>', '<a href="#frames">frames</a>']
    nav.append('<a href="#plots">plots</a>')
    body = [f"<h1>{_e(page.title)}</h1>", f"<nav>{''.join(nav)}</nav>"]
    body += [f"<p>{_e(note)}</p>" for note in page.notes]
    body.append('<h2 id="tables">Paper table</h2>')
    for section in page.sections:
        if len(page.sections) > 1:
            body.append(f"<h3>{_e(section.title)}</h3>")
        body.append(table_html(section.table, table_id=f"paper-{slug(section.title)}"))
        body.append(f'<p class="caption">{_e(section.caption)}</p>')
        body.append(
            f"<details><summary>What the cells mean (full caption)</summary>"
            f"{_paragraphs(section.details)}</details>"
        )
    body.append('<h2 id="jobs">Jobs</h2>')
    body.append(
        '<p class="caption">Every job of the run (<a href="metrics.csv">metrics.csv</a>); '
        "click a column's header to sort by it.</p>"
    )
    body.append(table_html(page.jobs_table, table_id="jobs-table", sortable=True))
    if page.jobs:
        body.append('<h2 id="cdfs">Error CDFs</h2>')
        body.append(
            '<p class="caption">Cumulative distribution of the errors over all test queries, '
            "one curve per job; a point is a frame (click it to open it in the frame "
            "browser); frames not localized sit in the red failed band.</p>"
        )
        for section in dict.fromkeys(j.section for j in page.jobs):
            jobs = [j for j in page.jobs if j.section == section]
            unit = jobs[0].unit
            body.append(f"<h3>{_e(section)}</h3>")
            body.append(_legend(jobs))
            body.append(
                '<div class="cdfs">'
                + cdf_svg(jobs, "translation", f"translation error ({unit}, log)")
                + cdf_svg(jobs, "rotation", "rotation error (°, log)")
                + "</div>"
            )
        body.append('<h2 id="frames">Frame browser</h2>')
        body.append(_browser_html(page.jobs))
        body.append(
            f'<script type="application/json" id="frames-data">{_frames_json(page.jobs)}</script>'
        )
    body.append('<h2 id="plots">Plots</h2>')
    body.append(_plots_html(page.plots))
    body.append('<p class="caption">The same in Markdown: <a href="README.md">README.md</a>.</p>')
    return _document(page.title, "\n".join(body), script=True)


def slug(text: object) -> str:
    """``text`` as a file-name and HTML-id part: runs of other characters as one ``-``."""
    return re.sub(r"[^A-Za-z0-9._-]+", "-", str(text)).strip("-") or "x"


def _paragraphs(text: str) -> str:
    return "".join(f"<p>{_cell(p.strip())}</p>" for p in text.split("\n\n") if p.strip())


def _split_row(line: str) -> list[str]:
    """A Markdown pipe-table row's cells (``\\|`` is a literal pipe)."""
    cells = re.split(r"(?<!\\)\|", line.strip().strip("|")) if line.strip() != "|" else []
    return [c.strip().replace("\\|", "|") for c in cells]


def markdown_blocks(text: str) -> str:
    """The little Markdown a study's table.md holds, as HTML: ``#`` headings, pipe tables,
    paragraphs (escaped)."""
    out: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
        elif line.startswith("#"):
            level = min(len(line) - len(line.lstrip("#")) + 1, 4)
            out.append(f"<h{level}>{_e(line.lstrip('#').strip())}</h{level}>")
            i += 1
        elif line.lstrip().startswith("|"):
            block = []
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                block.append(lines[i])
                i += 1
            body = [r for r in block[1:] if not re.fullmatch(r"[\s|:\-]+", r)]
            out.append(
                table_html(
                    HtmlTable(
                        tuple(_split_row(block[0])),
                        tuple(tuple(_split_row(r)) for r in body),
                    )
                )
            )
        else:
            para = []
            while i < len(lines) and lines[i].strip() and not lines[i].startswith(("#", "|")):
                para.append(lines[i].strip())
                i += 1
            out.append(f'<p class="caption">{_cell(" ".join(para))}</p>')
    return "\n".join(out)


def study_page_html(page: StudyPage) -> str:
    """The study folder's ``index.html`` text: its tables and plots, and a link to every
    variant's page."""
    body = [f"<h1>{_e(page.title)}</h1>"]
    body += [f"<p>{_e(note)}</p>" for note in page.notes]
    body.append('<h2 id="tables">Tables</h2>')
    body.append(markdown_blocks(page.tables_md))
    body.append('<h2 id="variants">Variants</h2>')
    body.append(
        '<p class="caption">Each variant is a run folder with its own page (rendered by '
        "<code>locbench report</code> on this folder).</p>"
    )
    items = "".join(
        f'<li><a class="variant" href="{_e(href)}">{_e(label)}</a></li>'
        for label, href in page.variants
    )
    body.append(f'<ul id="variant-list">{items}</ul>')
    body.append('<h2 id="plots">Plots</h2>')
    body.append(_plots_html(page.plots))
    if page.readme:
        body.append(
            "<details><summary>The study's README.md (findings, configuration)</summary>"
            f"<pre>{_e(page.readme)}</pre></details>"
        )
    return _document(page.title, "\n".join(body), script=True)
