"""A study's findings: cells compared by the paired rule, decided as a family, in words.

A study states many comparisons at once (:func:`compare_cells`); each has a two-sided
bootstrap p-value of its translation difference, and :func:`decide` corrects them as one
family by Holm's step-down method (:func:`locbench.run_statistics.holm`), so "separated"
means family-wise 5%: the chance that any stated finding of the study is noise is at
most 5%. :func:`verdict` and :func:`brief_verdict` say so, with the comparison's own
(unadjusted) 95% intervals.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from locbench import run_statistics, simulation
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
    """The per-query translation and rotation errors of one cell of a variant (its loaded
    run folder, :func:`locbench.runfolder.load_run`), one row per seed: the finished jobs'
    predictions, and for a failed job a row of failures (inf m, 180°) over the cell's
    queries (else ``queries``). None when the cell has no job, or no query to count
    failures on."""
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

    def with_failures(known: np.ndarray | None, failure: float) -> np.ndarray:
        failures = np.full((len(failed), len(names)), failure)
        return failures if known is None else np.vstack([known, failures])

    errors = with_failures(found.errors if found is not None else None, np.inf)
    rotations = with_failures(found.rotation_errors if found is not None else None, 180.0)
    seeds = (*(found.seeds if found is not None else ()), *failed)
    return run_statistics.QueryErrors(tuple(names), tuple(sequences), seeds, errors, rotations)


@dataclass(frozen=True)
class Comparison:
    """Cell b against cell a by the paired rule (:func:`locbench.run_statistics.paired_difference`).

    Attributes:
        median_a_m, median_b_m: each cell's mean over seeds of its median translation
            error (a failed job counts as inf).
        difference: the paired bootstrap of b - a; None when the cells cannot be paired
            (no predictions, different queries): then nothing is separated.
        seed_spread_a_m, seed_spread_b_m: each cell's standard deviation (ddof=1) of its
            per-seed median translation errors, metres; nan with one seed or a failure.
    """

    median_a_m: float
    median_b_m: float
    difference: run_statistics.PairedDifference | None
    seed_spread_a_m: float = math.nan
    seed_spread_b_m: float = math.nan

    @property
    def p_translation(self) -> float:
        """The two-sided bootstrap p-value of the translation difference; nan when the
        cells were not compared (never a finding)."""
        return math.nan if self.difference is None else float(self.difference.p_translation)


FAMILY_ALPHA = 0.05  # the family-wise error rate of a study's findings


@dataclass(frozen=True)
class Finding:
    """One comparison a study states, decided with the rest of its family.

    Attributes:
        comparison: the two cells and their paired bootstrap.
        separated: whether Holm's correction over the family rejects "no difference" in
            translation at family-wise ``alpha`` (a finding).
        family_size: how many comparisons the family has.

    ``difference_m`` and ``seed_spread_m`` are what a power estimate needs: how many seeds
    would find a difference this large, given the measured seed-to-seed spread.
    """

    comparison: Comparison
    separated: bool
    family_size: int
    alpha: float = FAMILY_ALPHA

    @property
    def difference_m(self) -> float:
        """b - a, the difference of the cells' median translation errors (metres)."""
        d = self.comparison.difference
        return math.nan if d is None else float(d.difference_m)

    @property
    def seed_spread_m(self) -> float:
        """The two cells' pooled seed spread, sqrt((s_a^2 + s_b^2) / 2), metres; nan
        when either cell has one seed (no spread measured)."""
        a, b = self.comparison.seed_spread_a_m, self.comparison.seed_spread_b_m
        return math.sqrt((a * a + b * b) / 2)


def decide(comparisons: Sequence[Comparison], alpha: float = FAMILY_ALPHA) -> list[Finding]:
    """The comparisons a study states, as one family: each :class:`Finding` separated by
    Holm's step-down correction of their translation p-values at family-wise ``alpha``
    (a comparison not made counts in the family and is never separated)."""
    rejected = run_statistics.holm([c.p_translation for c in comparisons], alpha)
    return [
        Finding(c, r, len(comparisons), alpha) for c, r in zip(comparisons, rejected, strict=True)
    ]


def compare_cells(
    run_a: Path, a: tuple[str, str], b: tuple[str, str], run_b: Path | None = None
) -> Comparison:
    """Cell b (``(localizer, scene)``, of the variant folder ``run_b``, default ``run_a``)
    against cell a, by the paired moving-block bootstrap of the difference of their
    medians on the queries they share (the block length of ``run_a``'s tables). A failed
    cell is worse than any result and two failed cells do not differ, as the rule gives."""
    first = load_run(run_a)
    other = first if run_b is None else load_run(run_b)
    seeds_a, seeds_b = seed_medians(first.metrics, *a), seed_medians(other.metrics, *b)
    ma, mb = float(np.mean(seeds_a)), float(np.mean(seeds_b))
    spreads = run_statistics.std(seeds_a), run_statistics.std(seeds_b)
    errors_a = cell_errors(first, *a)
    errors_b = cell_errors(other, *b, queries=errors_a.queries if errors_a else ())
    if errors_a is None and errors_b is not None:
        errors_a = cell_errors(first, *a, queries=errors_b.queries)
    if errors_a is None or errors_b is None:
        return Comparison(ma, mb, None, *spreads)
    difference = run_statistics.paired_difference(errors_a, errors_b, block=run_block(first))
    return Comparison(ma, mb, difference, *spreads)


