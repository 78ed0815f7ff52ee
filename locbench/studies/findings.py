"""A study's findings: cells compared by the paired rule, and the prose that states them.

A finding is stated only where :func:`locbench.run_statistics.paired_difference`
separates the two cells; :func:`verdict` and :func:`brief_verdict` say so, with the
interval, in the README's words.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from locbench import run_statistics
from locbench.runfolder import RunFiles, load_run, run_block, run_query_errors
from locbench.studies.configuration import WINDOWINGS


def seed_medians(metrics: pd.DataFrame, localizer: str, scene: str | None = None) -> np.ndarray:
    """Per-seed median translation errors (m) of a localizer; a failed job counts as inf."""
    rows = metrics[metrics["localizer"] == localizer]
    if scene is not None:
        rows = rows[rows["scene"] == scene]
    values = rows["median_translation_m"].to_numpy(dtype=float)
    return np.where(rows["status"].to_numpy() == "done", values, np.inf)


def cell_errors(
    run: RunFiles, localizer: str, scene: str, queries: Sequence[str] = ()
) -> run_statistics.QueryErrors | None:
    """The per-query translation errors of one cell of a variant (its loaded run folder,
    :func:`locbench.runfolder.load_run`), one row per seed: the finished jobs'
    predictions, and for a failed job a row of failures (inf m) over the cell's queries
    (else ``queries``). None when the cell has no job, or no query to count failures on."""
    rows = run.metrics[(run.metrics["localizer"] == localizer) & (run.metrics["scene"] == scene)]
    if not len(rows):
        return None
    dataset = str(rows["dataset"].iloc[0])
    job_set = run_statistics.JobSet(
        dataset, (scene,), (localizer,), tuple(int(s) for s in rows["seed"])
    )
    found = run_query_errors(run, job_set).get((scene, localizer))
    failed = sorted({int(s) for s in rows.loc[rows["status"] != "done", "seed"]})
    if not failed:
        return found
    names = found.queries if found is not None else tuple(queries)
    if not names:
        return None
    sequences = found.sequences if found is not None else tuple(q.split("/")[0] for q in names)
    errors = [
        *(found.errors if found is not None else []),
        *[np.full(len(names), np.inf)] * len(failed),
    ]
    seeds = (*(found.seeds if found is not None else ()), *failed)
    return run_statistics.QueryErrors(tuple(names), tuple(sequences), seeds, np.vstack(errors))


@dataclass(frozen=True)
class Comparison:
    """Cell b against cell a by the paired rule (:func:`locbench.run_statistics.paired_difference`).

    Attributes:
        median_a_m, median_b_m: each cell's mean over seeds of its median translation
            error (a failed job counts as inf).
        difference: the paired bootstrap of b - a; None when the cells cannot be paired
            (no predictions, different queries): then nothing is separated.
    """

    median_a_m: float
    median_b_m: float
    difference: run_statistics.PairedDifference | None

    @property
    def separated(self) -> bool:
        return self.difference is not None and self.difference.separated


def compare_cells(
    run_a: Path, a: tuple[str, str], b: tuple[str, str], run_b: Path | None = None
) -> Comparison:
    """Cell b (``(localizer, scene)``, of the variant folder ``run_b``, default ``run_a``)
    against cell a, by the paired moving-block bootstrap of the difference of their
    medians on the queries they share (the block length of ``run_a``'s tables). A failed
    cell is worse than any result and two failed cells do not differ, as the rule gives."""
    first = load_run(run_a)
    other = first if run_b is None else load_run(run_b)
    ma = float(np.mean(seed_medians(first.metrics, a[0], a[1])))
    mb = float(np.mean(seed_medians(other.metrics, b[0], b[1])))
    errors_a = cell_errors(first, *a)
    errors_b = cell_errors(other, *b, queries=errors_a.queries if errors_a else ())
    if errors_a is None and errors_b is not None:
        errors_a = cell_errors(first, *a, queries=errors_b.queries)
    if errors_a is None or errors_b is None:
        return Comparison(ma, mb, None)
    difference = run_statistics.paired_difference(errors_a, errors_b, block=run_block(first))
    return Comparison(ma, mb, difference)


def metres(value: float, signed: bool = False) -> str:
    """A length in metres for a finding: two decimals from 0.1 m up, below it two
    significant digits (sfm-sift's differences are millimetres); ``signed``: with + or -."""
    sign = "+" if signed else ""
    if value == 0 or not math.isfinite(value) or abs(value) >= 0.1:
        return f"{value:{sign}.2f}"
    return f"{value:{sign}.2g}"


def verdict(comparison: Comparison) -> str:
    """The paired rule's verdict on a comparison, with its interval, for a finding."""
    d = comparison.difference
    if d is None:
        return "not compared (the two cells share no queries): no finding"
    bounds = f"[{metres(d.low_m)}, {metres(d.high_m)}] m"
    interval = f"paired 95% interval of the difference {bounds}"
    if d.separated:
        return f"separated by the paired rule ({interval} excludes 0)"
    return f"not separated by the paired rule ({interval} contains 0): no finding"


def brief_verdict(comparison: Comparison) -> str:
    """The paired rule's verdict in a few words: the difference b - a, its interval, and
    whether it is separated (a finding) or not."""
    d = comparison.difference
    if d is None:
        return "not compared: no shared queries"
    word = "separated" if d.separated else "not separated"
    bounds = f"[{metres(d.low_m)}, {metres(d.high_m)}] m"
    return f"{metres(d.difference_m, signed=True)} m, paired 95% interval {bounds}, {word}"


def windowing_findings(
    base_run: Path,
    other_runs: Mapping[str, Path],
    localizers: Sequence[str],
    scene: str,
    base: str = "sliding",
    prefix: str = "",
) -> list[str]:
    """Each LSTM answering in another test windowing (name -> its variant folder) against
    the ``base`` windowing (``base_run``), from the same fits, by the paired rule over all
    test queries and the study's seeds; ``prefix`` starts each line."""
    lines = []
    for windows, other_run in other_runs.items():
        for localizer in localizers:
            c = compare_cells(base_run, (localizer, scene), (localizer, scene), other_run)
            lines.append(
                f"{prefix}{localizer}, {WINDOWINGS[windows]} against {WINDOWINGS[base]} "
                f"(same fits): {c.median_b_m:.2f} m against {c.median_a_m:.2f} m, "
                f"{verdict(c)}."
            )
    return lines


PAIRED_RULE = (
    "A finding is stated only when the paired rule separates it: both cells resampled at "
    "the same test queries, in blocks of consecutive frames within each test walk, and "
    "the 95% bootstrap interval of the difference of their medians (each the mean of its "
    "per-seed medians) excludes 0."
)
