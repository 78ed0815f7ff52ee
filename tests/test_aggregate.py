"""The run folder's aggregate files come from its job folders, checked, under a lock."""

import subprocess
import sys

import pytest
from snapshots import snapshot
from test_cli import TESTS, locbench
from testdata import QUICK_RETRIEVAL

from locbench import store
from locbench.aggregate import aggregate
from locbench.runner import RunConfig, run


def _config(scene, tmp_path, localizers, **kw):
    return RunConfig(
        dataset="cambridge",
        root=scene.root,
        localizers=localizers,
        out=tmp_path / "run",
        workdir=tmp_path / "cache",
        overrides={"retrieval": QUICK_RETRIEVAL} if "retrieval" in localizers else {},
        **kw,
    )


def test_a_second_run_into_the_folder_adds_to_the_first(cambridge_scene, tmp_path):
    run(_config(cambridge_scene, tmp_path, ("mean-pose", "retrieval")))
    run(_config(cambridge_scene, tmp_path, ("mean-pose",)))
    metrics = store.read_csv(tmp_path / "run" / "metrics.csv")
    assert list(metrics["localizer"]) == ["mean-pose", "retrieval"]
    manifest = store.read_json(tmp_path / "run" / "run.json")
    assert set(manifest["localizers"]) == {"mean-pose", "retrieval"}
    assert [h["command"] for h in manifest["history"]] == []  # API runs record no command


def test_concurrent_runs_into_one_folder_lose_nothing(cambridge_scene, tmp_path):
    def start(localizers):
        return subprocess.Popen(
            [sys.executable, "-m", "locbench", "compare", "--dataset", "cambridge",
             "--root", str(cambridge_scene.root), "--localizers", localizers,
             "--out", str(tmp_path / "run"), "--workdir", str(tmp_path / "cache")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**__import__("os").environ, "PYTHONPATH": str(TESTS)},
        )  # fmt: skip

    first, second = start("mean-pose,retrieval"), start("mean-pose")
    for process in (first, second):
        _, err = process.communicate(timeout=300)
        assert process.returncode == 0, err
    metrics = store.read_csv(tmp_path / "run" / "metrics.csv")
    assert sorted(metrics["localizer"]) == ["mean-pose", "retrieval"]
    table = (tmp_path / "run" / "table.md").read_text()
    assert "mean-pose" in table and "retrieval" in table
    manifest = store.read_json(tmp_path / "run" / "run.json")
    assert len(manifest["jobs"]) == 2 and len(manifest["history"]) == 2


@pytest.mark.parametrize(
    "damage, reason",
    [
        (lambda p: p.write_bytes(b""), "does not match its job.json"),
        (lambda p: p.unlink(), "predictions file is missing"),
        (lambda p: p.write_text("\n".join(p.read_text().splitlines()[:-1]) + "\n"), "sha256"),
    ],
)
def test_report_names_an_unusable_job_and_compare_redoes_it(
    cambridge_scene, tmp_path, damage, reason
):
    config = _config(cambridge_scene, tmp_path, ("mean-pose", "retrieval"))
    run(config)
    job = tmp_path / "run" / "jobs" / "cambridge__Toy__retrieval__seed0"
    damage(job / "predictions.csv")
    out = locbench("report", tmp_path / "run")
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert "cambridge__Toy__retrieval__seed0" in out.stderr and reason in out.stderr
    metrics = store.read_csv(tmp_path / "run" / "metrics.csv")
    assert list(metrics["localizer"]) == ["mean-pose"]
    manifest = store.read_json(tmp_path / "run" / "run.json")
    assert manifest["unusable_jobs"][0]["job_id"] == job.name
    assert "unusable job left out" in (tmp_path / "run" / "README.md").read_text()
    result = run(config)  # the damaged job is redone, the other reused
    assert [r.get("reused", False) for r in result.records] == [True, False]
    assert list(store.read_csv(tmp_path / "run" / "metrics.csv")["localizer"]) == [
        "mean-pose",
        "retrieval",
    ]


def test_a_truncated_metrics_csv_is_rebuilt_from_the_job_folders(cambridge_scene, tmp_path):
    run(_config(cambridge_scene, tmp_path, ("mean-pose", "retrieval")))
    path = tmp_path / "run" / "metrics.csv"
    full = path.read_text()
    path.write_text(full.splitlines()[0] + "\n" + full.splitlines()[1][:20])
    out = locbench("report", tmp_path / "run")
    assert out.returncode == 0, out.stderr
    assert path.read_text() == full


def test_rescoring_rewrites_only_scores(cambridge_scene, tmp_path):
    result = run(_config(cambridge_scene, tmp_path, ("mean-pose",)))
    job = store.job_dir(result.run_dir, result.records[0]["job_id"])
    before = snapshot(job)
    aggregated = aggregate(result.run_dir, thresholds=[(3.0, 30.0)])
    assert "recall_3m_30deg" in aggregated.records[0]["metrics"]
    after = snapshot(job)
    assert {k for k in before if before[k] != after[k]} == {"metrics.json"}
    assert aggregate(result.run_dir).manifest["thresholds"] == [[3.0, 30.0]]  # kept
