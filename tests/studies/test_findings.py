"""The paired rule's comparisons of cells and the words of the findings."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from locbench.simulation import seeds_for_power
from locbench.studies.findings import (
    Comparison,
    brief_verdict,
    compare_cells,
    decide,
    metres,
    verdict,
)


def write_variant(run_dir: Path, cells: dict[str, np.ndarray]) -> Path:
    """A run folder with one scene ``s``: localizer -> per-seed errors (S, 40), two walks
    of 20 frames; a seed whose errors are all inf is a failed job."""
    from locbench import evaluation, store
    from locbench.aggregate import aggregate

    names = [f"seq{i // 20}/frame{i:05d}.png" for i in range(40)]
    for localizer, errors in cells.items():
        for seed, row in enumerate(np.atleast_2d(errors)):
            job = f"synthetic__s__{localizer}__seed{seed}"
            base = {"dataset": "synthetic", "scene": "s", "localizer": localizer, "seed": seed}
            if np.isinf(row).all():
                record = {**base, "status": "failed", "message": "JobFailed: x", "metrics": {}}
                store.write_json(store.job_dir(run_dir, job) / store.JOB_FILE, record)
                continue
            frame = pd.DataFrame(np.nan, index=range(40), columns=store.PREDICTION_COLUMNS)
            frame = frame.assign(sequence=[n.split("/")[0] for n in names], frame=names,
                                 localized=np.isfinite(row), translation_error_m=row,
                                 rotation_error_deg=1.0, info="{}")  # fmt: skip
            summary = evaluation.score(frame)
            record = {**base, "status": "done", "message": "", "metrics": summary}
            store.write_job(store.job_dir(run_dir, job), frame, summary, record)
    aggregate(run_dir)
    return run_dir


def alone(comparison: Comparison):
    """A comparison decided as a family of one (Holm over one is the test itself)."""
    return decide([comparison])[0]


def test_the_paired_rule_decides_separation(tmp_path):
    rng = np.random.default_rng(0)
    # one seed: the interval is the test queries' alone, and 8 cm on every query shows
    a = np.exp(0.3 * rng.normal(size=(1, 40)))
    run = write_variant(tmp_path / "one", {"a": a, "b": a + 0.08, "c": rng.permutation(a, axis=1)})
    worse = alone(compare_cells(run, ("a", "s"), ("b", "s")))
    assert worse.separated and worse.comparison.difference.low_m == pytest.approx(0.08, abs=0.02)
    assert "separated by the paired rule (family-wise 5%, Holm over 1 comparison," in verdict(worse)
    same = alone(compare_cells(run, ("a", "s"), ("c", "s")))
    assert not same.separated and "no finding" in verdict(same)
    # across variants: b of another folder, paired by query name
    other = write_variant(tmp_path / "two", {"a": a + 0.08})
    assert alone(compare_cells(run, ("a", "s"), ("a", "s"), other)).separated
    failed = write_variant(tmp_path / "failed", {"a": a[:1], "b": np.full((1, 40), np.inf)})
    assert alone(compare_cells(failed, ("a", "s"), ("b", "s"))).separated  # a failure is not noise
    assert not alone(compare_cells(failed, ("b", "s"), ("b", "s"))).separated
    assert json.loads((run / "run.json").read_text())["bootstrap_block"] == "auto"
    assert brief_verdict(worse).startswith("+0.08 m, paired 95% interval [0.")
    assert "m (rotation +0.00°, [0.00, 0.00]°), separated (family-wise 5%" in brief_verdict(worse)
    p = same.comparison.p_translation
    assert brief_verdict(same).endswith(
        f"Holm over 1 comparison, p = {p:.3f}; seed spread not measured (one seed), "
        "so no seed count for 80% power)"
    )
    assert ", not separated (family-wise 5%" in brief_verdict(same)
    # millimetre differences keep two significant digits instead of rounding to 0.00
    mm = write_variant(tmp_path / "mm", {"a": a / 100, "b": a / 100 + 0.0045})
    assert "[0.0045, 0.0045] m" in verdict(alone(compare_cells(mm, ("a", "s"), ("b", "s"))))


def test_a_family_is_decided_by_holm_and_keeps_what_a_power_estimate_needs(tmp_path):
    rng = np.random.default_rng(1)
    a = np.exp(0.3 * rng.normal(size=(3, 40)))
    cells = {"a": a, "b": a + 0.5, "c": rng.permutation(a, axis=1), "d": a + 0.002}
    run = write_variant(tmp_path / "one", cells)
    compared = [compare_cells(run, ("a", "s"), (name, "s")) for name in ("b", "c", "d")]
    findings = decide(compared)
    assert [f.family_size for f in findings] == [3, 3, 3]
    assert findings[0].separated and not findings[1].separated
    p = [c.p_translation for c in compared]
    from locbench.run_statistics import holm

    assert [f.separated for f in findings] == holm(p)  # the family's Holm, not each alone

    # p = 0.02 is a finding alone, and not one of three (0.02 > 0.05 / 3)
    def stated(p: float) -> Comparison:
        return Comparison(1.0, 1.1, SimpleNamespace(p_translation=p, difference_m=0.1))

    assert decide([stated(0.02)])[0].separated
    assert [f.separated for f in decide([stated(0.02), stated(0.5), stated(0.5)])] == [False] * 3
    assert [f.separated for f in decide([stated(0.02), stated(0.001)])] == [True, True]
    # what seeds_for_power needs: the difference and the cells' pooled seed spread
    spread_a = np.std([np.median(row) for row in a], ddof=1)
    assert findings[0].difference_m == pytest.approx(0.5)
    assert findings[0].seed_spread_m == pytest.approx(spread_a)  # b is a + 0.5: same spread
    # the seed advice is the simulator's power table read at this difference and spread
    needed = seeds_for_power(findings[0].seed_spread_m, 0.5)
    count = f"{needed} seeds a cell" if needed else "more than 8 seeds a cell"
    assert f"80% power at the measured seed spread ({metres(spread_a)} m): {count}" in verdict(
        findings[0]
    )
    one_seed = write_variant(tmp_path / "single", {"a": a[:1], "b": a[:1] + 0.08})
    assert np.isnan(decide([compare_cells(one_seed, ("a", "s"), ("b", "s"))])[0].seed_spread_m)
    assert "no finding" in verdict(decide([Comparison(1.0, 2.0, None)])[0])


def test_metres_keeps_two_decimals_or_two_significant_digits():
    assert [metres(v) for v in (1.234, 0.1, 0.0456, -0.0012, 0.0, float("inf"))] == [
        "1.23", "0.10", "0.046", "-0.0012", "0.00", "inf"
    ]  # fmt: skip
    assert metres(0.25, signed=True) == "+0.25" and metres(-0.003, signed=True) == "-0.003"
