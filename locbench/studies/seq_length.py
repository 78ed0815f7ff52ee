"""``locbench study seq-length``: the LSTM models' window length T against accuracy.

One variant per T and test windowing (``runs/T<k>``: sliding causal windows, shorter
at a walk's start; ``runs/T<k>-blocks``: consecutive blocks of T frames, the state
reset at each, as the paper's Fig. 6 suggests; both from one fitted model): the LSTM
and LSTM-Reg trained with windows of T frames. Every T is trained on the same number
of windows per epoch (``windows_per_epoch`` stride-1 windows drawn at random, same
batch size), so that T does not also change the number of Adam steps.
The report has errors against T and the top-view trajectories per T (the paper's
figure on T = 2, 4, 5, 10).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from locbench import run_statistics
from locbench.datasets.synthetic import scene_name
from locbench.errors import ConfigError
from locbench.jobs import job_id
from locbench.report.plots import localizer_color, plot_trajectory, top_view
from locbench.runfolder import (
    load_run,
    prediction_centres,
    read_job_predictions,
    run_block,
    run_query_errors,
)
from locbench.runner import RunResult
from locbench.studies import formatting, output, pipeline
from locbench.studies.configuration import (
    MINIATURE_LOCALIZERS,
    MINIATURE_SCENE,
    STUDY_SCENE,
    StudyContext,
    check_localizers,
    sweep_values,
    test_windowings,
)
from locbench.studies.findings import (
    PAIRED_RULE,
    brief_verdict,
    compare_cells,
    decide,
    family_note,
    seed_medians,
    windowing_comparisons,
    windowing_lines,
)

name = "seq-length"
description = "window length T in {2, 3, 4, 5, 10} for the LSTM models: errors and trajectories"
default_conf: dict[str, Any] = {
    "windows": [2, 3, 4, 5, 10],
    "localizers": ["lstm", "lstm-reg"],
    "world": "urban-canyon",
    "camera": "perspective-90",
    "scene": STUDY_SCENE,
    "test_windows": ["sliding", "blocks"],  # the first one's variants carry the findings
    # training windows per epoch for every T: 4 walks x 40 frames / 3, what T = 3's
    # non-overlapping windows give (train.windows_per_epoch; 0: those, fewer at larger T)
    "windows_per_epoch": 53,
}
presets: dict[str, dict[str, Any]] = {
    "full": {},
    "miniature": {
        "conf": {"windows": [2, 4], "scene": MINIATURE_SCENE, "windows_per_epoch": 4},
        "localizers": MINIATURE_LOCALIZERS,
    },
}


def label(window: int, test_windows: str = "sliding") -> str:
    return f"T{window}" if test_windows == "sliding" else f"T{window}-{test_windows}"


def error_figure(
    per_window: dict[int, pd.DataFrame],
    conf: Mapping[str, Any],
    scene: str,
    dashed: dict[int, pd.DataFrame] | None = None,
) -> Figure:
    """Median translation and rotation error (mean over seeds) against T; ``dashed``:
    another test windowing's metrics, drawn dashed."""
    figure = Figure(figsize=(9, 3.4))
    axes = [figure.add_subplot(1, 2, i + 1) for i in range(2)]
    windows = sorted(per_window)
    for i, localizer in enumerate(conf["localizers"]):
        for ax, column, unit in zip(
            axes, ("median_translation_m", "median_rotation_deg"), ("m", "°"), strict=True
        ):
            for metrics, style, tag in ((per_window, "o-", ""), (dashed, "s--", " (blocks)")):
                if not metrics:
                    continue
                values = []
                for window in windows:
                    rows = metrics[window]
                    rows = rows[(rows["localizer"] == localizer) & (rows["scene"] == scene)]
                    done = rows["status"] == "done"
                    mean = rows.loc[done, column].mean() if done.all() and len(rows) else np.nan
                    values.append(mean)
                ax.plot(windows, values, style, color=localizer_color(i), label=localizer + tag)
            ax.set_xlabel("window length T (frames)")
            ax.set_ylabel(f"median error ({unit})")
            ax.set_xticks(windows)
            ax.grid(alpha=0.3)
    axes[0].set_title("translation")
    axes[1].set_title("rotation")
    axes[0].legend(fontsize=8)
    figure.tight_layout()
    return figure


