"""The paired rule's comparisons of cells and the words of the findings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from locbench.studies.findings import brief_verdict, compare_cells, metres, verdict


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


def test_the_paired_rule_decides_separation(tmp_path):
    rng = np.random.default_rng(0)
    a = np.exp(0.3 * rng.normal(size=(3, 40)))
    run = write_variant(tmp_path / "one", {"a": a, "b": a + 0.08, "c": rng.permutation(a, axis=1)})
    worse = compare_cells(run, ("a", "s"), ("b", "s"))
    assert worse.separated and worse.difference.low_m == pytest.approx(0.08)
    assert "separated by the paired rule" in verdict(worse)
    same = compare_cells(run, ("a", "s"), ("c", "s"))
    assert not same.separated and "no finding" in verdict(same)
    # across variants: b of another folder, paired by query name
    other = write_variant(tmp_path / "two", {"a": a + 0.08})
    assert compare_cells(run, ("a", "s"), ("a", "s"), other).separated
    failed = write_variant(tmp_path / "failed", {"a": a[:1], "b": np.full((1, 40), np.inf)})
    assert compare_cells(failed, ("a", "s"), ("b", "s")).separated  # a failure is not noise
    assert not compare_cells(failed, ("b", "s"), ("b", "s")).separated
    assert json.loads((run / "run.json").read_text())["bootstrap_block"] == 10
    assert brief_verdict(worse).startswith("+0.08 m, paired 95% interval [0.08, ")
    assert brief_verdict(worse).endswith(" m, separated")
    assert brief_verdict(same).endswith(" m, not separated")
    # millimetre differences keep two significant digits instead of rounding to 0.00
    mm = write_variant(tmp_path / "mm", {"a": a / 100, "b": a / 100 + 0.0045})
    assert "[0.0045, 0.0045] m excludes 0" in verdict(compare_cells(mm, ("a", "s"), ("b", "s")))


def test_metres_keeps_two_decimals_or_two_significant_digits():
    assert [metres(v) for v in (1.234, 0.1, 0.0456, -0.0012, 0.0, float("inf"))] == [
        "1.23", "0.10", "0.046", "-0.0012", "0.00", "inf"
    ]  # fmt: skip
    assert metres(0.25, signed=True) == "+0.25" and metres(-0.003, signed=True) == "-0.003"
