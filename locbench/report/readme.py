"""The run folder's README.md: tables, plots, notes, configuration, how to regenerate.

``readme_text`` is pure: it gets the manifest and the already formatted pieces and
returns Markdown. Nothing in it depends on the time of rendering or on where the
folder lies, so re-rendering the same run gives the same bytes.
"""

from __future__ import annotations

import json
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class TableSection:
    """One job set's tables, already formatted.

    Attributes:
        title: heading (the dataset name).
        table_md: the paper table as Markdown.
        caption: what its cells mean.
        details_md: the wide table as Markdown.
        details_caption: what its columns mean.
        legend: the published columns' legend (Markdown lines), empty without them.
    """

    title: str
    table_md: str
    caption: str
    details_md: str
    details_caption: str
    legend: tuple[str, ...] = ()


@dataclass(frozen=True)
class PlotLink:
    """A written plot, linked relative to the run folder.

    Attributes:
        section: heading it goes under, e.g. ``Cambridge / KingsCollege``.
        caption: alt text and caption.
        path: POSIX path relative to the run folder, e.g. ``plots/errors_x.png``.
    """

    section: str
    caption: str
    path: str


def _command(command: Any) -> str:
    if isinstance(command, list | tuple):
        return shlex.join(str(part) for part in command)
    return str(command)


def _key_values(mapping: Mapping[str, Any]) -> list[str]:
    if not mapping:
        return ["(none recorded)", ""]
    lines = ["| Key | Value |", "|---|---|"]
    for key in sorted(mapping):
        value = mapping[key]
        text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
        cell = str(text).replace("|", "\\|")  # a pipe would end the Markdown cell
        lines.append(f"| {key} | {cell} |")
    return [*lines, ""]


def _localizer_configs(localizers: Any, order: Sequence[str]) -> list[str]:
    if isinstance(localizers, Mapping):
        rank = {name: i for i, name in enumerate(order)}
        items = sorted(localizers.items(), key=lambda item: rank.get(item[0], len(rank)))
    else:  # a list of {"name", "spec", "conf"} or of names
        items = [
            (item.get("name"), item) if isinstance(item, Mapping) else (item, {})
            for item in localizers or []
        ]
    lines: list[str] = []
    for name, entry in items:
        entry = entry if isinstance(entry, Mapping) else {}
        spec = entry.get("spec")
        lines.append(f"- **{name}**" + (f" (`{spec}`)" if spec and spec != name else ""))
        conf = entry.get("conf")
        if conf:
            lines += ["", "  ```json"]
            lines += [
                f"  {line}" for line in json.dumps(conf, indent=2, sort_keys=True).split("\n")
            ]
            lines += ["  ```", ""]
    return [*lines, ""]


def readme_text(
    manifest: Mapping[str, Any],
    sections: Sequence[TableSection],
    plots: Sequence[PlotLink],
    failed_jobs: Sequence[Mapping[str, Any]] = (),
    files: Mapping[str, str] | None = None,
    localizer_order: Sequence[str] = (),
) -> str:
    """The README.md of a run folder.

    Args:
        manifest: ``run.json``.
        sections: the tables of each job set.
        plots: the plots written, in display order.
        failed_jobs: rows with dataset, scene, localizer, seed, message.
        files: the table files written (relative name -> what it holds).
        localizer_order: the tables' column order, for the configuration list.
    """
    lines = _heading_lines(manifest, sections)
    lines += _table_lines(sections)
    lines += _note_lines(manifest, failed_jobs)
    lines += _plot_lines(plots)
    lines += _configuration_lines(manifest, localizer_order)
    lines += _regenerate_lines(files)
    return "\n".join(lines)


def _heading_lines(manifest: Mapping[str, Any], sections: Sequence[TableSection]) -> list[str]:
    """The title, the run's facts (created, version, times) and its command."""
    dataset = manifest.get("dataset") or ", ".join(s.title for s in sections)
    lines = [f"# locbench run: {dataset}", ""]
    facts = []
    if manifest.get("created"):
        facts.append(f"created {manifest['created']}")
    if manifest.get("locbench_version"):
        facts.append(f"locbench {manifest['locbench_version']}")
    if manifest.get("wall_s") is not None:
        facts.append(f"wall time {float(manifest['wall_s']):.1f} s")
    if manifest.get("job_s") is not None:  # survives reruns that reuse every job
        facts.append(f"the jobs took {float(manifest['job_s']):.1f} s to fit and localize")
    if facts:
        text = "; ".join(facts)
        lines += [text[0].upper() + text[1:] + ".", ""]
    if manifest.get("command"):
        lines += ["Command:", "", "```", _command(manifest["command"]), "```", ""]
    return lines


