"""``locbench report STUDY``: a study decided again from the files it commits.

Each test works on what a fresh clone holds of a miniature study (the files that the
repository's .gitignore lets through, found by git itself), with an empty cache: the
re-decision must not need the scenes, the models or a fit.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from runfolders import assert_one_error, call
from snapshots import snapshot

from locbench.studies import STUDIES

REPOSITORY = Path(__file__).resolve().parents[2]
# The study's own files, which the re-decision writes again.
STUDY_FILES = ("README.md", "study.json", "table.md", "table.tex", "table.csv", "index.html")


def committed_copy(study: Path, target: Path) -> Path:
    """The files of ``study`` that a commit of ``reports/<name>`` holds (the repository's
    .gitignore applied by git), copied to ``target``: what a fresh clone has."""
    repo = target.parent / f"{target.name}-repo"
    shutil.copytree(study, repo / "reports" / study.name)
    shutil.copy(REPOSITORY / ".gitignore", repo / ".gitignore")
    git = ["git", "-C", str(repo)]
    subprocess.run([*git, "init", "-q"], check=True)
    listed = subprocess.run(
        [*git, "ls-files", "--others", "--exclude-standard", "-z", "reports"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    for name in filter(None, listed.split("\0")):
        source = repo / name
        destination = target / Path(name).relative_to(Path("reports") / study.name)
        destination.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(source, destination)
    shutil.rmtree(repo)
    return target


def close_scenes_and_fits(monkeypatch, cache: Path) -> None:
    """An empty cache, and every way to a scene, a fit or a localization closed."""
    monkeypatch.setenv("LOCBENCH_CACHE", str(cache))

    def closed(*args, **kwargs):
        raise AssertionError("a re-decision rendered a scene or ran a job")

    from locbench.datasets.synthetic import generator
    from locbench.studies import occlusion, pipeline, running

    monkeypatch.setattr(pipeline, "run_variants", closed)
    monkeypatch.setattr(running, "run_matrix", closed)
    monkeypatch.setattr(generator, "ensure_scene", closed)
    monkeypatch.setattr(occlusion, "scene_info", closed)


@pytest.mark.parametrize("name", sorted(STUDIES))
def test_a_fresh_clone_decides_the_study_again_byte_for_byte(
    name, miniature_study, tmp_path, capsys, monkeypatch
):
    study = miniature_study(name)
    clone = committed_copy(study, tmp_path / name)
    close_scenes_and_fits(monkeypatch, tmp_path / "empty-cache")
    kept = {p.relative_to(clone).as_posix() for p in clone.rglob("*") if p.is_file()}
    assert not any("/plots/" in k or k.endswith(("poses.txt", "/README.md")) for k in kept)
    assert any(k.endswith("/predictions.csv") for k in kept)
    for stale in STUDY_FILES[2:]:  # the re-decision writes them, it does not keep them
        (clone / stale).write_text("stale\n")
    (clone / "README.md").unlink()
    manifest = json.loads((clone / "study.json").read_text())
    (clone / "study.json").write_text(json.dumps({**manifest, "findings": ["stale"]}))
    shutil.rmtree(clone / "plots")
    code, out, err = call(capsys, "report", clone)
    assert code == 0, err
    assert out.strip() == (clone / "table.md").read_text().strip()  # the table alone
    for relative in (*STUDY_FILES, *(p.relative_to(study) for p in (study / "plots").rglob("*"))):
        assert (clone / relative).read_bytes() == (study / relative).read_bytes(), relative
    for relative in kept:  # the committed files as they were (no diff after a report)
        assert (clone / relative).read_bytes() == (study / relative).read_bytes(), relative
    # each variant's own report rendered again, from the same files
    variant = next(iter(json.loads((study / "study.json").read_text())["variants"].values()))
    assert (clone / variant / "README.md").read_bytes() == (
        study / variant / "README.md"
    ).read_bytes()
    # its page too, but for the thumbnails: the study's jobs wrote them (frames/), a clone
    # has none (derived files, not committed) and shows placeholders
    assert any(p.suffix == ".jpg" for p in (study / variant / "frames").rglob("*"))
    assert not (clone / variant / "frames").exists()
    without = re.sub(r'"frames/[^"]*\.jpg"', '""', (study / variant / "index.html").read_text())
    assert (clone / variant / "index.html").read_text() == without


def _set_errors(run_dir: Path, job: str, errors: pd.Series) -> None:
    """Replace a job's per-query translation errors (and its record's checksum, as a job
    that localized so would have written it)."""
    directory = run_dir / "jobs" / job
    frame = pd.read_csv(directory / "predictions.csv", dtype={"sequence": str, "frame": str})
    frame["translation_error_m"] = frame["frame"].map(errors).to_numpy()
    frame.to_csv(directory / "predictions.csv", index=False, lineterminator="\n")
    record = json.loads((directory / "job.json").read_text())
    record["predictions_sha256"] = hashlib.sha256(
        (directory / "predictions.csv").read_bytes()
    ).hexdigest()
    (directory / "job.json").write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")


def _errors(run_dir: Path, job: str) -> pd.Series:
    frame = pd.read_csv(run_dir / "jobs" / job / "predictions.csv", dtype={"frame": str})
    return frame.set_index("frame")["translation_error_m"]


JOB = "synthetic__urban-canyon-perspective-90__lstm-reg__seed0"


def test_edited_per_query_errors_change_the_verdict(miniature_study, tmp_path, capsys):
    clone = committed_copy(miniature_study("delta"), tmp_path / "delta")
    baseline = _errors(clone / "runs" / "delta0", JOB)
    assert (baseline > 0).all() and baseline.notna().all()
    # shifts of every query: a scaled error would scale its walks' spread with it
    lowered = baseline - 0.9 * baseline.min()
    for edit, word in ((baseline + 5.0, "raises"), (lowered, "lowers")):
        _set_errors(clone / "runs" / "delta0.02", JOB, edit)
        code, _, err = call(capsys, "report", clone)
        assert code == 0, err
        found = json.loads((clone / "study.json").read_text())["findings"]
        line = next(x for x in found if "δ = 0.02 against δ = 0" in x)
        assert line.startswith(f"δ = 0.02 {word} the error") and "separated" in line, line
        assert f"- {line}" in (clone / "README.md").read_text()
    table = pd.read_csv(clone / "table.csv")
    median = table.loc[table["delta"] == 0.02, "median_translation_m"].iloc[0]
    assert median == pytest.approx(float(lowered.median()))


def test_incomplete_data_is_a_one_line_error_and_changes_nothing(miniature_study, tmp_path, capsys):
    clone = committed_copy(miniature_study("delta"), tmp_path / "delta")
    (clone / "runs" / "delta0.02" / "jobs" / JOB / "predictions.csv").unlink()
    before = snapshot(clone)
    code, _, err = call(capsys, "report", clone)
    assert_one_error(code, err, "incomplete", f"runs/delta0.02/jobs/{JOB}/predictions.csv")
    assert snapshot(clone) == before
    shutil.rmtree(clone / "runs" / "delta0.02")
    code, _, err = call(capsys, "report", clone)
    assert_one_error(code, err, "delta0.02", "run.json")
    (clone / "runs" / "delta0" / "jobs" / JOB / "job.json").unlink()
    shutil.rmtree(clone / "runs" / "delta0.0002" / "jobs")
    shutil.copytree(miniature_study("delta") / "runs" / "delta0.02", clone / "runs" / "delta0.02")
    code, _, err = call(capsys, "report", clone)
    line = assert_one_error(code, err, f"runs/delta0/jobs/{JOB}/job.json", "runs/delta0.0002")
    assert "rerun `locbench study delta" in line


def test_a_failed_redecision_leaves_the_folder_as_it_was(
    miniature_study, tmp_path, capsys, monkeypatch
):
    from locbench.studies import output

    clone = committed_copy(miniature_study("delta"), tmp_path / "delta")
    before = snapshot(clone)

    def fails(*args, **kwargs):
        raise RuntimeError("the disk went away")

    # after every variant is staged (its report, a new block length): nothing of it lands
    monkeypatch.setattr(output, "redecided_manifest", fails)
    with pytest.raises(RuntimeError):
        call(capsys, "report", clone, "--block", "2")
    assert snapshot(clone) == before
    monkeypatch.undo()
    code, _, err = call(capsys, "report", clone, "--block", "2")  # --block as for a run
    assert code == 0, err
    for variant in ("delta0", "delta0.0002", "delta0.02"):
        assert (
            json.loads((clone / "runs" / variant / "run.json").read_text())["bootstrap_block"] == 2
        )
    assert json.loads((clone / "study.json").read_text())["bootstrap_block"] == 2


def test_cli_redecides_a_committed_study_in_a_fresh_process(miniature_study, tmp_path):
    study = miniature_study("delta")
    clone = committed_copy(study, tmp_path / "delta")
    env = {**os.environ, "LOCBENCH_CACHE": str(tmp_path / "empty-cache")}
    done = subprocess.run(
        [sys.executable, "-m", "locbench", "report", str(clone)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert done.returncode == 0, done.stderr
    assert "re-decided the study from 3 variant run folder(s) (3 jobs'" in done.stderr
    # stdout: the study's table alone (its README, findings included, stays in the file)
    assert done.stdout.strip() == (clone / "table.md").read_text().strip()
    assert (clone / "README.md").read_bytes() == (study / "README.md").read_bytes()
    assert not (tmp_path / "empty-cache").exists()  # no scene, no model


def test_a_study_json_of_no_known_study_or_configuration_is_one_line(
    miniature_study, tmp_path, capsys
):
    clone = committed_copy(miniature_study("delta"), tmp_path / "delta")
    manifest = json.loads((clone / "study.json").read_text())
    before = snapshot(clone)
    for edit, code, needle in (
        ({"study": "nosuch"}, 2, "unknown study 'nosuch'"),
        ({"conf": {"deltas": [0.0]}}, 1, "conf: not the delta study's options"),
    ):
        (clone / "study.json").write_text(json.dumps({**manifest, **edit}))
        found, _, err = call(capsys, "report", clone)
        assert_one_error(found, err, "study.json", needle, codes=(code,))
    (clone / "study.json").write_bytes(before["study.json"])
    assert snapshot(clone) == before
