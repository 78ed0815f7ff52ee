"""Property-based damage to run folders (issues 21 and 22).

Two levels:

- each record reader (``job.json``, ``run.json``, ``study.json``:
  :mod:`locbench.records`) gets a valid record with one field set to any JSON value or
  removed, or its text truncated or garbled. Property: it reads back as exactly the data
  written, or it raises :class:`~locbench.records.DamagedRecord` with one line that starts
  with the file and names the field that was changed; never another exception.
- ``locbench report`` on a copy of a small study folder (a ``study.json`` and one variant
  run folder) with one of ``job.json``, ``run.json``, ``study.json``, ``metrics.csv`` or
  ``predictions.csv`` damaged. Property: either one ``locbench: error:`` line (the last),
  exit 1 or 2, and nothing inside the folder changed; or a correct report: exit 0, or
  exit 1 naming the unusable job, and every job left in ``metrics.csv`` scored as the
  undamaged run scores it. In every case nothing outside the folder changes.
- ``locbench report`` on a copy of the run folder whose ``job.json`` is a valid record
  of another job than its folder's name says (another localizer, scene, dataset or
  seed), or whose job folder is a plain file. Property: exit 1, the last line names the
  job as unusable and left out, ``metrics.csv`` has no row for it, nothing outside the
  folder changes.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from runfolders import call, error_lines, make_run
from snapshots import snapshot

from locbench import store
from locbench.records import DamagedRecord, JobRecord, RunManifest, StudyManifest

READER_SETTINGS = settings(
    max_examples=40, derandomize=True, database=None, deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)  # fmt: skip
CLI_SETTINGS = settings(
    max_examples=2, derandomize=True, database=None, deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)  # fmt: skip
CONTRADICTION_SETTINGS = settings(CLI_SETTINGS, max_examples=10)

JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-10, 10**6) | st.text(max_size=4)
    | st.floats(allow_nan=False, allow_infinity=False, width=32),
    lambda inner: st.lists(inner, max_size=3)
    | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=5,
)  # fmt: skip


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """(scene root, a study folder whose variant ``runs/a`` is a rendered mean-pose run)."""
    root = tmp_path_factory.mktemp("fuzz-runs")
    fixture, run_dir = make_run(root)
    study = root / "study"
    (study / "runs").mkdir(parents=True)
    shutil.move(run_dir, study / "runs" / "a")
    # the run's own files name no absolute path, so the moved folder reports as it was
    (study / "study.json").write_text(
        json.dumps({"study": "fuzz", "command": "locbench study x", "variants": {"a": "runs/a"}})
    )
    return fixture.root, study


def _records(study: Path) -> dict[str, tuple[type, dict]]:
    run_dir = study / "runs" / "a"
    (job,) = (run_dir / "jobs").iterdir()
    return {
        "job.json": (JobRecord, store.read_json(job / "job.json")),
        "run.json": (RunManifest, store.read_json(run_dir / "run.json")),
        "study.json": (StudyManifest, store.read_json(study / "study.json")),
    }


@st.composite
def record_damage(draw, data: dict, known: list[str]):
    """(damaged text, the field changed or None)."""
    kind = draw(st.sampled_from(["set", "set", "drop", "truncate", "garble"]))
    text = json.dumps(data)
    if kind in ("set", "drop"):
        key = draw(st.sampled_from(sorted(set(known) | set(data)) + ["zz"]))
        changed = dict(data)
        if kind == "set":
            changed[key] = draw(JSON)
        else:
            changed.pop(key, None)
        return json.dumps(changed), key
    position = draw(st.integers(0, len(text)))
    if kind == "truncate":
        return text[:position], None
    return text[:position] + draw(st.sampled_from(["}", "\x00", "é", "[", '"'])) + text[
        position:
    ], None


@pytest.mark.parametrize("name", ["job.json", "run.json", "study.json"])
def test_any_damage_to_a_record_is_read_back_or_one_line_naming_the_field(world, name, tmp_path):
    cls, data = _records(world[1])[name]

    @READER_SETTINGS
    @given(record_damage(data, list(cls.CHECKS)))
    def check(damage):
        text, key = damage
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        try:
            record = cls.read(path)
        except DamagedRecord as exc:
            message = str(exc)
            assert message.startswith(f"{path}: ") and "\n" not in message
            if key in cls.CHECKS:
                assert f"'{key}'" in message, message
            return
        assert record.to_json() == store.read_json(path)

    check()


TARGETS = ["job.json", "run.json", "study.json", "metrics.csv", "predictions.csv"]


@st.composite
def folder_damage(draw, target: str):
    """(target file, a function of its text giving the damaged text, what was done)."""
    if target.endswith(".json"):
        key = draw(st.sampled_from(["seed", "scene", "status", "queries", "jobs", "thresholds",
                                    "bootstrap_block", "variants", "scored_on", "zz"]))  # fmt: skip
        value = draw(JSON)
        drop = draw(st.booleans())

        def edit(text: str) -> str:
            data = json.loads(text)
            if drop:
                data.pop(key, None)
            else:
                data[key] = value
            return json.dumps(data)

        return target, edit, f"{target}: {'drop' if drop else 'set'} {key}={value!r}"
    kind = draw(st.sampled_from(["empty", "truncate", "cell", "line"]))
    position, cell = draw(st.floats(0, 1)), draw(st.sampled_from(["", "x", "inf", "1e400", '"']))

    def edit_csv(text: str) -> str:
        if kind == "empty":
            return ""
        if kind == "truncate":
            return text[: int(len(text) * position)]
        lines = text.split("\n")
        i = min(int(len(lines) * position), len(lines) - 1)
        if kind == "line":
            return "\n".join(lines[:i] + lines[i + 1 :])
        fields = lines[i].split(",")
        fields[min(int(len(fields) * position), len(fields) - 1)] = cell
        lines[i] = ",".join(fields)
        return "\n".join(lines)

    return target, edit_csv, f"{target}: {kind} at {position:.2f} -> {cell!r}"


def _target_path(study: Path, target: str) -> Path:
    run_dir = study / "runs" / "a"
    if target == "study.json":
        return study / target
    if target in ("run.json", "metrics.csv"):
        return run_dir / target
    (job,) = (run_dir / "jobs").iterdir()
    return job / target


@pytest.mark.parametrize("target", TARGETS)
def test_report_on_a_damaged_run_folder_is_one_line_or_a_correct_report(world, capsys, target):
    scene_root, base_study = world
    base_metrics = store.read_csv(base_study / "runs" / "a" / "metrics.csv")
    expected = dict(
        zip(base_metrics["localizer"], base_metrics["median_translation_m"], strict=True)
    )
    scenes = snapshot(scene_root)

    @CLI_SETTINGS
    @given(folder_damage(target))
    def check(damage):
        target, edit, what = damage
        parent = Path(tempfile.mkdtemp(prefix="locbench-fuzz-run-"))
        try:
            study = parent / "study"
            shutil.copytree(base_study, study)
            (parent / "neighbour.txt").write_text("not the run's\n")
            path = _target_path(study, target)
            path.write_text(edit(path.read_text(encoding="utf-8")), encoding="utf-8")
            folder = study if target == "study.json" else study / "runs" / "a"
            before, beside = snapshot(folder), snapshot(parent)
            code, out, err = call(capsys, "report", folder)
            assert "Traceback" not in err, what
            inside = str(folder.relative_to(parent))

            def outside(entries):
                return {k: v for k, v in entries.items() if not k.startswith(inside)}

            assert outside(snapshot(parent)) == outside(beside), what
            errors = error_lines(err)
            if errors:
                assert code in (1, 2) and len(errors) == 1, (what, err)
                assert err.strip().splitlines()[-1] == errors[0], (what, err)
                assert snapshot(folder) == before, what
                return
            assert code in (0, 1), (what, code, err)
            if code == 1:
                assert "unusable and left out" in err.splitlines()[-1], (what, err)
            run_dir = study / "runs" / "a"
            metrics = store.read_csv(run_dir / "metrics.csv")
            for _, row in metrics.iterrows():
                if row["status"] == "done":
                    assert row["median_translation_m"] == expected[row["localizer"]], what
        finally:
            shutil.rmtree(parent, ignore_errors=True)

    check()
    assert snapshot(scene_root) == scenes


NAMES = st.text(st.characters(codec="ascii", categories=["L", "N"]), min_size=1, max_size=6)


@st.composite
def contradiction(draw, record: dict):
    """(field or "file", the value it gets): a job.json that stays a valid record of
    another job, or the job folder replaced by a plain file."""
    field = draw(st.sampled_from(["localizer", "scene", "dataset", "seed", "file"]))
    if field == "file":
        return field, draw(st.binary(max_size=16))
    if field == "seed":
        return field, draw(st.integers(0, 10**6).filter(lambda s: s != record["seed"]))
    choices = ["retrieval", "sevenscenes", "Other"] if field != "scene" else ["Other", "chess"]
    return field, draw((st.sampled_from(choices) | NAMES).filter(lambda v: v != record[field]))


def test_report_names_a_job_whose_record_contradicts_its_folder(world, capsys):
    _, base_study = world
    base = base_study / "runs" / "a"
    (base_job,) = (base / "jobs").iterdir()
    record = store.read_json(base_job / "job.json")

    @CONTRADICTION_SETTINGS
    @given(contradiction(record))
    def check(damage):
        field, value = damage
        parent = Path(tempfile.mkdtemp(prefix="locbench-fuzz-job-"))
        try:
            run_dir = parent / "run"
            shutil.copytree(base, run_dir)
            (parent / "neighbour.txt").write_text("not the run's\n")
            job = run_dir / "jobs" / base_job.name
            if field == "file":
                shutil.rmtree(job)
                job.write_bytes(value)
            else:
                (job / "job.json").write_text(json.dumps({**record, field: value}))
            code, out, err = call(capsys, "report", run_dir)
            assert "Traceback" not in err and code == 1, (damage, code, err)
            last = err.splitlines()[-1]
            assert "unusable and left out" in last and str(job) in last, (damage, last)
            assert len(store.read_csv(run_dir / "metrics.csv")) == 0, damage
            assert sorted(p.name for p in parent.iterdir()) == ["neighbour.txt", "run"]
            assert (parent / "neighbour.txt").read_text() == "not the run's\n"
        finally:
            shutil.rmtree(parent, ignore_errors=True)

    check()
