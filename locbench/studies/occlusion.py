"""``locbench study occlusion``: a passing car (indoors: a person) in every test walk.

The training walks are the default scene's; in the middle of each test walk a
vehicle crosses close in front of the camera for a few frames. The report shows
the per-frame translation error over time of every localizer and the LSTM's
median input-gate activation over time, the occluded frames shaded (the paper's
gate figure), and the median errors on occluded and on clear frames. The LSTMs
answer twice from one fitted model: with sliding causal windows (``runs/occluded``)
and with blocks of T frames, the state reset at each (``runs/occluded-blocks``, the
rows ``<name> (blocks)``), as the paper's Fig. 6 suggests.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from locbench import run_statistics
from locbench.datasets.synthetic import WORLDS, scene_name
from locbench.datasets.synthetic.generator import scene_info
from locbench.errors import ConfigError, LocbenchError
from locbench.jobs import job_id
from locbench.localizer import load_localizer_class
from locbench.report import tables
from locbench.report.plots import localizer_color
from locbench.runfolder import RunFiles, load_run, read_job_predictions, run_block, run_query_errors
from locbench.runner import RunResult
from locbench.studies import formatting, output, pipeline
from locbench.studies.configuration import (
    MINIATURE_LOCALIZERS,
    MINIATURE_SCENE,
    STUDY_SCENE,
    StudyContext,
    check_localizers,
    check_names,
    test_windowings,
)
from locbench.studies.findings import (
    PAIRED_RULE,
    decide,
    family_note,
    windowing_comparisons,
    windowing_lines,
)
from locbench.studies.scenes import scene_folder

name = "occlusion"
description = "a test walk with a passing car: per-frame errors and the LSTM's input gate over time"
GATE_KEY = "input_gate_median"
default_conf: dict[str, Any] = {
    "world": "urban-canyon",
    "camera": "perspective-90",
    "localizers": ["posenet", "lstm", "lstm-reg", "sfm-sift", "retrieval"],
    "scene": {**STUDY_SCENE, "occluder": True, "occluder_frames": 6},
    # test windowings of the LSTMs (a query option: one fit); the first is the main run's
    "test_windows": ["sliding", "blocks"],
}
presets: dict[str, dict[str, Any]] = {
    "full": {},
    "miniature": {
        "conf": {
            "localizers": ["posenet", "lstm", "retrieval"],
            "scene": {**MINIATURE_SCENE, "occluder": True, "occluder_frames": 2},
        },
        "localizers": MINIATURE_LOCALIZERS,
    },
}


def gates(frame: pd.DataFrame) -> np.ndarray:
    """Per-frame median input-gate activation from a predictions table (NaN if absent)."""
    out = np.full(len(frame), np.nan)
    for i, text in enumerate(frame["info"].fillna("{}")):
        value = json.loads(text or "{}").get(GATE_KEY)
        if isinstance(value, int | float):
            out[i] = float(value)
    return out


def occlusion_table(
    predictions: dict[str, pd.DataFrame], occluded: set[str], localizers: list[str]
) -> pd.DataFrame:
    """Median translation / rotation error (all queries: failures count as inf / 180°) on
    the occluded frames and on the clear ones, per localizer, and for an LSTM the median
    over those frames of its per-frame median input-gate activation."""
    rows = []
    for localizer in localizers:
        frame = predictions.get(localizer)
        if frame is None:
            rows.append({"Localizer": localizer, "occluded frames": "—", "clear frames": "—"})
            continue
        mask = frame["frame"].isin(occluded).to_numpy()
        row = {"Localizer": localizer}
        for label, part in (("occluded frames", frame[mask]), ("clear frames", frame[~mask])):
            t = part["translation_error_m"].to_numpy(dtype=float)
            r = part["rotation_error_deg"].to_numpy(dtype=float)
            row[label] = (
                formatting.format_pair(float(np.median(t)), float(np.median(r))) if len(t) else "—"
            )
        row["occluded / clear (translation)"] = _ratio(frame, mask)
        gate = gates(frame)
        if np.isfinite(gate).any() and mask.any() and not mask.all():
            row["median input gate, occluded / clear"] = (
                f"{np.nanmedian(gate[mask]):.3f} / {np.nanmedian(gate[~mask]):.3f}"
            )
        else:
            row["median input gate, occluded / clear"] = "—"
        rows.append(row)
    return pd.DataFrame(rows)


PAPER_GATE = (
    "The paper (its qualitative analysis of KingsCollege sequence 2, frames 33 and 34, and "
    "its input-gate figure) observes that while a passing car fills the view the LSTM's "
    "input gate produces an unusually *high* median activation, so it 'admits' more data "
    "than usual where the optimal reaction would admit none; having compared the features "
    "of its ImageNet-pretrained GoogLeNet with those of a network trained from scratch, it "
    "blames the pretraining (the backbone was conditioned on car-like concepts that "
    "confuse the LSTM)."
)


def gate_findings(
    predictions: Mapping[str, Mapping[int, pd.DataFrame]],
    occluded: set[str],
    weights: Mapping[str, str],
) -> list[str]:
    """Per localizer with an input gate: the median gate on occluded and on clear frames
    (mean over seeds), how many seeds have it higher while occluded, set against the
    paper's observation, and whether its backbone can test the paper's explanation.

    Args:
        predictions: localizer -> seed -> predictions table.
        occluded: the occluded frames' names.
        weights: localizer -> its backbone weights as the run notes them.
    """
    lines = []
    for localizer, by_seed in predictions.items():
        pairs = []
        for frame in by_seed.values():
            gate, mask = gates(frame), frame["frame"].isin(occluded).to_numpy()
            if np.isfinite(gate).any() and mask.any() and not mask.all():
                pairs.append((np.nanmedian(gate[mask]), np.nanmedian(gate[~mask])))
        if not pairs:
            continue
        on, off = np.mean(pairs, axis=0)
        higher = sum(a > b for a, b in pairs)
        if higher == len(pairs) and len(pairs) >= 3:
            agree = "higher while occluded in every seed, the direction the paper observed"
        elif higher == 0 and len(pairs) >= 3:
            agree = "lower while occluded in every seed, the opposite of the paper's observation"
        else:
            agree = (
                f"higher while occluded in {higher} of {len(pairs)} seed(s): no consistent "
                "direction, so neither the paper's observation nor its opposite is reproduced"
            )
        line = (
            f"{localizer}: median input gate {on:.3f} on occluded against {off:.3f} on clear "
            f"frames (mean over {len(pairs)} seed(s)); {agree}."
        )
        source = weights.get(localizer, "")
        if "random" in source:
            line += (
                " Its backbone is randomly initialized, so this run cannot test the paper's "
                "explanation, which is about ImageNet pretraining."
            )
        elif source:
            line += f" Backbone: {source}; the paper's from-scratch comparison is not run here."
        lines.append(line)
    return lines


def _backbone_weights(notes: Sequence[str]) -> dict[str, str]:
    """localizer -> its ``backbone_weights`` note in ``run.json`` (what weights it used)."""
    out = {}
    for note in notes:
        localizer, _, rest = str(note).partition(": ")
        key, _, value = rest.partition(": ")
        if key == "backbone_weights":
            out[localizer] = value
    return out


def _ratio(frame: pd.DataFrame, mask: np.ndarray) -> str:
    t = frame["translation_error_m"].to_numpy(dtype=float)
    if not mask.any() or mask.all():
        return "—"
    occluded, clear = float(np.median(t[mask])), float(np.median(t[~mask]))
    if not (np.isfinite(occluded) and np.isfinite(clear)) or clear == 0:
        return "—"
    return f"{occluded / clear:.2f}x"


def timeline_figure(
    predictions: dict[str, pd.DataFrame], occluded: set[str], localizers: list[str]
) -> Figure:
    """Per test walk: translation error over time (top) and the LSTM input gate (bottom),
    occluded frames shaded."""
    first = next(iter(predictions.values()))
    sequences = list(dict.fromkeys(first["sequence"]))
    figure = Figure(figsize=(5.5 * len(sequences), 5.2))
    for s, sequence in enumerate(sequences):
        top = figure.add_subplot(2, len(sequences), s + 1)
        bottom = figure.add_subplot(2, len(sequences), len(sequences) + s + 1, sharex=top)
        shaded = False
        for i, localizer in enumerate(localizers):
            frame = predictions.get(localizer)
            if frame is None:
                continue
            walk = frame[frame["sequence"] == sequence]
            steps = np.arange(len(walk))
            errors = walk["translation_error_m"].to_numpy(dtype=float)
            top.plot(steps, np.where(np.isfinite(errors), errors, np.nan), "-",
                     color=localizer_color(i), lw=1, label=localizer)  # fmt: skip
            gate = gates(walk)
            if np.isfinite(gate).any():
                bottom.plot(steps, gate, "-", color=localizer_color(i), lw=1, label=localizer)
            if not shaded:
                for k in np.flatnonzero(walk["frame"].isin(occluded).to_numpy()):
                    for ax in (top, bottom):
                        ax.axvspan(k - 0.5, k + 0.5, color="0.85", lw=0)
                shaded = True
        top.set_yscale("log")
        top.set_ylabel("translation error (m)")
        top.set_title(f"{sequence} (shaded: occluded frames)")
        top.grid(alpha=0.3)
        bottom.set_ylabel("median input gate")
        bottom.set_xlabel("frame")
        bottom.grid(alpha=0.3)
        if s == 0:
            top.legend(fontsize=7)
            if bottom.lines:
                bottom.legend(fontsize=7)
    figure.tight_layout()
    return figure


def check(conf: Mapping[str, Any]) -> None:
    """A known world, an occluder in the scene, localizers that load, each once, known
    test windowings."""
    check_names("world", [conf["world"]], WORLDS)
    if not conf["scene"]["occluder"]:
        raise ConfigError("option --set scene.occluder: the occlusion study needs True")
    check_localizers(conf["localizers"])
    test_windowings(conf)


def temporal_localizers(conf: Mapping[str, Any]) -> list[str]:
    """The study's localizers that answer in test windows (the LSTMs)."""
    return [n for n in conf["localizers"] if "test_windows" in load_localizer_class(n).default_conf]


