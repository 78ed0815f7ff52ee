"""The pure table functions, on hand-made metrics frames."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from locbench import run_statistics
from locbench.report import literature, tables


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


def job_set(scenes=("a", "b"), localizers=("x", "y"), seeds=(0,)) -> run_statistics.JobSet:
    return run_statistics.JobSet("toy", tuple(scenes), tuple(localizers), tuple(seeds))


def cells(metrics: pd.DataFrame, js: run_statistics.JobSet) -> dict[tuple[str, str], str]:
    table = tables.paper_table(run_statistics.summarize(metrics, js)).set_index("Scene")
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
    summary = (
        run_statistics.summarize(metrics, job_set()).to_frame().set_index(["scene", "localizer"])
    )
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
    (js,) = run_statistics.job_sets(metrics, manifest, localizer_order=["z", "x"])
    assert js == run_statistics.JobSet("toy", ("a", "b", "c"), ("z", "x", "w"), (0, 1))


def test_recall_thresholds_are_data_and_labelled_from_their_values():
    thresholds = run_statistics.recall_thresholds([(1, 1), [0.25, 2.0]])
    assert [t.pair() for t in thresholds] == [(0.25, 2.0), (0.5, 5.0), (5.0, 10.0), (1.0, 1.0)]
    assert [t.key for t in thresholds][::3] == ["recall_0.25m_2deg", "recall_1m_1deg"]
    assert tables.recall_label(thresholds[0]) == "<0.25m, 2°"


def test_details_means_over_seeds_and_formats():
    rows = [
        {"scene": "a", "localizer": "x", "seed": s, "recall_0.25m_2deg": v, "median_time_ms": t}
        for s, (v, t) in enumerate([(0.5, 10.0), (0.7, 20.0)])
    ]
    js = job_set(scenes=("a",), localizers=("x",), seeds=(0, 1))
    numbers = run_statistics.details(metrics_frame(rows), js)
    details = numbers.to_frame().set_index(["scene", "localizer"])
    assert details.loc[("a", "x"), "recall_0.25m_2deg"] == pytest.approx(0.6)
    assert details.loc[("a", "x"), "median_time_ms"] == 15.0
    formatted = tables.format_details(numbers).set_index("Scene")
    assert formatted.loc["a", "Recall <0.25m, 2°"] == "60.0%"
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


# --- within-noise marking (the paired rule) -----------------------------------------------


def scored(cells: dict[tuple[str, str], np.ndarray]):
    """metrics.csv rows and per-query errors of ``{(scene, localizer): errors (S, N)}``,
    N queries in walks of 20 frames; a row of all inf is a failed job."""
    from locbench import metrics as scoring

    rows, errors = [], {}
    for (scene, localizer), values in cells.items():
        values = np.atleast_2d(values)
        n = values.shape[1]
        names = tuple(f"seq{i // 20}/frame{i:05d}.png" for i in range(n))
        walks = tuple(name.split("/")[0] for name in names)
        for seed, row in enumerate(values):
            if np.isinf(row).all():
                rows.append({"scene": scene, "localizer": localizer, "seed": seed,
                             "status": "failed", "median_translation_m": math.nan})  # fmt: skip
                continue
            summary = scoring.summarize(np.c_[row, np.full(n, 2.0)], np.isfinite(row))
            rows.append({"scene": scene, "localizer": localizer, "seed": seed, **summary})
        done = [s for s, row in enumerate(values) if not np.isinf(row).all()]
        if done:
            errors[(scene, localizer)] = run_statistics.QueryErrors(
                names, walks, tuple(done), values[done], np.where(values[done] < np.inf, 2.0, 180.0)
            )
    return metrics_frame(rows), errors


def marks(summary: pd.DataFrame) -> dict[tuple[str, str], str]:
    return {(r["scene"], r["localizer"]): r["mark"] for r in summary.to_dict("records")}


def spread(rng, centre: float, n: int = 200, seeds: int = 1) -> np.ndarray:
    return centre * np.exp(0.3 * rng.normal(size=(seeds, n)))


def test_one_seed_marks_best_and_the_indistinguishable_not_the_clearly_worse():
    rng = np.random.default_rng(0)
    x = spread(rng, 1.0)
    metrics, errors = scored(
        {
            ("a", "x"): x,
            ("a", "y"): x * 1.01,  # 1% worse on every query
            ("a", "v"): rng.permutation(x, axis=1),  # x's errors on other queries
            ("a", "z"): spread(rng, 3.0),
            ("a", "w"): np.full((1, 200), np.inf),
        }
    )
    js = job_set(scenes=("a",), localizers=("x", "y", "v", "z", "w"))
    summary = run_statistics.summarize(metrics, js, errors)
    got = marks(summary.to_frame())
    # Paired, a constant 1% is told apart: same queries, the difference never changes sign.
    assert got["a", "x"] == "best" and got["a", "y"] == "" and got["a", "v"] == "within_noise"
    assert got["a", "z"] == "" and got["a", "w"] == ""
    y, v = summary.cell("a", "y"), summary.cell("a", "v")
    assert y.difference.low_m > 0 and v.difference.low_m <= 0 <= v.difference.high_m
    text = tables.paper_table(summary).set_index("Scene")
    assert text.loc["a", "x"].startswith("**") and text.loc["a", "v"].startswith("≈ ")
    assert not text.loc["a", "z"].startswith(("≈", "**"))
    assert text.loc["a", "w"] == "failed"
    assert got["Average", "x"] == "best" and got["Average", "v"] == "within_noise"


def test_average_averages_the_scene_differences_and_needs_every_scene():
    rng = np.random.default_rng(1)
    xa, xb = spread(rng, 1.0), spread(rng, 3.0)
    # y is clearly worse in a and clearly better in b by the same amount: on average equal.
    metrics, errors = scored(
        {("a", "x"): xa, ("b", "x"): xb, ("a", "y"): xa + 0.5, ("b", "y"): xb - 0.5}
    )
    summary = run_statistics.summarize(metrics, job_set(), errors)
    got = marks(summary.to_frame())
    assert got["a", "x"] == "best" and got["a", "y"] == ""
    assert got["b", "y"] == "best" and got["b", "x"] == ""
    assert got["Average", "y"] == "within_noise"
    assert summary.cell("Average", "y").difference.difference_m == pytest.approx(0.0, abs=1e-12)
    # y without scene b: its Average covers another set of scenes and is not compared.
    partial = metrics[~((metrics["scene"] == "b") & (metrics["localizer"] == "y"))]
    got = marks(run_statistics.summarize(partial, job_set(), errors).to_frame())
    assert got["Average", "y"] == "" and got["Average", "x"] == ""  # one contender left


def test_no_marks_without_per_query_errors_and_never_for_inf_medians():
    rng = np.random.default_rng(2)
    metrics, errors = scored({("a", "x"): spread(rng, 1.0), ("a", "y"): spread(rng, 5.0)})
    js = job_set(scenes=("a",))
    assert set(marks(run_statistics.summarize(metrics, js).to_frame()).values()) == {""}
    # An inf median never wins, even with the lowest rotation error.
    mostly_failed = spread(rng, 0.1)
    mostly_failed[0, :120] = np.inf
    metrics, errors = scored(
        {("a", "x"): mostly_failed, ("a", "y"): spread(rng, 5.0), ("a", "z"): spread(rng, 5.0)}
    )
    js = job_set(scenes=("a",), localizers=("x", "y", "z"))
    got = marks(run_statistics.summarize(metrics, js, errors).to_frame())
    assert got["a", "x"] == "" and "best" in (got["a", "y"], got["a", "z"])
    # errors on other queries than the best's cannot be paired: the row is not marked
    other = dataclasses.replace(errors[("a", "z")], queries=tuple(f"q{i}" for i in range(200)))
    got = marks(run_statistics.summarize(metrics, js, {**errors, ("a", "z"): other}).to_frame())
    assert set(got.values()) == {""}


def test_caption_states_the_paired_rule_and_its_block():
    caption = tables.table_caption(job_set(), block=7)
    assert "paired bootstrap 95% interval that contains 0" in caption
    assert "blocks of 7 consecutive frames" in caption and "overlap" not in caption
    # ≈ needs both intervals; marks describe, per cell, and claim nothing as a family
    assert "of the median translation and of the median rotation error, both" in caption
    assert "Each mark is per cell" in caption and "no correction" in caption
    assert "One seed: the interval covers which test queries were drawn, not training" in caption
    assert "One seed" not in tables.table_caption(job_set(seeds=(0, 1)), block=7)
    assert "One seed" not in tables.table_caption(job_set(localizers=("x",)))  # no marks


def test_caption_names_the_compared_cells_of_one_seed():
    rng = np.random.default_rng(3)
    x = spread(rng, 1.0, seeds=2)
    metrics, errors = scored({("a", "x"): x, ("a", "y"): x[:1] + 0.5})  # y: one seed
    js = job_set(scenes=("a",), seeds=(0, 1))
    summary = run_statistics.summarize(metrics, js, errors)
    caption = tables.table_caption(js, summary=summary)
    assert "One seed in y (a), y (Average): there the interval covers which test" in caption
    assert "One seed in y (a)" in tables.details_caption(js, summary)
    alone = run_statistics.summarize(metrics[metrics["seed"] == 0], js, errors)
    # x's errors cover a seed it no longer averages: the row is not marked, so no note
    assert "One seed" not in tables.table_caption(js, summary=alone)


def test_details_show_the_difference_to_the_best_and_the_seed_medians():
    rng = np.random.default_rng(4)
    x = spread(rng, 1.0, seeds=3)
    metrics, errors = scored({("a", "x"): x, ("a", "y"): x + 0.5})
    js = job_set(scenes=("a",), seeds=(0, 1, 2))
    summary = run_statistics.summarize(metrics, js, errors)
    formatted = tables.format_details(run_statistics.details(metrics, js, summary=summary))
    rows = formatted.set_index(["Scene", "Localizer"])
    assert rows.loc[("a", "x"), tables.DIFFERENCE_HEADER] == "best"
    difference = rows.loc[("a", "y"), tables.DIFFERENCE_HEADER]
    assert difference.startswith("+0.50m [") and difference.endswith(", +0.00° [0.00°, 0.00°]")
    medians = ", ".join(f"{np.median(row + 0.5):.2f}" for row in x)
    assert rows.loc[("a", "y"), tables.SEED_MEDIANS_HEADER] == f"{medians}m; 2.00, 2.00, 2.00°"
    caption = tables.details_caption(js, summary)
    assert "Seed medians: each successful seed's" in caption and "≈ when both contain 0" in caption
    # without the cells (an older caller), no difference is claimed
    plain = tables.format_details(run_statistics.details(metrics, js))
    assert set(plain[tables.DIFFERENCE_HEADER]) == {"—"}
    single = tables.format_details(run_statistics.details(metrics, job_set(scenes=("a",))))
    assert tables.SEED_MEDIANS_HEADER not in single.columns  # one seed: nothing to list


def noisy(scene, localizer, seed, t, low, high, **extra) -> dict:
    """A metrics row with a median translation and its bootstrap interval."""
    return {
        "scene": scene,
        "localizer": localizer,
        "seed": seed,
        "median_translation_m": t,
        "median_translation_ci_low_m": low,
        "median_translation_ci_high_m": high,
        **extra,
    }


def test_latex_turns_marks_into_textbf_and_approx():
    table = pd.DataFrame({"Scene": ["a"], "x": ["**1.00m, 2.00° (97%)**"], "y": ["≈ 1.10m, 2°"]})
    latex = tables.to_latex(table, caption="c", label="l")
    assert r"\textbf{1.00m, 2.00$^\circ$ (97\%)}" in latex
    assert r"$\approx$ 1.10m, 2$^\circ$" in latex and "*" not in latex


def test_details_interval_is_the_union_over_seeds():
    rows = [
        noisy("a", "x", 0, 1.0, 0.8, 1.2, median_rotation_ci_low_deg=1.0,
              median_rotation_ci_high_deg=3.0),
        noisy("a", "x", 1, 1.1, 0.9, 1.5, median_rotation_ci_low_deg=1.5,
              median_rotation_ci_high_deg=2.5),
    ]  # fmt: skip
    js = job_set(scenes=("a",), localizers=("x",), seeds=(0, 1))
    numbers = run_statistics.details(metrics_frame(rows), js)
    details = numbers.to_frame().set_index(["scene", "localizer"])
    row = details.loc[("a", "x")]
    assert (row["median_translation_ci_low_m"], row["median_translation_ci_high_m"]) == (0.8, 1.5)
    assert (row["median_rotation_ci_low_deg"], row["median_rotation_ci_high_deg"]) == (1.0, 3.0)
    assert row["median_translation_m"] == pytest.approx(1.05)  # the medians stay means
    formatted = tables.format_details(numbers).set_index("Scene")
    assert formatted.loc["a", "95% CI of median"] == "[0.80m, 1.50m], [1.00°, 3.00°]"


# --- published columns ------------------------------------------------------------------------


CAMBRIDGE = ("KingsCollege", "ShopFacade", "OldHospital", "StMarysChurch")


def test_published_columns_sit_next_to_their_twins_and_use_the_papers_average():
    js = run_statistics.JobSet("cambridge", CAMBRIDGE, ("mean-pose", "posenet"), (0,))
    metrics = metrics_frame([{"scene": s, "localizer": n, "seed": 0}
                             for s in js.scenes for n in js.localizers])  # fmt: skip
    metrics["dataset"] = "cambridge"
    published = literature.published("cambridge", js.scenes)
    table = tables.paper_table(run_statistics.summarize(metrics, js), published=published)
    posenet = "PoseNet (published: FishNet)"
    assert list(table.columns) == [
        "Scene", "mean-pose", "posenet", posenet, "2D-3D matching (published: FishNet)",
        "Bayesian PoseNet (published: FishNet)", "LSTM (published: FishNet)",
        "LSTM-Reg (published: FishNet)",
    ]  # fmt: skip
    column = dict(zip(table["Scene"], table[posenet], strict=True))
    assert column["KingsCollege"] == "1.92m, 5.92°"
    assert column["Average"] == "2.08m, 6.38°"  # the paper's own Average, as printed
    matching = dict(zip(table["Scene"], table["2D-3D matching (published: FishNet)"], strict=True))
    assert matching["OldHospital"] == "—" and matching["Average"] == "—"  # 3 of 4 scenes

    # Without --localizers the paper's order: measured twin, then its published column.
    ordered = tables.paper_table(
        run_statistics.summarize(metrics, js), published=published, order_given=False
    )
    assert list(ordered.columns)[:4] == [
        "Scene", "2D-3D matching (published: FishNet)", "posenet", posenet
    ]  # fmt: skip
    assert list(ordered.columns)[-1] == "mean-pose"

    rows = tables.published_rows(published, js)
    rows = rows[rows["localizer"] == posenet].set_index("scene")
    assert set(rows["status"]) == {"published"}
    assert rows.loc["Average", "median_translation_m"] == pytest.approx(2.08)
    assert rows.loc["KingsCollege", "source"].startswith("Chen, Agethen, Wu, Hsu, Chen")
    note = tables.published_note("cambridge", js.scenes, published)
    assert note.startswith("Published numbers (paper):") and "torchvision's GoogLeNet" in note
    legend = "\n".join(tables.published_legend(published, js))
    assert "Table 1" in legend and "kept as printed" in legend  # the Average discrepancy


def test_published_dash_where_a_scene_has_no_number_and_then_no_average():
    js = run_statistics.JobSet("cambridge", ("KingsCollege", "Toy"), ("x",), (0,))
    published = literature.published("cambridge", js.scenes)
    columns = tables.published_columns(published, js)
    assert columns["PoseNet (published: FishNet)"] == ["1.92m, 5.92°", "—", "—"]
    assert "Average" not in set(tables.published_rows(published, js)["scene"])


def test_column_order_keeps_the_given_order_and_places_absent_twins_last():
    published = literature.published("7scenes", ("chess",), "literature")
    order = tables.column_order(("retrieval", "lstm"), published)
    assert order[:4] == [
        "retrieval", "lstm", "LSTM (published: FishNet)", "LSTM-PoseNet (published: Walch 2017)"
    ]  # fmt: skip
    assert order[4] == "2D-3D matching (published: FishNet)"  # sfm-sift's group first
    assert tables.paper_order(("mean-pose", "x", "retrieval", "lstm-reg", "sfm-sift")) == (
        "sfm-sift", "lstm-reg", "x", "retrieval", "mean-pose"
    )  # fmt: skip


def test_no_published_numbers_no_columns_and_a_one_line_note():
    js = run_statistics.JobSet("synthetic", ("toy-world",), ("x",), (0,))
    metrics = metrics_frame([{"scene": js.scenes[0], "localizer": "x", "seed": 0}])
    metrics["dataset"] = "synthetic"
    published = literature.published("synthetic", js.scenes)
    table = tables.paper_table(run_statistics.summarize(metrics, js), published=published)
    assert list(table.columns) == ["Scene", "x"]
    note = tables.published_note("synthetic", js.scenes, published)
    assert "none are bundled for synthetic" in note and "\n" not in note


# --- units ------------------------------------------------------------------------------


def test_a_table_of_metres_and_model_units_has_no_average_and_says_why():
    metrics = metrics_frame(
        [
            {"scene": "metric", "localizer": "x", "seed": 0, "units": "m",
             "recall_0.25m_2deg": 0.5, "recall_1m_10deg": 0.75},
            {"scene": "sfm", "localizer": "x", "seed": 0, "units": "u",
             "median_translation_m": 3.0, "recall_1m_10deg": 0.25},
        ]
    )  # fmt: skip
    (js,) = run_statistics.job_sets(metrics, {"scenes": ["metric", "sfm"]})
    assert js.units == (("metric", "m"), ("sfm", "u")) and js.table_unit is None
    summary = run_statistics.summarize(metrics, js)
    assert [c.scene for c in summary.cells] == ["metric", "sfm"]  # no Average pools them
    assert [c.units for c in summary.cells] == ["m", "u"]
    table = tables.paper_table(summary).set_index("Scene")
    assert list(table.index) == ["metric", "sfm"]
    assert table.loc["metric", "x"] == "1.00m, 2.00°" and table.loc["sfm", "x"] == "3.00u, 2.00°"
    caption = tables.table_caption(js, summary=summary)
    assert "no Average row" in caption and "Lengths of sfm are in model units" in caption
    assert "inf m" not in caption and "Average: the mean over scenes" not in caption
    thresholds = run_statistics.recall_thresholds([(1.0, 10.0)])
    details = run_statistics.details(metrics, js, thresholds, summary)
    wide = tables.format_details(details).set_index("Scene")
    assert list(wide.index) == ["metric", "sfm"]
    # the default recall is the metric scene's alone; a given threshold is each scene's units
    assert wide.loc["metric", "Recall <0.25m, 2°"] == "50.0%"
    assert wide.loc["sfm", "Recall <0.25m, 2°"] == tables.MISSING_CELL
    assert wide.loc["sfm", "Recall <1m|u, 10°"] == "25.0%"
    assert wide.loc["sfm", "Median (all)"] == "3.00u, 2.00°"
    assert "no Average row" in tables.details_caption(js, summary)


def test_a_table_in_model_units_only_leaves_the_default_recalls_out():
    metrics = metrics_frame(
        [{"scene": s, "localizer": "x", "seed": 0, "units": "u"} for s in ("a", "b")]
    )
    (js,) = run_statistics.job_sets(metrics, {"scenes": ["a", "b"]})
    assert js.table_unit == "u" and js.rows == ("a", "b", run_statistics.AVERAGE)
    summary = run_statistics.summarize(metrics, js)
    assert tables.paper_table(summary).set_index("Scene").loc["Average", "x"] == "1.00u, 2.00°"
    details = run_statistics.details(metrics, js, run_statistics.recall_thresholds(), summary)
    assert details.thresholds == ()
    assert not [c for c in tables.format_details(details).columns if c.startswith("Recall")]
    caption = tables.table_caption(js, summary=summary)
    assert "inf (model units), 180°" in caption and "Lengths are in model units (u)" in caption


def test_the_short_caption_says_only_what_the_table_shows():
    one = tables.short_caption(run_statistics.JobSet("toy", ("a",), ("x",), (0,)))
    assert "seeds" not in one and "bold" not in one and "inf m, 180°" in one
    many = tables.short_caption(run_statistics.JobSet("toy", ("a",), ("x", "y"), (0, 1, 2)))
    assert "mean ± standard deviation over 3 seeds" in many and "bold:" in many
    units = run_statistics.JobSet("toy", ("a",), ("x",), (0,), units=(("a", "u"),))
    assert "inf (model units)" in tables.short_caption(units)
