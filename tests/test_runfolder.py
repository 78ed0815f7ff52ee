"""The run-folder readers that the report and the studies share (locbench.runfolder)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from locbench import evaluation, run_statistics, store
from locbench.aggregate import aggregate
from locbench.errors import LocbenchError
from locbench.records import DamagedRecord
from locbench.runfolder import (
    Predictions,
    load_run,
    prediction_centres,
    read_job_predictions,
    read_metrics,
    read_study_variants,
    run_block,
    run_query_errors,
    scene_jobs,
)

SCENE = "01"  # looks like a number: must stay text
NAMES = [f"seq{i // 4}/frame{i:05d}.png" for i in range(8)]


def _job(localizer: str, seed: int) -> str:
    return f"synthetic__{SCENE}__{localizer}__seed{seed}"


def write_run(run_dir: Path) -> Path:
    """Localizers ``b`` (seeds 1, 0) and ``a`` (seed 0) on one scene of eight frames, and
    ``a`` seed 1 failed; ``b``'s translation errors are ``seed + frame index`` metres."""
    for localizer, seed in (("b", 1), ("b", 0), ("a", 0), ("a", 1)):
        base = {"dataset": "synthetic", "scene": SCENE, "localizer": localizer, "seed": seed}
        job = store.job_dir(run_dir, _job(localizer, seed))
        if (localizer, seed) == ("a", 1):
            record = {**base, "status": "failed", "message": "JobFailed: x", "metrics": {}}
            store.write_json(job / store.JOB_FILE, record)
            continue
        errors = seed + np.arange(8.0)
        frame = pd.DataFrame(np.nan, index=range(8), columns=store.PREDICTION_COLUMNS)
        frame = frame.assign(sequence=[n.split("/")[0] for n in NAMES], frame=NAMES,
                             localized=True, translation_error_m=errors, rotation_error_deg=1.0,
                             cx=errors, cy=0.0, cz=0.0, gt_cx=0.0, gt_cy=0.0, gt_cz=0.0,
                             info="{}")  # fmt: skip
        summary = evaluation.score(frame)
        store.write_job(job, frame, summary, {**base, "status": "done", "message": "",
                                              "metrics": summary})  # fmt: skip
    aggregate(run_dir, block=3)
    return run_dir


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    return write_run(tmp_path / "run")


def test_load_run_reads_the_records_and_metrics_or_refuses_a_plain_folder(run_dir, tmp_path):
    run = load_run(run_dir)
    assert [job for job, _ in run.jobs] == json.loads((run_dir / "run.json").read_text())["jobs"]
    assert set(run.metrics["scene"]) == {SCENE} and run.metrics["seed"].dtype.kind == "i"
    assert dict(zip(run.metrics["localizer"] + run.metrics["seed"].astype(str),
                    run.metrics["status"], strict=True))["a1"] == "failed"  # fmt: skip
    assert read_metrics(run_dir).equals(run.metrics)
    assert run_block(run) == 3
    # without metrics.csv (a run interrupted before it) the job records give the same rows
    (run_dir / store.RUN_METRICS_FILE).unlink()
    again = load_run(run_dir).metrics
    columns = ["scene", "localizer", "seed", "status", "median_translation_m"]
    key = ["localizer", "seed"]
    pd.testing.assert_frame_equal(
        again[columns].sort_values(key).reset_index(drop=True),
        run.metrics[columns].sort_values(key).reset_index(drop=True),
    )
    with pytest.raises(LocbenchError, match="no run.json"):
        load_run(tmp_path)


def test_scene_jobs_and_query_errors_of_the_finished_jobs(run_dir):
    run = load_run(run_dir)
    job_set = run_statistics.JobSet("synthetic", (SCENE,), ("b", "a"), (0, 1))
    # column order, then seed order; the failed job is not among them
    assert scene_jobs(run, job_set, SCENE) == [
        ("b", _job("b", 0), 0),
        ("b", _job("b", 1), 1),
        ("a", _job("a", 0), 0),
    ]
    errors = run_query_errors(run, job_set)
    assert set(errors) == {(SCENE, "b"), (SCENE, "a")}
    b = errors[(SCENE, "b")]
    assert b.seeds == (0, 1) and b.queries == tuple(NAMES)
    np.testing.assert_allclose(b.errors, [np.arange(8.0), 1 + np.arange(8.0)])