def variants(conf: Mapping[str, Any]) -> pipeline.Variants:
    """``occluded`` (every localizer, the first test windowing), then one variant of the
    LSTMs per other test windowing, from the same fits."""
    scene = scene_name(conf["world"], conf["camera"])
    localizers = tuple(conf["localizers"])
    temporal = temporal_localizers(conf)
    return pipeline.Variants(
        tuple(
            pipeline.Variant(
                "occluded" if k == 0 else f"occluded-{tw}",
                (scene,),
                localizers if k == 0 else tuple(temporal),
                {n: {"test_windows": tw} for n in temporal},
            )
            for k, tw in enumerate(test_windowings(conf))
            if k == 0 or temporal
        )
    )


@dataclass(frozen=True)
class Occlusion:
    """What the variant folders hold.

    Attributes:
        run: the main variant (``occluded``), loaded.
        others: test windowing -> the LSTMs' variant of it.
        info: the scene's ``locbench_scene.json`` (its occluded frames and coverage).
        occluded: the occluded frames' names, over every test walk.
        by_seed: localizer -> seed -> its predictions in the main variant.
        rows: the tables' rows: the main variant's localizers, then
            ``<name> (<windowing>)`` of the other windowings that have predictions.
        predictions: row -> the first seed's predictions (absent: none).
    """

    conf: Mapping[str, Any]
    context: StudyContext
    results: tuple[RunResult, ...]
    scene: str
    temporal: list[str]
    run: RunFiles
    others: dict[str, Path]
    info: Mapping[str, Any]
    occluded: set[str]
    by_seed: dict[str, dict[int, pd.DataFrame]]
    rows: list[str]
    predictions: dict[str, pd.DataFrame]


