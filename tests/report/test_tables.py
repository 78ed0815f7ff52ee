"""The pure table functions, on hand-made metrics frames."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from locbench.report import tables


def metrics_frame(rows: list[dict]) -> pd.DataFrame:
    """Rows of metrics.csv with defaults for what a case does not care about."""
    base = {
        "dataset": "toy",
        "status": "done",
        "localized_fraction": 1.0,
        "median_translation_m": 1.0,
        "median_rotation_deg": 2.0,
    }
    return pd.DataFrame([{**base, **row} for row in rows])


def job_set(scenes=("a", "b"), localizers=("x", "y"), seeds=(0,)) -> tables.JobSet:
    return tables.JobSet("toy", tuple(scenes), tuple(localizers), tuple(seeds))


def cells(metrics: pd.DataFrame, js: tables.JobSet) -> dict[tuple[str, str], str]:
    table = tables.paper_table(tables.summary_table(metrics, js), js).set_index("Scene")
    return {(scene, loc): table.loc[scene, loc] for scene in table.index for loc in table.columns}


def test_latex_escape_every_special_once():
    text = r"a_b & 50% #1 {x} ~ ^ \ $ 3° ±1 —"
    assert tables.latex_escape(text) == (
        r"a\_b \& 50\% \#1 \{x\} \textasciitilde{} \textasciicircum{} \textbackslash{} \$ "
        r"3$^\circ$ $\pm$1 ---"
    )


@pytest.mark.parametrize(
    ("fraction", "text"), [(342 / 343, "99%"), (0.29, "29%"), (0.97, "97%"), (1 / 3, "33%")]
)
def test_percent_rounds_down(fraction, text):
    assert tables.format_percent(fraction) == text


def test_cells_missing_failed_inf_and_fraction():
    metrics = metrics_frame(
        [
            {"scene": "a", "localizer": "x", "seed": 0, "median_translation_m": 1.424},
            {
                "scene": "b",
                "localizer": "x",
                "seed": 0,
                "median_translation_m": math.inf,
                "median_rotation_deg": 180.0,
                "localized_fraction": 0.4,
            },
            {
                "scene": "a",
                "localizer": "y",
                "seed": 0,
                "status": "failed",
                "median_translation_m": math.nan,
            },
            # (b, y) has no row at all: missing
        ]
    )
    got = cells(metrics, job_set())
    assert got["a", "x"] == "1.42m, 2.00°"
    assert got["b", "x"] == "inf (40%)"
    assert got["a", "y"] == "failed"
    assert got["b", "y"] == "—"
    assert got["Average", "x"] == "inf (70%)"  # mean with an inf median is inf
    assert got["Average", "y"] == "failed"


def test_average_is_mean_of_scene_medians_and_marks_missing_scenes():
    metrics = metrics_frame(
        [
            {"scene": "a", "localizer": "x", "seed": 0, "median_translation_m": 1.0},
            {"scene": "b", "localizer": "x", "seed": 0, "median_translation_m": 3.0},
            {"scene": "a", "localizer": "y", "seed": 0, "median_translation_m": 5.0},
        ]
    )
    summary = tables.summary_table(metrics, job_set()).set_index(["scene", "localizer"])
    assert summary.loc[("Average", "x"), "median_translation_m"] == 2.0
    assert summary.loc[("Average", "x"), "status"] == "done"
    assert summary.loc[("Average", "y"), "status"] == "partial"
    assert cells(metrics, job_set())["Average", "y"] == "5.00m, 2.00° [1/2 scenes]"


def test_seeds_mean_std_and_partial_seeds():
    rows = []
    for seed, (t, r) in enumerate([(1.0, 4.0), (2.0, 6.0), (3.0, 8.0)]):
        rows.append(
            {"scene": "a", "localizer": "x", "seed": seed}
            | {"median_translation_m": t, "median_rotation_deg": r}
        )
    rows.append({"scene": "a", "localizer": "y", "seed": 0, "median_translation_m": 1.0})
    rows.append({"scene": "a", "localizer": "y", "seed": 1, "status": "failed"})
    js = job_set(scenes=("a",), seeds=(0, 1, 2))
    got = cells(metrics_frame(rows), js)
    assert got["a", "x"] == "2.00±1.00m, 6.00±2.00°"
    assert got["Average", "x"] == "2.00±1.00m, 6.00±2.00°"
    assert got["a", "y"] == "1.00m, 2.00° [1/3 seeds]"  # no spread from one seed
    assert got["Average", "y"] == "1.00m, 2.00° [1/3 seeds]"


def test_job_sets_follow_run_order():
    metrics = metrics_frame(
        [
            {"scene": "b", "localizer": "z", "seed": 1},
            {"scene": "a", "localizer": "x", "seed": 0},
        ]
    )
    manifest = {"dataset": "toy", "scenes": ["a", "b", "c"], "seeds": [0, 1]}
    manifest["localizers"] = {"x": {}, "w": {}, "z": {}}
    (js,) = tables.job_sets(metrics, manifest, localizer_order=["z", "x"])
    assert js == tables.JobSet("toy", ("a", "b", "c"), ("z", "x", "w"), (0, 1))


def test_recall_columns_and_labels():
    columns = ["recall_1m_1deg", "recall_5m_10deg", "x", "recall_0.25m_2deg", "recall_0.5m_5deg"]
    assert tables.recall_columns(columns) == [
        "recall_0.25m_2deg",
        "recall_0.5m_5deg",
        "recall_5m_10deg",
        "recall_1m_1deg",
    ]
    assert tables.recall_label("recall_0.25m_2deg") == "≤0.25m, 2°"
    assert tables.recall_threshold("recall_0.25m_2deg") == (0.25, 2.0)
    assert tables.recall_threshold("median_time_ms") is None


def test_details_means_over_seeds_and_formats():
    rows = [
        {"scene": "a", "localizer": "x", "seed": s, "recall_0.25m_2deg": v, "median_time_ms": t}
        for s, (v, t) in enumerate([(0.5, 10.0), (0.7, 20.0)])
    ]
    js = job_set(scenes=("a",), localizers=("x",), seeds=(0, 1))
    details = tables.details_table(metrics_frame(rows), js).set_index(["scene", "localizer"])
    assert details.loc[("a", "x"), "recall_0.25m_2deg"] == pytest.approx(0.6)
    assert details.loc[("a", "x"), "median_time_ms"] == 15.0
    formatted = tables.format_details(details.reset_index()).set_index("Scene")
    assert formatted.loc["a", "Recall ≤0.25m, 2°"] == "60.0%"
    assert formatted.loc["a", "Time (ms/frame)"] == "15.0"
    assert formatted.loc["a", "Seeds"] == "2/2"


def test_markdown_keeps_cells_verbatim_and_latex_sets_off_average():
    table = pd.DataFrame({"Scene": ["a", "Average"], "x": ["0.10", "1.00m, 2.00°"]})
    markdown = tables.to_markdown(table)
    assert "0.10" in markdown  # not re-parsed into 0.1
    latex = tables.to_latex(table, caption="50% of x_y", label="tab:x y")
    assert r"\caption{50\% of x\_y}" in latex and r"\label{tab:x-y}" in latex
    assert latex.count(r"\midrule") == 2 and "\\midrule\nAverage" in latex
    assert np.all([line.count("&") in (0, 1) for line in latex.splitlines()])


def test_centimetre_results_keep_a_significant_digit():
    metrics = metrics_frame(
        [
            {"scene": "a", "localizer": "x", "seed": 0, "median_translation_m": 0.0058,
             "median_rotation_deg": 0.0222},
            {"scene": "b", "localizer": "x", "seed": 0, "median_translation_m": 0.0,
             "median_rotation_deg": 0.0},
        ]
    )  # fmt: skip
    got = cells(metrics, job_set(localizers=("x",)))
    assert got["a", "x"] == "0.006m, 0.022°"
    assert got["b", "x"] == "0.00m, 0.00°"
