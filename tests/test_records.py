"""Typed run-folder records (issue 22, finding 1): a missing, mistyped or out-of-range
field of job.json, run.json or study.json is one line naming the file and the field."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from runfolders import assert_one_error, call, copy_run, make_run
from snapshots import snapshot

REPORTS = Path(__file__).parents[1] / "reports"


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("records"))


def _edit(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


JOB_DAMAGE = [
    ("seed", lambda d: d.pop("seed"), "field 'seed' is missing"),
    ("scene", lambda d: d.pop("scene"), "field 'scene' is missing"),
    ("seed", lambda d: d.update(seed="x"), "field 'seed': expected an integer"),
    ("queries", lambda d: d.update(queries="x"), "field 'queries': expected an integer"),
    ("queries", lambda d: d.update(queries=-3), "field 'queries': expected a non-negative"),
    ("runtime_info", lambda d: d.update(runtime_info=[1]), "field 'runtime_info'"),
]


@pytest.mark.parametrize("field, change, message", JOB_DAMAGE)
def test_a_damaged_job_record_is_one_line_and_the_job_left_out(
    base, tmp_path, capsys, field, change, message
):
    run_dir = copy_run(base[1], tmp_path / "run")
    (job,) = (run_dir / "jobs").iterdir()
    _edit(job / "job.json", change)
    code, out, err = call(capsys, "report", run_dir)
    assert code == 1 and "Traceback" not in err
    last = err.splitlines()[-1]
    assert f"{job / 'job.json'}: {message}" in last, last


RUN_DAMAGE = [
    (lambda d: d.update(jobs=5), "field 'jobs': expected a list"),
    (lambda d: d.update(thresholds=[[1]]), "field 'thresholds': item 1: expected [metres"),
    (lambda d: d.update(thresholds="x"), "field 'thresholds': expected a list"),
    (lambda d: d.update(thresholds=[[-1, 5]]), "field 'thresholds': item 1: expected positive"),
    (lambda d: d.update(bootstrap_block="x"), "field 'bootstrap_block': expected an integer"),
    (lambda d: d.update(bootstrap_block=-5), "field 'bootstrap_block': expected a positive"),
]


@pytest.mark.parametrize("change, message", RUN_DAMAGE)
def test_a_damaged_run_manifest_is_one_line_exit_1_and_changes_nothing(
    base, tmp_path, capsys, change, message
):
    run_dir = copy_run(base[1], tmp_path / "run")
    _edit(run_dir / "run.json", change)
    before = snapshot(run_dir)
    code, _, err = call(capsys, "report", run_dir)
    assert_one_error(code, err, f"{run_dir / 'run.json'}: {message}", codes=(1,))
    assert snapshot(run_dir) == before


@pytest.mark.parametrize(
    "text, message",
    [
        ("[1, 2]", "not a study manifest (a JSON object)"),
        ("{not json", "not valid JSON"),
        ('{"variants": 3}', "field 'variants': expected a JSON object"),
        ('{"variants": {"a": "/abs"}}', "field 'variants': entry 'a': expected a folder below"),
        ('{"variants": {"a": "../x"}}', "field 'variants': entry 'a': expected a folder below"),
    ],
)
def test_a_damaged_study_manifest_is_one_line(tmp_path, capsys, text, message):
    study = tmp_path / "study"
    study.mkdir()
    (study / "study.json").write_text(text)
    code, _, err = call(capsys, "report", study)
    assert_one_error(code, err, f"{study / 'study.json'}: {message}", codes=(1,))
    assert sorted(p.name for p in study.iterdir()) == ["study.json"]


def test_the_records_of_the_committed_reports_round_trip():
    """Each committed record reads as its dataclass and writes back the same fields."""
    from locbench import store
    from locbench.records import JobRecord, RunManifest, StudyManifest

    jobs = sorted(REPORTS.glob("*/jobs/*/job.json"))
    runs = sorted(REPORTS.glob("*/run.json"))
    studies = sorted(REPORTS.glob("*/study.json"))
    assert jobs and runs and studies
    for paths, cls in ((jobs, JobRecord), (runs, RunManifest), (studies, StudyManifest)):
        for path in paths:
            assert cls.read(path).to_json() == store.read_json(path), path


def test_a_record_that_would_be_written_damaged_is_refused(tmp_path):
    from locbench import store
    from locbench.records import DamagedRecord

    with pytest.raises(DamagedRecord, match="field 'seed'"):
        store.write_job(
            tmp_path / "job",
            store.read_predictions(next(REPORTS.glob("compare/jobs/*/predictions.csv"))),
            {},
            {"dataset": "d", "scene": "s", "localizer": "l", "seed": "0", "status": "done"},
        )
    assert not (tmp_path / "job").exists()


def test_a_new_job_record_has_the_fields_a_job_writes():
    """JobRecord.new: the one constructor of jobs.py's and evaluate.py's records."""
    from types import MappingProxyType

    from locbench import __version__
    from locbench.records import JobRecord

    common = dict(job_id="d__s__l__seed1", dataset="d", scene="s", localizer="l", seed=1,
                  spec="l", preset=None, status="done", message="")  # fmt: skip
    record = JobRecord.new(
        **common, conf=MappingProxyType({"a": (1, 2)}), key="k", finished="2026-01-01"
    )
    assert record.to_json() == {
        **common,
        "conf": {"a": [1, 2]},
        "locbench_version": __version__,
        "fit_s": 0.0,
        "localize_s": 0.0,
        "key": "k",
        "finished": "2026-01-01",
    }
    assert record.extra == {"locbench_version": __version__, "finished": "2026-01-01"}
    assert JobRecord.from_json(record.to_json()) == record
    # identity and device only when there is one
    full = JobRecord.new(**common, conf={}, identity="class m:C", device="cpu", fit_s=2.5)
    assert full.identity == "class m:C" and full.extra["device"] == "cpu" and full.fit_s == 2.5


def test_non_finite_values_are_restored_from_their_strings():
    from locbench.records import restore_non_finite

    restored = restore_non_finite({"a": ["inf", "-inf", {"b": "nan"}], "c": "text", "d": 1})
    assert restored["a"][:2] == [float("inf"), float("-inf")]
    assert restored["a"][2]["b"] != restored["a"][2]["b"]  # nan
    assert restored["c"] == "text" and restored["d"] == 1


def test_every_record_field_is_typed_and_its_check_comes_from_the_type():
    from dataclasses import fields
    from typing import Any, get_type_hints

    from locbench.records import JobRecord, RunManifest, StudyManifest

    for cls in (JobRecord, RunManifest, StudyManifest):
        hints = get_type_hints(cls)
        assert set(cls.CHECKS) == {f.name for f in fields(cls)} - {"extra"}
        assert [name for name in cls.CHECKS if hints[name] is Any] == [], cls.__name__
    assert StudyManifest.CHECKS["variants"][1] and not StudyManifest.CHECKS["study"][1]
    assert RunManifest.CHECKS["thresholds"][0]([[1.0, 30.0]]) == [[1.0, 30.0]]
