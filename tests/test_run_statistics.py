"""locbench.run_statistics: typed results, and the boundary between statistics and reports."""

import ast
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from locbench import metrics as metrics_module
from locbench import run_statistics

PACKAGE = Path(run_statistics.__file__).parent
# The modules that compute statistics: per-frame errors, per-job scores, cross-seed cells.
STATISTICS_MODULES = ("run_statistics.py", "metrics.py", "evaluation.py", "bootstrap.py")


def imported_modules(path: Path) -> set[str]:
    """Every module ``path`` imports, at module level or inside functions."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def test_statistics_modules_import_nothing_from_the_reports():
    for name in STATISTICS_MODULES:
        imported = imported_modules(PACKAGE / name)
        assert not [m for m in imported if m.startswith("locbench.report")], name


def test_tables_only_format():
    """tables.py computes nothing: no numpy, no column names parsed back into numbers,
    its numbers typed values from locbench.run_statistics."""
    path = PACKAGE / "report" / "tables.py"
    imported = imported_modules(path)
    assert "numpy" not in imported and "locbench.run_statistics" in imported
    tree = ast.parse(path.read_text())
    defined = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    for statistic in ("summary_table", "details_table", "mark_within_noise", "recall_columns",
                      "recall_threshold", "_mean", "_std", "_extreme"):  # fmt: skip
        assert statistic not in defined
    assert "_RECALL_RE" not in path.read_text()


def test_the_contract_kit_needs_nothing_from_the_tests():
    imported = imported_modules(PACKAGE / "testing.py")
    assert not [m for m in imported if m.split(".")[0] in ("tests", "testdata", "conftest")]


def query_errors(
    errors: np.ndarray, sequence_length: int = 100, rotation: np.ndarray | None = None
) -> run_statistics.QueryErrors:
    """A cell's errors (S, N), queries in walks of ``sequence_length`` frames; rotation
    errors (degrees) ``rotation``, else ten times the translation errors' numbers."""
    errors = np.atleast_2d(errors)
    rotation = np.minimum(10 * errors, 180.0) if rotation is None else np.atleast_2d(rotation)
    n = errors.shape[1]
    names = tuple(f"seq{i // sequence_length}/frame{i:05d}.png" for i in range(n))
    sequences = tuple(f"seq{i // sequence_length}" for i in range(n))
    seeds = tuple(range(len(errors)))
    return run_statistics.QueryErrors(names, sequences, seeds, errors, rotation)


def lognormal(rng: np.random.Generator, seeds: int, n: int = 300, median: float = 0.5):
    return median * np.exp(0.6 * rng.normal(size=(seeds, n)))


def metrics_rows(scene: str, localizer: str, errors: np.ndarray) -> list[dict]:
    """metrics.csv rows of a cell, one per seed, scored from its per-query errors."""
    rows = []
    for seed, row in enumerate(np.atleast_2d(errors)):
        summary = metrics_module.summarize(np.c_[row, np.ones_like(row)], np.isfinite(row))
        rows.append({"dataset": "toy", "scene": scene, "localizer": localizer, "seed": seed,
                     "status": "done", **summary})  # fmt: skip
    return rows


def marks_of(cells: dict, scenes=("a",), seeds=1) -> dict[tuple[str, str], str]:
    """The marks summarize gives to ``{(scene, localizer): errors (S, N)}``."""
    rows = [r for (scene, loc), e in cells.items() for r in metrics_rows(scene, loc, e)]
    localizers = tuple(dict.fromkeys(loc for _, loc in cells))
    job_set = run_statistics.JobSet("toy", tuple(scenes), localizers, tuple(range(seeds)))
    errors = {key: query_errors(e) for key, e in cells.items()}
    summary = run_statistics.summarize(pd.DataFrame(rows), job_set, errors)
    return {(c.scene, c.localizer): c.mark for c in summary.cells}


@pytest.mark.parametrize("seeds", [1, 3])
def test_a_constant_8cm_worse_localizer_is_never_within_noise(seeds):
    for repetition in range(5):
        a = lognormal(np.random.default_rng(repetition), seeds)
        got = marks_of({("a", "x"): a, ("a", "y"): a + 0.08}, seeds=seeds)
        assert got == {("a", "x"): "best", ("a", "y"): "", ("Average", "x"): "best",
                       ("Average", "y"): ""}  # fmt: skip
        d = run_statistics.paired_difference(query_errors(a), query_errors(a + 0.08))
        assert d.difference_m == pytest.approx(0.08) and d.translation_separated
        if seeds == 1:  # the same queries drawn for both: the difference never varies
            assert d.low_m == pytest.approx(0.08) == d.high_m and not d.covers_seeds
        else:  # each cell's seeds drawn on their own: the seeds' spread widens it
            assert 0 < d.low_m < 0.08 < d.high_m and d.covers_seeds


def test_two_draws_of_one_distribution_are_within_noise_about_95_percent():
    within = []
    for repetition in range(40):
        rng = np.random.default_rng(100 + repetition)
        a, b = lognormal(rng, 1), lognormal(rng, 1)
        got = marks_of({("a", "x"): a, ("a", "y"): b})
        within.append(run_statistics.WITHIN_NOISE in (got["a", "x"], got["a", "y"]))
    rate = float(np.mean(within))
    # 95% expected; the interval-overlap rule gave ~100%, an anti-conservative one far less.
    assert 0.85 <= rate < 1.0, rate


