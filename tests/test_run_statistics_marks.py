"""locbench.run_statistics: marks judged on both errors, the details' differences and seeds,
and Holm's correction of a family of findings."""

import math

import numpy as np
import pandas as pd
import pytest

from locbench import metrics as metrics_module
from locbench import run_statistics


def cell_errors(t: np.ndarray, r: np.ndarray) -> run_statistics.QueryErrors:
    """A cell's translation (m) and rotation (°) errors (S, N), two walks of N/2 frames."""
    t, r = np.atleast_2d(t), np.atleast_2d(r)
    n = t.shape[1]
    names = tuple(f"seq{2 * i // n}/frame{i:05d}.png" for i in range(n))
    sequences = tuple(name.split("/")[0] for name in names)
    return run_statistics.QueryErrors(names, sequences, tuple(range(len(t))), t, r)


def scored(cells: dict[str, tuple[np.ndarray, np.ndarray]]):
    """(metrics.csv rows, job set, errors) of one scene ``a``: localizer -> (t, r) (S, N)."""
    rows = []
    for localizer, (t, r) in cells.items():
        for seed, (tr, rr) in enumerate(zip(np.atleast_2d(t), np.atleast_2d(r), strict=True)):
            summary = metrics_module.summarize(np.c_[tr, rr], np.isfinite(tr))
            rows.append({"dataset": "toy", "scene": "a", "localizer": localizer, "seed": seed,
                         "status": "done", **summary})  # fmt: skip
    seeds = len(np.atleast_2d(next(iter(cells.values()))[0]))
    job_set = run_statistics.JobSet("toy", ("a",), tuple(cells), tuple(range(seeds)))
    errors = {("a", name): cell_errors(t, r) for name, (t, r) in cells.items()}
    return pd.DataFrame(rows), job_set, errors


def test_a_cell_is_within_noise_only_when_both_intervals_contain_0():
    rng = np.random.default_rng(0)
    t = np.exp(0.4 * rng.normal(size=(1, 200)))
    r = 3 * np.exp(0.4 * rng.normal(size=(1, 200)))
    same_t = rng.permutation(t, axis=1)  # same distribution of translation errors
    metrics, job_set, errors = scored(
        {"x": (t, r), "twin": (same_t, rng.permutation(r, axis=1)), "turned": (same_t, r + 5.0)}
    )
    summary = run_statistics.summarize(metrics, job_set, errors)
    twin, turned = summary.cell("a", "twin"), summary.cell("a", "turned")
    assert summary.cell("a", "x").mark == run_statistics.BEST
    assert twin.mark == run_statistics.WITHIN_NOISE
    assert twin.difference.low_m <= 0 <= twin.difference.high_m
    assert twin.difference.rotation_low_deg <= 0 <= twin.difference.rotation_high_deg
    # the translation interval alone would call it noise; the rotation one tells them apart
    assert turned.difference.low_m <= 0 <= turned.difference.high_m and turned.mark == ""
    assert turned.difference.rotation_difference_deg == pytest.approx(5.0)
    assert turned.difference.rotation_low_deg == pytest.approx(5.0)
    frame = summary.to_frame()
    assert list(frame.columns) == run_statistics.CELL_COLUMNS
    row = (frame["localizer"] == "turned") & (frame["scene"] == "a")
    assert frame.loc[row, "difference_rotation_high_deg"].item() == pytest.approx(5.0)


def shifted_pair(rng_seed: int, seeds: int):
    """Cells x and y (x's errors plus 0.5 m and 1°) of one scene, ``seeds`` x 60 log-normal
    errors: (t, r, metrics.csv rows, job set, errors, their summary)."""
    rng = np.random.default_rng(rng_seed)
    t = np.exp(0.3 * rng.normal(size=(seeds, 60)))
    r = np.exp(0.3 * rng.normal(size=(seeds, 60)))
    metrics, job_set, errors = scored({"x": (t, r), "y": (t + 0.5, r + 1.0)})
    return t, r, metrics, job_set, errors, run_statistics.summarize(metrics, job_set, errors)


def test_a_cells_difference_is_the_paired_bootstrap_written_flat_in_both_tables():
    _, _, metrics, job_set, errors, summary = shifted_pair(2, seeds=2)
    expected = run_statistics.paired_difference(errors["a", "x"], errors["a", "y"])
    # one record, p-values and seeds included, as the findings' comparisons hold it
    assert summary.cell("a", "y").difference == expected and expected.p_translation < 0.05
    assert summary.cell("a", "x").difference is None  # the best
    cells = summary.to_frame().set_index(["scene", "localizer"])
    rows = run_statistics.details(metrics, job_set, summary=summary).to_frame()
    rows = rows.set_index(["scene", "localizer"])
    assert list(run_statistics.DIFFERENCE_COLUMNS) == [
        c for c in run_statistics.CELL_COLUMNS if c.startswith("difference_")
    ]
    for frame in (cells, rows):
        for column, name in run_statistics.DIFFERENCE_COLUMNS.items():
            assert frame.loc[("a", "y"), column] == getattr(expected, name)
            assert math.isnan(frame.loc[("a", "x"), column])
        assert list(frame.columns).index("mark") - 1 == list(frame.columns).index(
            "difference_rotation_high_deg"
        )