def trajectory_figure(
    run_dirs: dict[int, Path], conf: Mapping[str, Any], scene: str, seed: int
) -> Figure:
    """Top views of the first test walk per T: ground truth and each localizer's estimate."""
    windows = sorted(run_dirs)
    figure = Figure(figsize=(9, 1.9 * len(windows) + 0.6))
    for k, window in enumerate(windows):  # one row per T: walks are long and narrow
        ax = figure.add_subplot(len(windows), 1, k + 1)
        drawn = False
        for i, localizer in enumerate(conf["localizers"]):
            frame = read_job_predictions(
                run_dirs[window], job_id("synthetic", scene, localizer, seed)
            )
            if frame is None or frame.empty:
                continue
            first = frame[frame["sequence"] == frame["sequence"].iloc[0]]
            gt = prediction_centres(first, "gt_")
            plot_trajectory(ax, gt, prediction_centres(first), top_view(gt), localizer,
                            color=localizer_color(i), draw_ground_truth=not drawn)  # fmt: skip
            drawn = True
        ax.set_title(f"T = {window}", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_ylabel("m")
        if k == 0:
            ax.legend(fontsize=6, loc="upper right", ncol=3)
    figure.tight_layout()
    return figure


def check(conf: Mapping[str, Any]) -> None:
    """Window lengths >= 1 each once, localizers that load, each once, the test windowings known,
    ``windows_per_epoch`` >= 0."""
    sweep_values(conf, "windows", int, 1)
    check_localizers(conf["localizers"])
    test_windowings(conf)
    if int(conf["windows_per_epoch"]) < 0:
        raise ConfigError("option --set windows_per_epoch: must be >= 0")


def variants(conf: Mapping[str, Any]) -> pipeline.Variants:
    """One variant per T and test windowing, every T on as many windows per epoch."""
    scene = scene_name(conf["world"], conf["camera"])
    options = {
        label(w, tw): {
            localizer: {
                "window": w,
                "test_windows": tw,  # a query option: both windowings share one fit
                "train": {"windows_per_epoch": int(conf["windows_per_epoch"])},
            }
            for localizer in conf["localizers"]
        }
        for w in [int(w) for w in conf["windows"]]
        for tw in test_windowings(conf)
    }
    localizers = tuple(conf["localizers"])
    return pipeline.Variants(
        tuple(pipeline.Variant(k, (scene,), localizers, v) for k, v in options.items()),
        sweep="T",
    )


@dataclass(frozen=True)
class Windows:
    """What the variant folders hold.

    Attributes:
        windows: the window lengths T, in the study's order.
        windowings: the test windowings; the first one's variants carry the findings.
        runs: variant label -> its run folder.
        metrics: test windowing -> T -> the variant's ``metrics.csv``.
        errors: test windowing -> T -> the per-query errors of the variant's cells (the
            table's ≈ marks).
        blocks: test windowing -> T -> the variant's moving-block length, frames.
    """

    conf: Mapping[str, Any]
    context: StudyContext
    results: tuple[RunResult, ...]
    scene: str
    windows: list[int]
    windowings: list[str]
    runs: dict[str, Path]
    metrics: dict[str, dict[int, pd.DataFrame]]
    errors: dict[str, dict[int, run_statistics.CellErrors]]
    blocks: dict[str, dict[int, int | str]]

    def run_dirs(self, windowing: str | None = None) -> dict[int, Path]:
        """T -> the run folder of ``windowing`` (default: the findings' one)."""
        windowing = windowing or self.windowings[0]
        return {w: self.runs[label(w, windowing)] for w in self.windows}


def measure(
    conf: Mapping[str, Any], context: StudyContext, results: Sequence[RunResult]
) -> Windows:
    """Every variant's metrics, by test windowing and T."""
    windows = [int(w) for w in conf["windows"]]
    windowings = test_windowings(conf)
    labels = [label(w, tw) for w in windows for tw in windowings]
    runs = dict(zip(dict.fromkeys(labels), (r.run_dir for r in results), strict=True))
    scene = scene_name(conf["world"], conf["camera"])
    job_set = run_statistics.JobSet(
        "synthetic", (scene,), tuple(conf["localizers"]), tuple(context.seeds)
    )
    files = {k: load_run(run_dir) for k, run_dir in runs.items()}
    metrics, errors, blocks = {}, {}, {}
    for tw in windowings:
        variants = {w: files[label(w, tw)] for w in windows}
        metrics[tw] = {w: run.metrics for w, run in variants.items()}
        errors[tw] = {w: run_query_errors(run, job_set) for w, run in variants.items()}
        blocks[tw] = {w: run_block(run) for w, run in variants.items()}
    return Windows(
        conf, context, tuple(results), scene, windows, windowings, runs, metrics, errors, blocks
    )


def make_tables(m: Windows) -> pipeline.Tables:
    """The cells per T and test windowing, the errors against T, the trajectories."""
    rows = [(w, tw) for tw in m.windowings for w in m.windows]
    localizers = list(m.conf["localizers"])
    cells = [
        formatting.cell_texts(
            m.metrics[tw][w], m.scene, localizers, m.context.seeds, m.errors[tw][w],
            m.blocks[tw][w],
        )
        for w, tw in rows
    ]  # fmt: skip
    table = pd.DataFrame(
        {
            "T": [str(w) for w, _ in rows],
            "test windows": [tw for _, tw in rows],
            **{localizer: [row[i] for row in cells] for i, localizer in enumerate(localizers)},
        }
    )
    numbers = pd.concat(
        [m.metrics[tw][w].assign(window=w, test_windows=tw) for w, tw in rows],
        ignore_index=True,
    )[["window", "test_windows", "scene", "localizer", "seed", "status",
       "median_translation_m",
       "median_rotation_deg", "localized_fraction", "median_translation_ci_low_m",
       "median_translation_ci_high_m"]]  # fmt: skip
    dashed = m.metrics.get("blocks") if m.windowings[0] != "blocks" else None
    per_window = m.metrics[m.windowings[0]]
    caption = f"{m.scene}: {description}"
    return pipeline.Tables(
        {
            "table.md": formatting.markdown_table(table),
            "table.tex": formatting.latex_table(table, caption, "tab:seq-length"),
            "table.csv": numbers.to_csv(index=False, lineterminator="\n"),
        },
        {
            "errors_by_window.png": error_figure(per_window, m.conf, m.scene, dashed),
            "trajectories_by_window.png": trajectory_figure(
                m.run_dirs(), m.conf, m.scene, m.context.seeds[0]
            ),
        },
    )


def _reference(windows: Sequence[int]) -> int:
    """The T every other is compared with: the paper's T = 3 when swept."""
    return 3 if 3 in windows else windows[0]


def family(conf: Mapping[str, Any]) -> str:
    """The README's sentence naming the study's family of comparisons."""
    windows, localizers = [int(w) for w in conf["windows"]], list(conf["localizers"])
    windowings = test_windowings(conf)
    against_t = len(localizers) * (len(windows) - 1)
    against_windows = len(windows) * (len(windowings) - 1) * len(localizers)
    which = f"per LSTM, each T against T = {_reference(windows)} ({against_t})"
    if against_windows:
        which += (
            f"; per T and LSTM, {', '.join(windowings[1:])} windows against "
            f"{windowings[0]} ({against_windows})"
        )
    return family_note(which, against_t + against_windows)


def make_findings(m: Windows) -> list[str]:
    """Per LSTM: the T with the lowest median, every T against the paper's T = 3; then per
    T, the other test windowings against the findings' one: all one family, decided by
    the paired rule and Holm's correction."""
    run_dirs, per_window, windows = m.run_dirs(), m.metrics[m.windowings[0]], m.windows
    reference = _reference(windows)
    others = [w for w in windows if w != reference]
    against_t = {
        (localizer, w): compare_cells(
            run_dirs[reference], (localizer, m.scene), (localizer, m.scene), run_dirs[w]
        )
        for localizer in m.conf["localizers"]
        for w in others
    }
    by_windowing = {
        w: windowing_comparisons(
            run_dirs[w],
            {tw: m.runs[label(w, tw)] for tw in m.windowings[1:]},
            m.conf["localizers"],
            m.scene,
        )
        for w in windows
    }
    comparisons = [*against_t.values(), *(c for w in windows for *_, c in by_windowing[w])]
    decided = iter(decide(comparisons))
    findings = {key: next(decided) for key in against_t}
    found = []
    for localizer in m.conf["localizers"]:
        medians = {w: np.mean(seed_medians(per_window[w], localizer)) for w in windows}
        best = min(windows, key=medians.__getitem__)
        against = [
            f"T = {w} {findings[localizer, w].comparison.median_b_m:.2f} m "
            f"({brief_verdict(findings[localizer, w])})"
            for w in others
        ]
        line = f"{localizer}: lowest median translation error at T = {best}"
        if against:  # a finding only where the paired rule separates it
            base = medians[reference]
            line += f"; against the paper's T = {reference} ({base:.2f} m): " + "; ".join(against)
        found.append(line + ".")
    for w in windows:  # the other windowings against the findings' one, per T
        compared = by_windowing[w]
        found += windowing_lines(
            compared,
            [next(decided) for _ in compared],
            base=m.windowings[0],
            prefix=f"T = {w}, ",
        )
    return found


def make_readme(m: Windows, tables: pipeline.Tables, found: list[str]) -> str:
    """The study's README: the table, the findings, the plots."""
    localizers = m.conf["localizers"]
    return "\n".join(
        [
            output.readme_header(
                "Study: sequence length",
                f"{description[0].upper()}{description[1:]}, on `{m.scene}`. Only the window "
                "length changes between variants (`runs/T<k>`), and the test windowing "
                "(`runs/T<k>-blocks`: blocks of T frames, the LSTM state reset at each; "
                "`runs/T<k>`: sliding causal windows); every T is trained on "
                f"{m.conf['windows_per_epoch']} randomly drawn windows per epoch, so on as "
                "many Adam steps. The findings are for the "
                f"{m.windowings[0]} windows.",
                m.context,
                m.results,
            ),
            "## Errors against T\n",
            tables.files["table.md"],
            f"{formatting.cell_note(m.context.seeds, average=False, marks=len(localizers) > 1)} "
            f"{PAIRED_RULE} {family(m.conf)}\n",
            *[f"- {line}" for line in found],
            *[f"- failed: {line}" for line in output.failed_notes(m.results)],
            "\n![errors against T](plots/errors_by_window.png)\n",
            "## Trajectories per T (first test walk, top view)\n",
            "![trajectories per T](plots/trajectories_by_window.png)\n",
        ]
    )


steps = pipeline.Pipeline(check, variants, measure, make_tables, make_findings, make_readme)
