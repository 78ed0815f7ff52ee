"""What a run folder guarantees (issue 21): a closed world, one identity per job, one
ground truth per table, all or nothing. Each case is a command a hostile user could type;
the folders are small mean-pose runs built once and copied."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from executor_plugins import ScriptedExecutor
from runfolders import (
    assert_one_error,
    call,
    copy_run,
    make_run,
    write_results,
)
from snapshots import snapshot
from testdata import write_cambridge_scene

from locbench import store
from locbench.errors import ConfigError
from locbench.runner import RunConfig, Runner

TESTS = Path(__file__).parent


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """(scene fixture, a rendered mean-pose run folder), built once for the module."""
    return make_run(tmp_path_factory.mktemp("base"))


@pytest.fixture
def folder(base, tmp_path):
    """A fresh copy of the base run: (scene fixture, run folder)."""
    return base[0], copy_run(base[1], tmp_path / "run")


def _common(fixture, run_dir):
    return ["--dataset", "cambridge", "--root", fixture.root, "--out", run_dir]


# -- a closed world ------------------------------------------------------------------


def _study(tmp_path, run_dir, variant: str) -> Path:
    study = tmp_path / "study"
    study.mkdir()
    (study / "study.json").write_text(json.dumps({"study": "x", "variants": {"a": variant}}))
    return study


@pytest.mark.parametrize("kind", ["absolute", "dotdot", "symlink"])
def test_study_variants_outside_the_study_are_refused(folder, tmp_path, capsys, kind):
    _, run_dir = folder
    outside = snapshot(run_dir)
    if kind == "absolute":
        study = _study(tmp_path, run_dir, str(run_dir))
    elif kind == "dotdot":
        study = _study(tmp_path, run_dir, "../run")
    else:
        study = _study(tmp_path, run_dir, "runs/a")
        (study / "runs").mkdir()
        (study / "runs" / "a").symlink_to(run_dir)
    code, _, err = call(capsys, "report", study, "--threshold", "1,10")
    assert_one_error(code, err, "study.json" if kind != "symlink" else "outside", codes=(1, 2))
    assert snapshot(run_dir) == outside


def test_a_plots_link_to_another_folder_is_never_written_through(folder, tmp_path, capsys):
    _, run_dir = folder
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "errors_mine.png").write_bytes(b"not yours")
    (elsewhere / "trajectory_mine.png").write_bytes(b"not yours either")
    for png in (run_dir / "plots").iterdir():
        png.unlink()
    (run_dir / "plots").rmdir()
    (run_dir / "plots").symlink_to(elsewhere)
    before, theirs = snapshot(run_dir), snapshot(elsewhere)
    code, _, err = call(capsys, "report", run_dir)
    assert_one_error(code, err, "outside the run folder")
    assert snapshot(elsewhere) == theirs and snapshot(run_dir) == before


@pytest.mark.parametrize("what", ["table", "job"])
def test_a_table_or_job_folder_link_out_of_the_folder_is_refused(folder, tmp_path, capsys, what):
    fixture, run_dir = folder
    elsewhere = tmp_path / "elsewhere"
    if what == "table":
        elsewhere.mkdir()
        (elsewhere / "table.md").write_text("someone else's table\n")
        (run_dir / "table.md").unlink()
        (run_dir / "table.md").symlink_to(elsewhere / "table.md")
    else:
        (job,) = (run_dir / "jobs").iterdir()
        job.rename(elsewhere)
        job.symlink_to(elsewhere)
    before, theirs = snapshot(run_dir), snapshot(elsewhere)
    code, _, err = call(capsys, "report", run_dir, "--threshold", "1,10")
    assert_one_error(code, err, "outside the run folder")
    assert snapshot(elsewhere) == theirs and snapshot(run_dir) == before
    if what == "job":  # a job redone never writes through it either
        code, _, err = call(
            capsys, "compare", *_common(fixture, run_dir), "--localizers", "mean-pose",
            "--overwrite", "--workdir", tmp_path / "cache",
        )  # fmt: skip
        assert_one_error(code, err, "outside the run folder")
        assert snapshot(elsewhere) == theirs and snapshot(run_dir) == before


# -- one identity per job --------------------------------------------------------------


def test_names_that_map_to_one_folder_keep_both_results(folder, tmp_path, capsys):
    fixture, run_dir = folder
    results = write_results(tmp_path / "truth.txt", fixture.test)
    for names in ("my method,a/b", "my_method,a_b"):  # one call, then another
        code, _, err = call(capsys, "evaluate", *_common(fixture, run_dir), "--predictions",
                            f"{results},{results}", "--name", names)  # fmt: skip
        assert code == 0, err
    metrics = store.read_csv(run_dir / "metrics.csv").set_index("localizer")
    for name in ("my method", "my_method", "a/b", "a_b"):
        assert metrics.loc[name, "median_translation_m"] < 1e-9, name
    assert len(set(store.read_json(run_dir / "run.json")["jobs"])) == 5


def test_a_pipe_in_a_name_is_escaped_in_every_table(folder, tmp_path, capsys):
    fixture, run_dir = folder
    results = write_results(tmp_path / "truth.txt", fixture.test)
    code, _, err = call(
        capsys, "evaluate", *_common(fixture, run_dir), "--predictions", results,
        "--name", "a|b",
    )  # fmt: skip
    assert code == 0, err
    rows = [line for line in (run_dir / "table.md").read_text().splitlines() if "|" in line]
    cells = {line.replace("\\|", "").count("|") for line in rows}
    assert len(cells) == 1, rows  # every row has as many cells as the header
    assert "a\\|b" in rows[0]
    assert r"a\textbar{}b" in (run_dir / "table.tex").read_text()
    assert "a|b" in set(store.read_csv(run_dir / "table.csv")["localizer"])


def test_compare_never_replaces_an_evaluated_column_nor_the_reverse(base, tmp_path, capsys):
    fixture, _ = base
    results = write_results(tmp_path / "truth.txt", fixture.test)
    evaluated = tmp_path / "evaluated"
    cache = ["--workdir", tmp_path / "cache"]
    code, _, err = call(
        capsys, "evaluate", *_common(fixture, evaluated), "--predictions", results,
        "--name", "mean-pose",
    )  # fmt: skip
    assert code == 0, err
    before = snapshot(evaluated)
    code, _, err = call(
        capsys, "compare", *_common(fixture, evaluated), "--localizers", "mean-pose", *cache
    )
    line = assert_one_error(code, err, "already has a column 'mean-pose'", "--overwrite")
    assert "results file" in line and snapshot(evaluated) == before
    # the reverse order: the same refusal
    computed = copy_run(base[1], tmp_path / "computed")
    before = snapshot(computed)
    code, _, err = call(
        capsys, "evaluate", *_common(fixture, computed), "--predictions", results,
        "--name", "mean-pose",
    )  # fmt: skip
    line = assert_one_error(code, err, "already has a column 'mean-pose'", "--overwrite")
    assert "class baselines" in line and snapshot(computed) == before
    code, _, err = call(
        capsys, "evaluate", *_common(fixture, computed), "--predictions", results,
        "--name", "mean-pose", "--overwrite",
    )  # fmt: skip
    assert code == 0, err
    metrics = store.read_csv(computed / "metrics.csv")
    assert len(metrics) == 1 and metrics["median_translation_m"].iloc[0] < 1e-9


def test_a_column_evaluated_while_compare_runs_is_never_replaced(base, tmp_path, capsys):
    """The identity check and the job's write are one critical section: a column that
    appears after compare checked the folder stops compare at its job's write."""
    import runfolders

    from locbench.evaluate import EvaluateConfig
    from locbench.jobs import job_id

    fixture, _ = base
    run_dir = tmp_path / "run"
    results = write_results(tmp_path / "truth.txt", fixture.test)
    evaluated = EvaluateConfig(
        dataset="cambridge", predictions=(results,), names=("racer",), out=run_dir,
        root=fixture.root,
    )  # fmt: skip
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runfolders.Racer, "evaluate_config", evaluated)
        code, _, err = call(
            capsys, "compare", *_common(fixture, run_dir), "--localizers", "runfolders:Racer",
            "--workdir", tmp_path / "cache",
        )  # fmt: skip
    assert_one_error(code, err, "already has a column 'racer'", "results file", "--overwrite")
    job = store.read_json(run_dir / "jobs" / job_id("cambridge", "Toy", "racer", 0) / "job.json")
    assert job["spec"] == "results file"  # the evaluated column stands
    metrics = store.read_csv(run_dir / "metrics.csv")
    assert list(metrics["localizer"]) == ["racer"] and metrics["median_translation_m"][0] < 1e-9