def test_details_give_both_intervals_and_each_seeds_medians_and_keep_the_scores():
    t, r, metrics, job_set, _, summary = shifted_pair(1, seeds=3)
    plain = run_statistics.details(metrics, job_set)
    full = run_statistics.details(metrics, job_set, summary=summary)
    y = next(row for row in full.rows if (row.scene, row.localizer) == ("a", "y"))
    assert y.mark == "" and y.difference.difference_m == pytest.approx(0.5)
    assert 0 < y.difference.low_m <= 0.5 <= y.difference.high_m
    assert y.difference.rotation_difference_deg == pytest.approx(1.0)
    medians = [(s, np.median(t[s] + 0.5), np.median(r[s] + 1.0)) for s in range(3)]
    assert [s for s, *_ in y.seed_medians] == [0, 1, 2]
    np.testing.assert_allclose([v for _, *v in y.seed_medians], [v for _, *v in medians])
    average = next(row for row in full.rows if (row.scene, row.localizer) == ("Average", "y"))
    assert average.seed_medians == y.seed_medians  # one scene: its Average is itself
    x = next(row for row in full.rows if (row.scene, row.localizer) == ("a", "x"))
    assert x.mark == run_statistics.BEST and x.difference is None
    # scores unchanged: every column the table had before is the same with the summary
    before, after = plain.to_frame(), full.to_frame()
    scores = [c for c in before.columns if not c.startswith(("difference", "mark"))]
    pd.testing.assert_frame_equal(before[scores], after[scores])
    seed_columns = run_statistics.seed_median_columns(2)
    assert seed_columns == ("median_translation_m_seed2", "median_rotation_deg_seed2")
    assert after.loc[1, seed_columns[0]] == pytest.approx(medians[2][1])
    # a seed that failed has no median: nan in its column, absent from the row
    failed = metrics.copy()
    failed.loc[(failed["localizer"] == "y") & (failed["seed"] == 1), "status"] = "failed"
    rows = run_statistics.details(failed, job_set).rows
    assert [s for s, *_ in rows[1].seed_medians] == [0, 2]  # scene a, localizer y
    assert math.isnan(
        run_statistics.details(failed, job_set).to_frame().loc[1, "median_translation_m_seed1"]
    )


def holm_by_adjusted_p(p: list[float], alpha: float) -> list[bool]:
    """Holm through its adjusted p-values (the form statsmodels' multipletests uses):
    p~_(k) = max over j <= k of min(1, (m - j + 1) p_(j)); rejected when p~ <= alpha."""
    m = len(p)
    order = sorted(range(m), key=lambda i: (math.isnan(p[i]), p[i] if not math.isnan(p[i]) else 0))
    adjusted, running = [1.0] * m, 0.0
    for j, i in enumerate(order):
        running = max(running, 1.0 if math.isnan(p[i]) else min(1.0, (m - j) * p[i]))
        adjusted[i] = running
    return [a <= alpha and not math.isnan(p[i]) for i, a in enumerate(adjusted)]


def test_holm_steps_down_by_hand():
    holm = run_statistics.holm
    # sorted: 0.005 <= 0.05/4, 0.01 <= 0.05/3, 0.03 > 0.05/2 stops the rest
    assert holm([0.01, 0.04, 0.03, 0.005]) == [True, False, False, True]
    # step-down beats Bonferroni: 0.026 > 0.05/2 but <= 0.05/1 once 0.001 is rejected
    assert holm([0.026, 0.001]) == [True, True]
    assert holm([0.02, 0.02]) == [True, True] and holm([0.03, 0.03]) == [False, False]
    # nan: never rejected, still one of the family (0.03 > 0.05/2)
    assert holm([float("nan"), 0.001]) == [False, True]
    assert holm([0.03, float("nan")]) == [False, False] and holm([0.03]) == [True]
    assert holm([]) == [] and holm([0.0, 1.0], alpha=0.01) == [True, False]


def test_holm_agrees_with_its_adjusted_p_values():
    rng = np.random.default_rng(2)
    for _ in range(300):
        m = int(rng.integers(1, 12))
        p = list(np.round(rng.uniform(0, 0.1, m), 3))  # rounding makes ties
        p = [math.nan if rng.uniform() < 0.1 else v for v in p]
        assert run_statistics.holm(p) == holm_by_adjusted_p(p, 0.05), p