def measure(
    conf: Mapping[str, Any], context: StudyContext, results: Sequence[RunResult]
) -> Occlusion:
    """The scene's occluded frames and every localizer's predictions."""
    scene = scene_name(conf["world"], conf["camera"])
    windowings, temporal = test_windowings(conf), temporal_localizers(conf)
    result, *others = results
    info = scene_facts(context, conf, scene)
    occluded = {f for frames in (info.get("occluded_frames") or {}).values() for f in frames}
    seed = context.seeds[0]
    by_seed: dict[str, dict[int, pd.DataFrame]] = {}
    for localizer in conf["localizers"]:
        for s in context.seeds:
            frame = read_job_predictions(result.run_dir, job_id("synthetic", scene, localizer, s))
            if frame is not None and not frame.empty:
                by_seed.setdefault(localizer, {})[s] = frame
    predictions = {name: f[seed] for name, f in by_seed.items() if seed in f}
    rows = list(conf["localizers"])
    for tw, other in zip(windowings[1:], others, strict=False):
        for localizer in temporal:  # the other windowing's rows after the main run's
            frame = read_job_predictions(other.run_dir, job_id("synthetic", scene, localizer, seed))
            if frame is not None and not frame.empty:
                predictions[f"{localizer} ({tw})"] = frame
                rows.append(f"{localizer} ({tw})")
    if not predictions:
        raise LocbenchError("occlusion study: no localizer produced predictions")
    by_windows = {tw: o.run_dir for tw, o in zip(windowings[1:], others, strict=False)}
    return Occlusion(conf, context, tuple(results), scene, temporal, load_run(result.run_dir),
                     by_windows, info, occluded, by_seed, rows, predictions)  # fmt: skip