def test_concurrent_evaluations_under_one_name_leave_one_and_refuse_the_others(base, tmp_path):
    """Four ``evaluate --name same`` of different files into one folder, each started
    while the folder's lock is held: one writes the column, three are refused."""
    import logging
    import threading

    from locbench.evaluate import EvaluateConfig, evaluate
    from locbench.geometry import Pose
    from locbench.jobs import job_id

    fixture, _ = base
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    lock_file = str(run_dir / store.LOCK_FILE)
    waiting: set[str] = set()
    changed = threading.Condition()

    class Waiting(logging.Handler):  # filelock says when an acquire has to wait
        def emit(self, record):
            if "waiting" in record.getMessage() and lock_file in record.getMessage():
                with changed:
                    waiting.add(threading.current_thread().name)
                    changed.notify_all()

    outcomes: dict[str, object] = {}

    def one(k: int) -> None:
        poses = {n: Pose.from_quat_t(p.quat, p.t + 0.1 * k) for n, p in fixture.test.items()}
        path = write_results(tmp_path / f"results{k}.txt", poses)
        config = EvaluateConfig(
            dataset="cambridge", predictions=(path,), names=("same",), out=run_dir,
            root=fixture.root,
        )  # fmt: skip
        try:
            evaluate(config)
            outcomes[threading.current_thread().name] = path
        except ConfigError as exc:
            outcomes[threading.current_thread().name] = exc

    handler, logger = Waiting(logging.DEBUG), logging.getLogger("filelock")
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    threads = [threading.Thread(target=one, args=(k,), name=f"evaluate-{k}") for k in range(4)]
    try:
        with store.run_lock(run_dir):
            for thread in threads:
                thread.start()
            with changed:
                assert changed.wait_for(lambda: len(waiting) == 4, timeout=300), waiting
    finally:
        for thread in threads:
            thread.join(timeout=300)
        logger.removeHandler(handler)
        logger.setLevel(level)
    written = [v for v in outcomes.values() if isinstance(v, Path)]
    refused = [v for v in outcomes.values() if isinstance(v, ConfigError)]
    assert len(written) == 1 and len(refused) == 3, outcomes
    assert all("already has a column 'same'" in str(exc) for exc in refused), refused
    job = store.read_json(run_dir / "jobs" / job_id("cambridge", "Toy", "same", 0) / "job.json")
    assert job["source"]["sha256"] == store.file_sha256(written[0])  # the one that said so