def _table_lines(sections: Sequence[TableSection]) -> list[str]:
    """Results (the paper tables), the published numbers' legends and the wide tables;
    a heading per job set when there are several."""
    lines = ["## Results", ""]
    for section in sections:
        if len(sections) > 1:
            lines += [f"### {section.title}", ""]
        lines += [section.table_md.rstrip("\n"), "", section.caption, ""]
    if any(section.legend for section in sections):
        lines += ["## Published numbers", ""]
        for section in sections:
            if section.legend:
                if len(sections) > 1:
                    lines += [f"### {section.title}", ""]
                lines += list(section.legend)
    lines += ["## Details", ""]
    for section in sections:
        if len(sections) > 1:
            lines += [f"### {section.title}", ""]
        lines += [section.details_md.rstrip("\n"), "", section.details_caption, ""]
    return lines


def _note_lines(manifest: Mapping[str, Any], failed_jobs: Sequence[Mapping[str, Any]]) -> list[str]:
    """The Notes section (the manifest's notes, dropped frames, ground truth sources,
    unusable and failed jobs); nothing when there is none."""
    notes = [*(manifest.get("notes") or []), *_dropped_frame_notes(manifest)]
    gt_files = manifest.get("ground_truth_files") or {}
    for scene, what in (manifest.get("ground_truth") or {}).items():
        notes.append(
            f"ground truth of {scene}: {what}"
            + (f" ({gt_files[scene]})" if scene in gt_files else "")
        )
    for job in manifest.get("unusable_jobs") or []:
        notes.append(f"unusable job left out: {job.get('job_id')}: {job.get('reason')}")
    if not (notes or failed_jobs):
        return []
    lines = ["## Notes", ""]
    lines += [f"- {note}" for note in notes]
    for job in failed_jobs:
        message = str(job.get("message") or "no message").strip().replace("\n", " ")
        lines.append(
            f"- failed: {job['dataset']} / {job['scene']} / {job['localizer']} "
            f"/ seed {job['seed']}: {message}"
        )
    lines.append("")
    return lines


def _plot_lines(plots: Sequence[PlotLink]) -> list[str]:
    """The Plots section, a heading per plot section; nothing without plots."""
    if not plots:
        return []
    lines = [
        "## Plots",
        "",
        "Error CDFs: the fraction of all queries with an error at most x (log x); a "
        "curve ends at the localized fraction. Trajectories: top view in the plane of "
        "the two largest principal axes of the scene's ground-truth camera centres; "
        "frames that were not localized are not drawn and are counted in the legend.",
        "",
    ]
    current = None
    for plot in plots:
        if plot.section != current:
            lines += [f"### {plot.section}", ""]
            current = plot.section
        lines += [f"![{plot.caption}]({plot.path})", "", f"*{plot.caption}*", ""]
    return lines


def _configuration_lines(manifest: Mapping[str, Any], localizer_order: Sequence[str]) -> list[str]:
    """The Configuration section: run options, localizers, machine and versions."""
    lines = ["## Configuration", ""]
    config = {
        key: manifest[key]
        for key in ("dataset", "scenes", "seeds", "preset", "device", "reference", "thresholds")
        if manifest.get(key) is not None
    }
    lines += _key_values(config)
    lines += ["### Localizers", ""]
    lines += _localizer_configs(manifest.get("localizers"), localizer_order)
    lines += ["### Machine", ""]
    lines += _key_values(manifest.get("machine") or {})
    lines += ["### Versions", ""]
    lines += _key_values(manifest.get("versions") or {})
    return lines


def _regenerate_lines(files: Mapping[str, str] | None) -> list[str]:
    """The files written (when given) and how to re-render the folder."""
    lines = ["## Files and how to regenerate", ""]
    if files:
        lines += [f"- `{name}`: {what}" for name, what in files.items()]
        lines += [
            "- `metrics.csv`: one row per job (the columns users script against)",
            "- `run.json`: the run manifest; `jobs/<job>/`: per-frame predictions and metrics, "
            "and `poses.txt`, the localized poses as `name qw qx qy qz tx ty tz` "
            "(camera-from-world) for other tools or `locbench evaluate`",
            "",
        ]
    lines += [
        "Every table and plot here is re-rendered from the saved files alone by",
        "",
        "```",
        "locbench report RUN_DIR",
        "```",
        "",
        "with RUN_DIR this folder; the command above reruns the experiment itself.",
        "",
    ]
    return lines


def _dropped_frame_notes(manifest: dict) -> list[str]:
    """One note per scene whose loader left listed frames out (e.g. broken labels)."""
    notes = []
    for scene, splits in sorted((manifest.get("dropped_frames") or {}).items()):
        for split, names in sorted(splits.items()):
            notes.append(
                f"{scene}: {len(names)} listed {split} frame(s) left out by the loader "
                f"(broken labels), not counted as queries: {', '.join(names)}"
            )
    return notes