def test_real_differences_stay_apart_as_seeds_are_added():
    """The issue's case: true medians 0.50 and 0.60 m, 300 queries, two scenes; the old
    overlap rule marked the worse cell ≈ everywhere at three seeds."""
    rng = np.random.default_rng(7)
    cells = {
        (scene, loc): lognormal(rng, 3, median=m)
        for scene in ("a", "b")
        for loc, m in (("x", 0.5), ("y", 0.6))
    }
    got = marks_of(cells, scenes=("a", "b"), seeds=3)
    assert [got[s, "y"] for s in ("a", "b", "Average")] == ["", "", ""]
    assert [got[s, "x"] for s in ("a", "b", "Average")] == ["best"] * 3


def test_moving_blocks_cover_correlated_frames_where_single_frames_do_not():
    """Validation of the blocks: errors correlated along each walk (AR(1), rho 0.8), both
    cells drawn from one distribution; resampling single frames calls them different far
    more often than 5%, blocks of 10 frames much less often."""

    def walk(rng):
        z = rng.normal(size=300)
        for j in range(1, 300):
            z[j] = 0.8 * z[j - 1] + 0.6 * z[j]
        return 0.5 * np.exp(0.6 * z)

    within = {1: 0, 10: 0}
    for repetition in range(40):
        rng = np.random.default_rng(500 + repetition)
        a, b = query_errors(walk(rng)), query_errors(walk(rng))
        for block in within:
            within[block] += not run_statistics.paired_difference(a, b, block=block).separated
    assert within[1] <= 28 and within[10] >= within[1] + 6, within


def test_failures_and_unpaired_queries():
    a = query_errors(np.full((1, 30), 1.0))
    failed = query_errors(np.full((1, 30), np.inf))
    d = run_statistics.paired_difference(a, failed)
    assert d.difference_m == np.inf and d.separated  # a failure is worse than any result
    assert not run_statistics.paired_difference(failed, failed).separated  # and equals itself
    mostly = np.full((1, 30), 1.0)
    mostly[0, :14] = np.inf  # 14 of 30 failed: the median is finite, some replicates inf
    d = run_statistics.paired_difference(a, query_errors(mostly))
    assert d.difference_m == 0.0 and d.high_m == np.inf and not d.separated
    other = run_statistics.QueryErrors(("x",) * 30, a.sequences, (0,), a.errors, a.rotation_errors)
    assert run_statistics.paired_difference(a, other) is None  # different queries: no pairing
    shuffled = a.aligned_to(a.queries[::-1])
    assert shuffled is not None and shuffled.queries == a.queries[::-1]


def test_query_errors_align_seeds_by_frame_name_and_fail_what_is_missing():
    frame = pd.DataFrame({"sequence": ["s", "s", "t"], "frame": ["s/1", "s/2", "t/1"],
                          "localized": [True, False, True],
                          "translation_error_m": [0.5, np.inf, 2.0],
                          "rotation_error_deg": [3.0, 7.0, 4.0]})  # fmt: skip
    later = frame.iloc[[2, 0]]  # another seed, rows in another order, one missing
    got = run_statistics.query_errors({1: later, 0: frame})
    assert got.queries == ("s/1", "s/2", "t/1") and got.seeds == (0, 1)
    assert got.sequences == ("s", "s", "t")
    np.testing.assert_array_equal(got.errors, [[0.5, np.inf, 2.0], [0.5, np.inf, 2.0]])
    # not localized: 180 degrees whatever is stored; missing in a seed's table: 180 too
    np.testing.assert_array_equal(got.rotation_errors, [[3.0, 180.0, 4.0], [3.0, 180.0, 4.0]])


def test_summarize_gives_typed_cells_and_marks_by_the_paired_rule():
    rows = [
        {"localizer": "x", "seed": 0, "median_translation_m": 1.0},
        {"localizer": "x", "seed": 1, "median_translation_m": 1.2},
        {"localizer": "y", "seed": 0, "median_translation_m": 5.0},
        {"localizer": "y", "seed": 1, "median_translation_m": 5.2},
    ]
    metrics = pd.DataFrame(
        [
            {
                "dataset": "toy", "scene": "a", "localizer": r["localizer"], "seed": r["seed"],
                "status": "done", "localized_fraction": 1.0,
                "median_translation_m": r["median_translation_m"], "median_rotation_deg": 2.0,
            }
            for r in rows
        ]
    )  # fmt: skip
    job_set = run_statistics.JobSet("toy", ("a",), ("x", "y"), (0, 1))
    summary = run_statistics.summarize(metrics, job_set)
    assert [(c.scene, c.localizer) for c in summary.cells] == [
        ("a", "x"), ("a", "y"), ("Average", "x"), ("Average", "y")
    ]  # fmt: skip
    x, y = summary.cell("a", "x"), summary.cell("a", "y")
    assert isinstance(x, run_statistics.Cell) and x.median_translation_m == 1.1
    assert x.mark == y.mark == ""  # no per-query errors: nothing to judge noise by
    assert math.isclose(x.median_translation_std_m, 0.1414213562373095)
    assert list(summary.to_frame().columns) == run_statistics.CELL_COLUMNS
    errors = {("a", "x"): query_errors(np.array([[1.0] * 9, [1.2] * 9])),
              ("a", "y"): query_errors(np.array([[5.0] * 9, [5.2] * 9]))}  # fmt: skip
    marked = run_statistics.summarize(metrics, job_set, errors)
    x, y = marked.cell("a", "x"), marked.cell("a", "y")
    assert x.mark == run_statistics.BEST and y.mark == ""
    assert y.difference.difference_m == pytest.approx(4.0)
    assert x.difference is None
    # errors that do not cover the seeds the cell averages leave the row unmarked
    partial = {**errors, ("a", "y"): query_errors(np.array([[1.3] * 9]))}
    assert {c.mark for c in run_statistics.summarize(metrics, job_set, partial).cells} == {""}