def test_a_plugin_with_a_builtins_name_is_run_or_refused_never_reused(folder, capsys):
    fixture, run_dir = folder
    before = snapshot(run_dir)
    code, _, err = call(
        capsys, "compare", *_common(fixture, run_dir), "--localizers", "runfolders:Impostor",
        "--workdir", run_dir.parent / "cache",
    )  # fmt: skip
    assert_one_error(code, err, "already has a column 'mean-pose'", "runfolders:Impostor")
    assert snapshot(run_dir) == before


# -- one ground truth per table ----------------------------------------------------------


def test_another_root_with_a_scene_of_the_same_name_is_refused(folder, tmp_path, capsys):
    fixture, run_dir = folder
    other = write_cambridge_scene(tmp_path / "Other", frames=4, seed=7)
    results = write_results(tmp_path / "truth.txt", other.test)
    before = snapshot(run_dir)
    code, _, err = call(
        capsys, "evaluate", "--dataset", "cambridge", "--root", other.root, "--out", run_dir,
        "--predictions", results, "--name", "oracle",
    )  # fmt: skip
    assert_one_error(code, err, "option --root", "one ground truth per table")
    assert snapshot(run_dir) == before


def test_a_pseudo_ground_truth_into_a_run_scored_on_the_dataset_is_refused(tmp_path, capsys):
    from datasets.test_sevenscenes import _write_pgt
    from testdata import write_seven_scenes

    folder_, truth = write_seven_scenes(tmp_path / "7Scenes", frames=4)
    moved = _write_pgt(tmp_path / "pgt", folder_, truth)
    run_dir = tmp_path / "run"
    common = ["--dataset", "7scenes", "--root", tmp_path / "7Scenes", "--out", run_dir]
    code, _, err = call(capsys, "compare", *common, "--localizers", "mean-pose",
                        "--workdir", tmp_path / "cache")  # fmt: skip
    assert code == 0, err
    before = snapshot(run_dir)
    tests = {k: v for k, v in moved.items() if k.startswith("seq-03")}
    results = write_results(tmp_path / "sfm.txt", tests)
    code, _, err = call(
        capsys, "evaluate", *common, "--gt", "sfm", "--gt-root", tmp_path / "pgt",
        "--predictions", results, "--name", "oracle",
    )  # fmt: skip
    assert_one_error(code, err, "option --gt sfm", "the dataset's own poses")
    assert snapshot(run_dir) == before
    # into its own folder it is scored, and the caption says so for every column
    own = tmp_path / "sfm-run"
    code, _, err = call(
        capsys, "evaluate", "--dataset", "7scenes", "--root", tmp_path / "7Scenes", "--out", own,
        "--gt", "sfm", "--gt-root", tmp_path / "pgt", "--predictions", results, "--name", "oracle",
    )  # fmt: skip
    assert code == 0, err
    assert "SfM pseudo ground truth" in (own / "table.md").read_text()
    assert "(every column)" in (own / "table.md").read_text()