def scene_facts(context: StudyContext, conf: Mapping[str, Any], scene: str) -> Mapping[str, Any]:
    """The scene's occluded frames and occluder coverage: its ``locbench_scene.json``, or
    when the study is decided again from its folder, as its ``study.json`` recorded them
    (:func:`facts`), so the scene need not be on disk."""
    if context.recorded is not None:
        return {k: context.recorded.get(k) or {} for k in ("occluded_frames", "occluder_coverage")}
    return scene_info(scene_folder(context, conf["scene"], scene)) or {}


def make_tables(m: Occlusion) -> pipeline.Tables:
    """The paper table of the main variant, the occluded against clear frames of the first
    seed, and the errors and input gate over time."""
    job_set = run_statistics.JobSet(
        "synthetic", (m.scene,), tuple(m.conf["localizers"]), tuple(m.context.seeds)
    )
    errors = run_query_errors(m.run, job_set)
    overall = tables.paper_table(
        run_statistics.summarize(m.run.metrics, job_set, errors, block=run_block(m.run))
    )
    split = occlusion_table(m.predictions, m.occluded, m.rows)
    md = (
        f"{formatting.markdown_table(overall)}\n{formatting.cell_note(m.context.seeds)}\n\n"
        f"Seed {m.context.seeds[0]}, occluded against clear test frames:\n\n"
        f"{formatting.markdown_table(split)}"
    )
    caption = f"{m.scene}: occluded vs clear"
    return pipeline.Tables(
        {
            "table.md": md,
            "table.tex": formatting.latex_table(split, caption, "tab:occ"),
            "table.csv": split.to_csv(index=False, lineterminator="\n"),
        },
        {"occlusion_timeline.png": timeline_figure(m.predictions, m.occluded, m.rows)},
    )


def make_findings(m: Occlusion) -> list[str]:
    """The input gate on occluded against clear frames, then the other test windowings
    against the first."""
    weights = _backbone_weights(m.run.manifest.get("notes") or [])
    found = gate_findings(m.by_seed, m.occluded, weights)
    compared = windowing_comparisons(m.run.run_dir, m.others, m.temporal, m.scene)
    found += windowing_lines(
        compared, decide([c for *_, c in compared]), base=test_windowings(m.conf)[0]
    )
    return found


def family(m: Occlusion) -> str:
    """The README's sentence naming the study's family of comparisons (the input-gate
    lines count seeds, they are not paired comparisons)."""
    windowings = test_windowings(m.conf)
    size = len(m.others) * len(m.temporal)
    which = (
        f"per LSTM, {', '.join(m.others)} windows against {windowings[0]}"
        if size
        else "none: no other test windowing"
    )
    return family_note(which, size)


def make_readme(m: Occlusion, tables: pipeline.Tables, found: list[str]) -> str:
    """The study's README: the tables, the paper's gate observation, the findings."""
    return "\n".join(
        [
            output.readme_header(
                "Study: occlusion",
                f"{description[0].upper()}{description[1:]}, on `{m.scene}` with an occluder "
                f"in every test walk ({len(m.occluded)} occluded frames in all, occluder "
                "coverage per frame in `study.json`).",
                m.context,
                m.results,
            ),
            "## Errors\n",
            tables.files["table.md"],
            *[f"- failed: {line}" for line in output.failed_notes(m.results)],
            "\n## Errors and input gate over time\n",
            "The LSTM's input gate i_t decides how much of frame t enters its memory. "
            f"{PAPER_GATE}\n",
            f"The test windowings are compared by the paired rule. {PAIRED_RULE} {family(m)}\n",
            "Measured here:\n",
            *[f"- {line}" for line in found],
            "",
            "![errors and input gate over time](plots/occlusion_timeline.png)\n",
        ]
    )


def facts(m: Occlusion) -> dict[str, Any]:
    """The occluded frames per test walk and the occluder's coverage, for ``study.json``."""
    return {
        "occluded_frames": m.info.get("occluded_frames") or {},
        "occluder_coverage": m.info.get("occluder_coverage", {}),
    }


steps = pipeline.Pipeline(check, variants, measure, make_tables, make_findings, make_readme, facts)
