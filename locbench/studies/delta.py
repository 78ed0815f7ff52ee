"""``locbench study delta``: the temporal-regularization weight δ swept on a log scale.

One variant per δ (``runs/delta<δ>``): LSTM-Reg trained with the loss term
δ||x_t - x_{t-1}|| (δ = 0 is the plain LSTM loss). The report has the median
errors against δ and the trajectory jitter, how far the estimated frame-to-frame
motion is from the true one, which the term is meant to reduce.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from locbench.datasets.synthetic import scene_name
from locbench.errors import ConfigError
from locbench.jobs import job_id
from locbench.runfolder import prediction_centres, read_job_predictions, read_metrics
from locbench.runner import RunResult
from locbench.studies import formatting, output, pipeline
from locbench.studies.configuration import (
    MINIATURE_LOCALIZERS,
    MINIATURE_SCENE,
    STUDY_SCENE,
    StudyContext,
    sweep_values,
)
from locbench.studies.findings import PAIRED_RULE, compare_cells, decide, family_note, verdict

name = "delta"
description = "the temporal-regularization weight δ of LSTM-Reg swept on a log scale"
LOCALIZER = "lstm-reg"
default_conf: dict[str, Any] = {
    "deltas": [0.0, 2e-4, 2e-3, 2e-2, 2e-1, 2.0],
    "world": "urban-canyon",
    "camera": "perspective-90",
    "scene": STUDY_SCENE,
}
presets: dict[str, dict[str, Any]] = {
    "full": {},
    "miniature": {
        "conf": {"deltas": [0.0, 2e-4, 2e-2], "scene": MINIATURE_SCENE},
        "localizers": MINIATURE_LOCALIZERS,
    },
}


def label(delta: float) -> str:
    return f"delta{delta:g}"


def jitter_m(predictions: pd.DataFrame) -> float:
    """Median over consecutive localized frame pairs of ||(ĉ_t - ĉ_{t-1}) - (c_t - c_{t-1})||,
    metres: how far the estimated motion is from the true motion (0 for an estimate that
    is off by a constant)."""
    steps = []
    for _, walk in predictions.groupby("sequence", sort=False):
        est, gt = prediction_centres(walk), prediction_centres(walk, "gt_")
        diff = np.linalg.norm(np.diff(est, axis=0) - np.diff(gt, axis=0), axis=1)
        steps.extend(diff[np.isfinite(diff)])
    return float(np.median(steps)) if steps else float("nan")


def sweep_figure(numbers: pd.DataFrame) -> Figure:
    """Median translation error and jitter against δ (log x); δ = 0 as a dashed line."""
    figure = Figure(figsize=(9, 3.4))
    for k, (column, title) in enumerate(
        (("median_translation_m", "median translation error (m)"), ("jitter_m", "jitter (m)"))
    ):
        ax = figure.add_subplot(1, 2, k + 1)
        means = numbers.groupby("delta")[column].mean()
        positive = means[means.index > 0]
        ax.plot(positive.index, positive.to_numpy(), "o-", color="#d62728", label="δ > 0")
        if 0.0 in means.index:
            ax.axhline(means.loc[0.0], color="0.4", ls="--", label="δ = 0")
        ax.set_xscale("log")
        ax.set_xlabel("δ")
        ax.set_ylabel(title)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    figure.tight_layout()
    return figure


def check(conf: Mapping[str, Any]) -> None:
    """The weights are numbers >= 0, each once, and tell apart in the variants' labels."""
    deltas = sweep_values(conf, "deltas", float, 0.0)
    folders: dict[str, float] = {}
    for delta in deltas:
        if label(delta) in folders:
            raise ConfigError(
                f"option --set deltas: {folders[label(delta)]!r} and {delta!r} would share "
                f"the variant folder runs/{label(delta)}"
            )
        folders[label(delta)] = delta


def variants(conf: Mapping[str, Any]) -> pipeline.Variants:
    """One variant per δ on the study's scene."""
    scene = scene_name(conf["world"], conf["camera"])
    options = {label(float(d)): {LOCALIZER: {"loss": {"delta": float(d)}}} for d in conf["deltas"]}
    return pipeline.Variants(
        tuple(pipeline.Variant(k, (scene,), (LOCALIZER,), v) for k, v in options.items()),
        sweep="δ",
    )


@dataclass(frozen=True)
class Sweep:
    """What the variant folders hold.

    Attributes:
        runs: δ -> its variant, in the study's order.
        numbers: one row per δ and seed: status, median errors (m, °), jitter (m).
        means: ``numbers``' mean over seeds per δ.
    """

    conf: Mapping[str, Any]
    context: StudyContext
    results: tuple[RunResult, ...]
    scene: str
    runs: dict[float, RunResult]
    numbers: pd.DataFrame
    means: pd.DataFrame