# -- all or nothing ----------------------------------------------------------------------


def test_an_overflow_in_a_later_file_writes_nothing(folder, tmp_path, capsys):
    fixture, run_dir = folder
    good = write_results(tmp_path / "good.txt", fixture.test)
    big = write_results(tmp_path / "big.txt", fixture.test, big=1e308)
    before = snapshot(run_dir)
    files = f"{good},{big}"
    code, _, err = call(capsys, "evaluate", *_common(fixture, run_dir), "--predictions", files,
                        "--name", "good,big")  # fmt: skip
    assert_one_error(code, err, str(big))
    assert snapshot(run_dir) == before
    new = tmp_path / "new" / "run"
    code, _, err = call(capsys, "evaluate", *_common(fixture, new), "--predictions", files,
                        "--name", "good,big")  # fmt: skip
    assert_one_error(code, err, str(big))
    assert not (tmp_path / "new").exists()


def test_a_failed_executor_start_changes_no_run_folder(folder, tmp_path):
    fixture, run_dir = folder
    before = snapshot(run_dir)
    for out in (run_dir, tmp_path / "fresh"):
        config = RunConfig(dataset="cambridge", root=fixture.root, localizers=("mean-pose",),
                           out=out, workdir=tmp_path / "cache", device="cpu",
                           command="locbench compare --executor slurm")  # fmt: skip
        with pytest.raises(ConfigError, match="srun"):
            # a start that fails as a missing ``srun`` does, before any job
            failing = ConfigError("option --executor slurm: Could not detect slurm (no srun)")
            Runner(config).run(ScriptedExecutor(fail=failing))
    assert snapshot(run_dir) == before
    assert not (tmp_path / "fresh").exists()


_FULL_DISK = """
import json, os, resource, signal, sys
from pathlib import Path
from locbench import cli
from snapshots import snapshot

signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
unlimited = resource.getrlimit(resource.RLIMIT_FSIZE)
out = []
for limit, argv, watched in json.loads(sys.argv[1]):
    before = snapshot(Path(watched))
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, unlimited[1]))
    try:
        code = cli.main(argv)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, unlimited)
    after = snapshot(Path(watched))
    out.append([code, before == after, sorted(set(before) ^ set(after))])
print("RESULT " + json.dumps(out))
"""