def test_predictions_of_an_unusable_job_are_none(run_dir):
    frame = read_job_predictions(run_dir, _job("b", 0))
    assert list(frame["frame"]) == NAMES
    np.testing.assert_allclose(prediction_centres(frame)[:, 0], np.arange(8.0))
    np.testing.assert_allclose(prediction_centres(frame, "gt_"), 0.0)
    assert read_job_predictions(run_dir, _job("a", 1)) is None  # failed: no predictions
    predictions_csv = store.job_dir(run_dir, _job("b", 0)) / "predictions.csv"
    predictions_csv.write_text(predictions_csv.read_text().splitlines()[0] + "\n")
    assert read_job_predictions(run_dir, _job("b", 0)) is None
    assert Predictions(load_run(run_dir)).get(_job("b", 0)) is None
    assert Predictions(load_run(run_dir)).get(_job("b", 1))["frame"].tolist() == NAMES


def test_a_damaged_job_record_is_an_error_not_missing_predictions(run_dir):
    (store.job_dir(run_dir, _job("b", 0)) / "job.json").write_text("{not json")
    with pytest.raises(DamagedRecord, match=r"jobs/.*b__seed0/job\.json"):
        read_job_predictions(run_dir, _job("b", 0))


def test_study_variants_are_run_folders_below_the_study(run_dir, tmp_path):
    study = tmp_path / "study"
    (study / "runs").mkdir(parents=True)
    write_run(study / "runs" / "x")

    def write(variants: dict) -> None:
        text = json.dumps({"study": "delta", "command": "locbench study delta",
                           "variants": variants})  # fmt: skip
        (study / "study.json").write_text(text)

    write({"x": "runs/x"})
    manifest, folders = read_study_variants(study)
    assert manifest.study == "delta" and folders == [study / "runs" / "x"]
    write({"x": "runs/x", "y": "runs"})
    with pytest.raises(LocbenchError, match="'y'.* is not a run folder"):
        read_study_variants(study)
    (study / "runs" / "z").symlink_to("x")
    for second in ("runs/x", "runs/z"):  # two variants, one folder (z links to x)
        write({"x": "runs/x", "y": second})
        with pytest.raises(LocbenchError, match=r"variants 'x' and 'y' are one folder \(runs/x\)"):
            read_study_variants(study)
    (study / "self").symlink_to(study)
    write({"x": "self"})
    with pytest.raises(LocbenchError, match="the study folder itself"):
        read_study_variants(study)
    write({"x": "../run"})
    with pytest.raises(DamagedRecord):
        read_study_variants(study)


def test_a_run_folder_from_before_units_reads_as_metres(run_dir, capsys):
    """Job records without ``units`` and a metrics.csv without its column, as written
    before scenes had units: metres, the default recalls, and a report as before."""
    from runfolders import call

    path = run_dir / store.RUN_METRICS_FILE
    old = pd.read_csv(path)
    old.drop(columns="units").to_csv(path, index=False)
    assert "units" not in pd.read_csv(path).columns
    assert set(load_run(run_dir).metrics["units"]) == {"m"}
    (js,) = run_statistics.job_sets(load_run(run_dir).metrics, load_run(run_dir).manifest)
    assert js.table_unit == "m" and js.rows[-1] == run_statistics.AVERAGE
    code, out, err = call(capsys, "report", run_dir)
    assert code == 0, err
    table = (run_dir / "table.md").read_text()
    assert "m, 1.00°" in table and "model units" not in table
    assert "Recall <0.25m, 2°" in (run_dir / "details.md").read_text()
    assert set(pd.read_csv(path)["units"]) == {"m"}  # rewritten with the column