def measure(conf: Mapping[str, Any], context: StudyContext, results: Sequence[RunResult]) -> Sweep:
    """The per-seed errors and jitter of every δ, from its run folder."""
    deltas = [float(d) for d in conf["deltas"]]
    scene = scene_name(conf["world"], conf["camera"])
    rows = []
    for delta, result in zip(deltas, results, strict=True):
        metrics = read_metrics(result.run_dir)
        for seed in context.seeds:
            frame = read_job_predictions(
                result.run_dir, job_id("synthetic", scene, LOCALIZER, seed)
            )
            row = metrics[(metrics["seed"] == seed) & (metrics["localizer"] == LOCALIZER)]
            rows.append(
                {
                    "delta": delta,
                    "seed": seed,
                    "status": row["status"].iloc[0] if len(row) else "missing",
                    "median_translation_m": float(row["median_translation_m"].iloc[0])
                    if len(row) else np.nan,
                    "median_rotation_deg": float(row["median_rotation_deg"].iloc[0])
                    if len(row) else np.nan,
                    "jitter_m": jitter_m(frame) if frame is not None and len(frame) else np.nan,
                }
            )  # fmt: skip
    numbers = pd.DataFrame(rows)
    means = numbers.groupby("delta", sort=False).mean(numeric_only=True)
    runs = dict(zip(deltas, results, strict=True))
    return Sweep(conf, context, tuple(results), scene, runs, numbers, means)


def make_tables(sweep: Sweep) -> pipeline.Tables:
    """The cells and jitter per δ, and the sweep's plot."""
    deltas = [float(d) for d in sweep.conf["deltas"]]
    table = pd.DataFrame(
        {
            "δ": [f"{d:g}" for d in deltas],
            LOCALIZER: [
                formatting.cell_texts(
                    read_metrics(r.run_dir), sweep.scene, [LOCALIZER], sweep.context.seeds
                )[0]
                for r in sweep.results
            ],
            "jitter (m)": [f"{sweep.means.loc[d, 'jitter_m']:.2f}" for d in deltas],
        }
    )
    caption = f"{sweep.scene}: {description}"
    return pipeline.Tables(
        {
            "table.md": formatting.markdown_table(table),
            "table.tex": formatting.latex_table(table, caption, "tab:delta"),
            "table.csv": sweep.numbers.to_csv(index=False, lineterminator="\n"),
        },
        {"delta_sweep.png": sweep_figure(sweep.numbers)},
    )


def _baseline(deltas: Sequence[float]) -> float:
    """The δ every other is compared with: 0 (the plain LSTM loss) when swept."""
    return 0.0 if 0.0 in deltas else min(deltas)


def family(conf: Mapping[str, Any]) -> str:
    """The README's sentence naming the study's family of comparisons."""
    deltas = [float(d) for d in conf["deltas"]]
    baseline = _baseline(deltas)
    return family_note(
        f"each other δ against δ = {baseline:g}, {LOCALIZER}'s median translation error",
        len(deltas) - 1,
    )


def make_findings(sweep: Sweep) -> list[str]:
    """The lowest error's δ, every δ against the baseline by the paired rule, the jitter."""
    deltas = [float(d) for d in sweep.conf["deltas"]]
    means, runs, scene = sweep.means, sweep.runs, sweep.scene
    best = min(deltas, key=lambda d: means.loc[d, "median_translation_m"])
    found = [
        f"lowest median translation error at δ = {best:g} "
        f"({means.loc[best, 'median_translation_m']:.2f} m)"
    ]
    baseline = _baseline(deltas)
    # Every δ against the baseline, one family; "δ helps" or "δ hurts" only when the
    # paired rule separates the two in it.
    others = [d for d in deltas if d != baseline]
    comparisons = [
        compare_cells(
            runs[baseline].run_dir, (LOCALIZER, scene), (LOCALIZER, scene), runs[delta].run_dir
        )
        for delta in others
    ]
    for delta, finding in zip(others, decide(comparisons), strict=True):
        compared = finding.comparison
        gap = compared.median_b_m - compared.median_a_m
        line = f"δ = {delta:g} against δ = {baseline:g}: {gap:+.2f} m, {verdict(finding)}"
        if finding.separated:
            line = f"δ = {delta:g} {'lowers' if gap < 0 else 'raises'} the error: " + line
        found.append(line)
    found.append(
        f"jitter: {means.loc[baseline, 'jitter_m']:.2f} m at δ = {baseline:g}, "
        f"{means.loc[max(deltas), 'jitter_m']:.2f} m at δ = {max(deltas):g}"
    )
    return found


def make_readme(sweep: Sweep, tables: pipeline.Tables, found: list[str]) -> str:
    """The study's README: the table, the findings, the plot."""
    return "\n".join(
        [
            output.readme_header(
                "Study: temporal regularization weight",
                f"{description[0].upper()}{description[1:]}, on `{sweep.scene}` "
                "(the paper uses δ = 2e-4).",
                sweep.context,
                sweep.results,
            ),
            "## Errors and jitter against δ\n",
            tables.files["table.md"],
            # one localizer a row: nothing for bold and ≈ to mark (the δ are compared
            # with each other in the findings), and no Average row
            formatting.cell_note(sweep.context.seeds, average=False, marks=False)
            + " Jitter: median over consecutive frames of the distance "
            "between the estimated and the true frame-to-frame motion (m). "
            f"{PAIRED_RULE} {family(sweep.conf)}\n",
            *[f"- {line}" for line in found],
            *[f"- failed: {line}" for line in output.failed_notes(sweep.results)],
            "\n![errors and jitter against δ](plots/delta_sweep.png)\n",
        ]
    )


steps = pipeline.Pipeline(check, variants, measure, make_tables, make_findings, make_readme)