def test_a_full_disk_at_any_point_leaves_the_folder_as_it_was(base, folder, tmp_path):
    """A file-size limit (RLIMIT_FSIZE) makes the first write larger than it fail, as a
    full disk does: at the jobs' metrics, at the run's manifest, at the plots, at a
    job's predictions."""
    fixture, run_dir = folder
    cache = base[1].parent / "cache"  # mean-pose's model is there: no fit writes
    results = write_results(tmp_path / "truth.txt", fixture.test)
    report = ["report", str(run_dir), "--threshold", "1,10"]
    new = tmp_path / "new"
    evaluate = ["evaluate", *map(str, _common(fixture, new)), "--predictions", str(results),
                "--name", "oracle"]  # fmt: skip
    compare = ["compare", "--localizers", "mean-pose", "--workdir", str(cache)]
    cases = [[limit, report, str(run_dir)] for limit in (300, 1200, 30000)]
    cases += [[20000, evaluate, str(new)]]
    cases += [[300, [*compare, *map(str, _common(fixture, run_dir)), "--overwrite"], str(run_dir)]]
    cases += [[300, [*compare, *map(str, _common(fixture, new))], str(new)]]
    environ = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), *sys.path])}
    done = subprocess.run(
        [sys.executable, "-c", _FULL_DISK, json.dumps(cases)],
        capture_output=True, text=True, env=environ, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    (line,) = [x for x in done.stdout.splitlines() if x.startswith("RESULT ")]
    outcomes = json.loads(line[len("RESULT ") :])
    errors = [x for x in done.stderr.splitlines() if x.startswith("locbench: error:")]
    assert "Traceback" not in done.stderr
    assert len(errors) == 6 and all("cannot write" in e for e in errors), errors
    named = {e.split(": cannot write")[0].rsplit("/", 1)[-1] for e in errors}
    assert len(named) >= 4, named  # the limits stop it at different files
    for code, unchanged, _ in outcomes:
        assert code == 2 and unchanged
    assert not new.exists()


def test_report_after_a_predictions_file_was_emptied_names_it(folder, capsys):
    _, run_dir = folder
    (job,) = (run_dir / "jobs").iterdir()
    (job / "predictions.csv").write_text("")
    code, out, err = call(capsys, "report", run_dir)
    assert code == 1 and "Traceback" not in err
    assert "unusable and left out" in err.splitlines()[-1]
    assert str(job / "predictions.csv") in err.splitlines()[-1]
    assert "unusable job left out" in (run_dir / "README.md").read_text()


# -- a job folder is what its name says ----------------------------------------------------


def _job(run_dir: Path) -> Path:
    (job,) = (run_dir / "jobs").iterdir()
    return job


@pytest.mark.parametrize(
    ("field", "value"),
    [("localizer", "retrieval"), ("scene", "Other"), ("dataset", "sevenscenes"), ("seed", 1)],
)
def test_a_job_record_that_contradicts_its_folder_is_unusable_and_named(
    folder, capsys, field, value
):
    _, run_dir = folder
    job = _job(run_dir)
    record = store.read_json(job / "job.json")
    (job / "job.json").write_text(json.dumps({**record, field: value}))
    code, out, err = call(capsys, "report", run_dir)
    assert code == 1 and "Traceback" not in err, err
    last = err.splitlines()[-1]
    assert "unusable and left out" in last and str(job / "job.json") in last, last
    assert f"{value!r}" in last or str(value) in last, last
    assert len(store.read_csv(run_dir / "metrics.csv")) == 0
    assert store.read_json(run_dir / "run.json")["unusable_jobs"][0]["job_id"] == job.name


def test_a_job_folder_replaced_by_a_file_is_unusable_and_named(folder, capsys):
    _, run_dir = folder
    job = _job(run_dir)
    store.remove_entry(job)
    job.write_text("not a job folder\n")
    code, out, err = call(capsys, "report", run_dir)
    assert code == 1 and "Traceback" not in err, err
    last = err.splitlines()[-1]
    assert "unusable and left out" in last and f"{job}: is not a folder" in last, last


def _edit_predictions(job: Path, edit) -> None:
    """``edit`` the job's predictions table, with job.json's row count and sha256 made to
    match (a hand-edited file whose checksum was updated)."""
    import hashlib

    frame = store.read_predictions(job / "predictions.csv")
    text = store.csv_text(edit(frame))
    (job / "predictions.csv").write_text(text)
    record = store.read_json(job / "job.json")
    record["queries"] = text.count("\n") - 1
    record["predictions_sha256"] = hashlib.sha256(text.encode()).hexdigest()
    (job / "job.json").write_text(json.dumps(record))


def _set(column: str, value: float):
    def edit(frame):
        frame = frame.copy()
        frame.loc[0, column] = value
        return frame

    return edit


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (_set("translation_error_m", float("nan")), "translation_error_m"),
        (_set("translation_error_m", -1.0), "translation_error_m"),
        (_set("rotation_error_deg", float("nan")), "rotation_error_deg"),
        (_set("rotation_error_deg", -0.5), "rotation_error_deg"),
        (_set("rotation_error_deg", 181.0), "rotation_error_deg"),
        (lambda frame: pd.concat([frame, frame.iloc[[1]]], ignore_index=True), "twice"),
    ],
    ids=["nan-m", "negative-m", "nan-deg", "negative-deg", "over-180", "duplicate"],
)
def test_predictions_out_of_range_or_repeated_make_the_job_unusable(folder, capsys, edit, needle):
    _, run_dir = folder
    job = _job(run_dir)
    _edit_predictions(job, edit)
    code, out, err = call(capsys, "report", run_dir)
    assert code == 1 and "Traceback" not in err, err
    last = err.splitlines()[-1]
    assert "unusable and left out" in last and str(job / "predictions.csv") in last, last
    assert needle in last, last
    assert len(store.read_csv(run_dir / "metrics.csv")) == 0  # no "inf" cell