def metres(value: float, signed: bool = False) -> str:
    """A length in metres for a finding: two decimals from 0.1 m up, below it two
    significant digits (sfm-sift's differences are millimetres); ``signed``: with + or -."""
    sign = "+" if signed else ""
    if value == 0 or not math.isfinite(value) or abs(value) >= 0.1:
        return f"{value:{sign}.2f}"
    return f"{value:{sign}.2g}"


def degrees(value: float, signed: bool = False) -> str:
    """An angle in degrees for a finding, two decimals; ``signed``: with + or -."""
    return f"{value:{'+' if signed else ''}.2f}"


def _p(value: float) -> str:
    # 2000 replicates resolve p down to 0.001; 0 means no replicate crossed 0.
    return "p < 0.001" if value < 0.001 else f"p = {value:.3f}"


def comparisons(count: int) -> str:
    """``1 comparison``, ``3 comparisons``."""
    return f"{count} comparison{'' if count == 1 else 's'}"


def _decision(finding: Finding) -> str:
    """``family-wise 5%, Holm over n comparisons, p = ...``: what decided the finding, and
    how many seeds its measured spread suggests (:func:`power_note`)."""
    return (
        f"family-wise {finding.alpha:.0%}, Holm over {comparisons(finding.family_size)}, "
        f"{_p(finding.comparison.p_translation)}; {power_note(finding)}"
    )


POWER = 0.8  # the power a study's seed advice aims at


def power_note(finding: Finding) -> str:
    """How many seeds a cell would separate a difference this large 80% of the time, given
    the two cells' measured seed spread, from the simulator's power table
    (:func:`locbench.simulation.seeds_for_power`)."""
    spread = finding.seed_spread_m
    if not math.isfinite(spread) or not math.isfinite(finding.difference_m):
        return "seed spread not measured (one seed), so no seed count for 80% power"
    needed = simulation.seeds_for_power(spread, finding.difference_m, POWER)
    if needed is None:
        most = max(row.seeds for row in simulation.read_power_table())
        count = f"more than {most} seeds a cell"
    else:
        count = f"{needed} seeds a cell"
    return f"{POWER:.0%} power at the measured seed spread ({metres(spread)} m): {count}"


def _intervals(d: run_statistics.PairedDifference) -> str:
    """The comparison's own 95% intervals, translation then rotation."""
    return (
        f"[{metres(d.low_m)}, {metres(d.high_m)}] m (rotation "
        f"{degrees(d.rotation_difference_deg, signed=True)}°, "
        f"[{degrees(d.rotation_low_deg)}, {degrees(d.rotation_high_deg)}]°)"
    )


def verdict(finding: Finding) -> str:
    """The paired rule's verdict on one finding of a family, with its own intervals."""
    d = finding.comparison.difference
    if d is None:
        return "not compared (the two cells share no queries): no finding"
    interval = f"paired 95% interval of the difference {_intervals(d)}"
    if finding.separated:
        return f"separated by the paired rule ({_decision(finding)}; {interval})"
    return f"not separated by the paired rule ({_decision(finding)}; {interval}): no finding"


def brief_verdict(finding: Finding) -> str:
    """The paired rule's verdict in a few words: the difference b - a, its interval, and
    whether the family separates it (a finding) or not."""
    d = finding.comparison.difference
    if d is None:
        return "not compared: no shared queries"
    word = "separated" if finding.separated else "not separated"
    return (
        f"{metres(d.difference_m, signed=True)} m, paired 95% interval {_intervals(d)}, "
        f"{word} ({_decision(finding)})"
    )


def windowing_comparisons(
    base_run: Path,
    other_runs: Mapping[str, Path],
    localizers: Sequence[str],
    scene: str,
) -> list[tuple[str, str, Comparison]]:
    """Each LSTM answering in another test windowing (name -> its variant folder) against
    the base windowing (``base_run``), from the same fits, by the paired rule over all test
    queries and the study's seeds: (windowing, localizer, comparison), in that order."""
    return [
        (windows, localizer, compare_cells(base_run, (localizer, scene), (localizer, scene), run))
        for windows, run in other_runs.items()
        for localizer in localizers
    ]


def windowing_lines(
    compared: Sequence[tuple[str, str, Comparison]],
    findings: Sequence[Finding],
    base: str = "sliding",
    prefix: str = "",
) -> list[str]:
    """The lines of :func:`windowing_comparisons`' findings (decided in their study's
    family); ``prefix`` starts each line."""
    lines = []
    for (windows, localizer, c), finding in zip(compared, findings, strict=True):
        lines.append(
            f"{prefix}{localizer}, {WINDOWINGS[windows]} against {WINDOWINGS[base]} "
            f"(same fits): {c.median_b_m:.2f} m against {c.median_a_m:.2f} m, "
            f"{verdict(finding)}."
        )
    return lines


PAIRED_RULE = (
    "A finding is stated only when the paired rule separates it as one of the study's "
    "family of comparisons: both cells resampled at the same test queries, in blocks of "
    "consecutive frames within each test walk, and each cell's seeds resampled; the "
    "two-sided bootstrap p-values of the comparisons' translation differences (of the "
    "cells' medians, each the mean of its per-seed medians) are corrected by Holm's "
    "step-down method over the family, so separated means family-wise 5%: the chance "
    "that any of the study's stated findings is noise is at most 5%. The intervals beside "
    "each comparison are its own paired 95% intervals (translation, then rotation), not "
    "adjusted for the family: one that excludes 0 can still be no finding."
)


def family_note(which: str, size: int | None = None) -> str:
    """The README's sentence naming a study's family of comparisons (``size``: how many,
    when the configuration fixes it; else each verdict gives it)."""
    count = f"{comparisons(size)}: " if size is not None else ""
    return f"The family of this study's findings ({count}{which}), decided together."
