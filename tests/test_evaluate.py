"""`locbench evaluate`: results files from elsewhere scored beside the built-ins."""

import hashlib
import logging
import os

import numpy as np
import pytest
from runfolders import assert_one_error, call
from snapshots import snapshot
from test_cli import locbench
from testdata import QUICK_RETRIEVAL, write_cambridge_scene

from locbench import store
from locbench.errors import LocbenchError
from locbench.evaluate import EvaluateConfig, evaluate
from locbench.geometry import Pose
from locbench.results import format_pose_lines
from locbench.runner import RunConfig, run

ACCURACY = [
    "queries",
    "localized_fraction",
    "median_translation_m",
    "median_rotation_deg",
    "median_translation_localized_m",
    "mean_translation_localized_m",
    "recall_0.25m_2deg",
    "recall_0.5m_5deg",
    "recall_5m_10deg",
]


@pytest.fixture
def scene(tmp_path):
    return write_cambridge_scene(tmp_path / "Cambridge", frames=10, test_sequences=2)


def _write_results(path, entries):
    path.write_text(format_pose_lines((name, pose.quat, pose.t) for name, pose in entries))
    return path


def _config(scene, tmp_path, files, names, **kw):
    return EvaluateConfig(
        dataset="cambridge",
        root=scene.root,
        predictions=tuple(files),
        names=tuple(names),
        out=kw.pop("out", tmp_path / "run"),
        **kw,
    )


def test_known_perturbations_give_the_medians_computed_by_hand(scene, tmp_path):
    rng = np.random.default_rng(3)
    names = sorted(scene.test)
    omitted = set(names[::10])  # 10% of the queries
    shifts = {}
    entries = []
    for i, name in enumerate(names):
        if name in omitted:
            continue
        truth = scene.test[name]
        direction = rng.normal(size=3)
        shifts[name] = 0.30 + 0.01 * i  # metres, distinct per query
        centre = truth.centre + shifts[name] * direction / np.linalg.norm(direction)
        entries.append((name, Pose.from_centre_quat(centre, truth.quat)))
    results = _write_results(tmp_path / "mine.txt", entries)
    result = evaluate(_config(scene, tmp_path, [results], ["mine"]))
    (record,) = result.records
    expected = [shifts.get(n, np.inf) for n in names]
    metrics = record["metrics"]
    assert metrics["queries"] == len(names) == 20
    assert metrics["localized_fraction"] == 0.9
    assert metrics["median_translation_m"] == pytest.approx(np.median(expected), abs=1e-9)
    assert metrics["median_rotation_deg"] == pytest.approx(np.median([0.0] * 18 + [180.0] * 2))
    row = store.read_csv(result.run_dir / "metrics.csv").iloc[0]
    assert row["localizer"] == "mine" and row["localized_fraction"] == 0.9
    manifest = store.read_json(result.run_dir / "run.json")
    source = manifest["localizers"]["mine"]
    assert source["sha256"] == hashlib.sha256(results.read_bytes()).hexdigest()
    assert source["source"] == str(results.resolve())


def test_a_jobs_own_poses_reproduce_its_metrics_exactly(scene, tmp_path):
    run_dir = tmp_path / "run"
    compared = run(
        RunConfig(
            dataset="cambridge",
            root=scene.root,
            localizers=("mean-pose", "retrieval", "plugins:FirstPoseLocalizer"),
            overrides={"fail_every": 3, "retrieval": QUICK_RETRIEVAL},
            out=run_dir,
            workdir=tmp_path / "cache",
        )
    )
    files, names = [], []
    for record in compared.records:
        files.append(store.job_dir(run_dir, record["job_id"]) / store.POSES_FILE)
        names.append(f"{record['localizer']}-again")
    again = evaluate(_config(scene, tmp_path, files, names, out=run_dir))
    for original, copy in zip(compared.records, again.records, strict=True):
        for key in ACCURACY:
            assert copy["metrics"][key] == original["metrics"][key], (original["localizer"], key)
        ours = store.read_predictions(
            store.job_dir(run_dir, original["job_id"]) / "predictions.csv"
        )
        theirs = store.read_predictions(store.job_dir(run_dir, copy["job_id"]) / "predictions.csv")
        errors = ["translation_error_m", "rotation_error_deg", "localized"]
        assert ours[errors].equals(theirs[errors])
    # the folder now has six columns, the built-ins' and the results files'
    metrics = store.read_csv(run_dir / "metrics.csv")
    assert set(metrics["localizer"]) == {r["localizer"] for r in compared.records} | set(names)


def test_several_files_and_one_file_spanning_scenes(tmp_path):
    root = tmp_path / "Cambridge"
    a = write_cambridge_scene(root, "A", seed=1)
    b = write_cambridge_scene(root, "B", seed=2)
    both = _write_results(
        tmp_path / "both.txt",
        [(f"A/{n}", p) for n, p in a.test.items()] + [(f"B/{n}", p) for n, p in b.test.items()],
    )
    unprefixed = _write_results(tmp_path / "a.txt", list(a.test.items()))
    with pytest.raises(LocbenchError, match="names a test image of several scenes"):
        evaluate(_config(a, tmp_path, [unprefixed], ["x"]))
    only_a = _write_results(tmp_path / "only-a.txt", [(f"A/{n}", p) for n, p in a.test.items()])
    result = evaluate(_config(a, tmp_path, [both, only_a], ["both", "only-a"], scenes=("A", "B")))
    by_job = {(r["scene"], r["localizer"]): r["metrics"] for r in result.records}
    assert by_job["A", "both"]["median_translation_m"] == pytest.approx(0, abs=1e-9)
    assert by_job["B", "both"]["localized_fraction"] == 1.0
    assert by_job["A", "only-a"]["localized_fraction"] == 1.0
    assert by_job["B", "only-a"]["localized_fraction"] == 0.0  # nothing for B: all failures


def test_bare_file_names_are_accepted_when_unique(tmp_path):
    fixture = write_cambridge_scene(tmp_path / "Cambridge", test_sequences=1)
    entries = [(name.split("/")[-1], pose) for name, pose in fixture.test.items()]
    results = _write_results(tmp_path / "bare.txt", entries)
    (record,) = evaluate(_config(fixture, tmp_path, [results], ["bare"])).records
    assert record["metrics"]["localized_fraction"] == 1.0


@pytest.mark.parametrize(
    "line, message",
    [
        (
            "seq9/frame00001.png 1 0 0 0 0 0 0",
            "is neither a test query nor a training image of Toy",
        ),
        ("{first} 1 0 0 0 0 0 0", "is already listed at line 1"),
        ("Toy/{first} 1 0 0 0 0 0 0", "Toy/{first} is already given at line 1"),
        ("{second} 1 0 0 0 0 0", "expected 'name qw qx qy qz tx ty tz', got 7 columns"),
        ("{second} 1 0 0 0 nan 0 0", "pose value 'nan' is not a finite number"),
        ("{second} 0 0 0 0 0 0 0", "zero quaternion"),
    ],
)
def test_a_bad_results_line_is_one_error_and_changes_nothing(
    scene, tmp_path, capsys, line, message
):
    run_dir = tmp_path / "run"
    common = ["--dataset", "cambridge", "--root", scene.root, "--out", run_dir]
    code, _, err = call(
        capsys, "compare", *common, "--localizers", "mean-pose", "--workdir", tmp_path / "c"
    )
    assert code == 0, err
    before = snapshot(run_dir)
    names = sorted(scene.test)
    first = scene.test[names[0]]
    path = tmp_path / "bad.txt"
    good = f"{names[0]} " + " ".join(f"{v:.17g}" for v in [*first.quat, *first.t])
    path.write_text(good + "\n" + line.format(first=names[0], second=names[1]) + "\n")
    # in this process (the CLI's subprocess path is test_cli's); the fixture's "no
    # reconstruction.nvm" warning may precede the one error line
    code, _, err = call(capsys, "evaluate", *common, "--predictions", path, "--name", "bad")
    error = assert_one_error(code, err, message.format(first=names[0]))
    assert error.startswith(f"locbench: error: {path}:2: ")
    assert snapshot(run_dir) == before


def test_cli_evaluate_adds_a_column_and_report_rescores_without_refitting(
    scene, tmp_path, capsys, monkeypatch
):
    run_dir = tmp_path / "run"
    calls = tmp_path / "calls.txt"
    common = ["--dataset", "cambridge", "--root", scene.root, "--out", run_dir]
    env = {"LOCBENCH_TEST_CALL_LOG": str(calls)}
    out = locbench(
        "compare", *common, "--localizers", "plugins:FirstPoseLocalizer,mean-pose",
        "--workdir", tmp_path / "c", env=env,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    results = _write_results(tmp_path / "truth.txt", list(scene.test.items()))
    # evaluate and report in this process (compare above starts the interpreter)
    code, out, err = call(capsys, "evaluate", *common, "--predictions", results, "--name", "oracle")
    assert code == 0, err
    assert "oracle" in out and "FirstPoseLocalizer" in out
    records = {p: p.read_bytes() for p in run_dir.glob("jobs/*/job.json")}
    assert len(records) == 3
    fits = calls.read_text()
    monkeypatch.setenv("LOCBENCH_TEST_CALL_LOG", str(calls))  # a fit report made shows here
    code, _, err = call(capsys, "report", run_dir, "--threshold", "1,10")
    assert code == 0, err
    metrics = store.read_csv(run_dir / "metrics.csv")
    assert "recall_1m_10deg" in metrics.columns
    assert metrics.set_index("localizer").loc["oracle", "recall_1m_10deg"] == 1.0
    # re-scoring touched no job record and called no fit or localization
    assert {p: p.read_bytes() for p in run_dir.glob("jobs/*/job.json")} == records
    assert calls.read_text() == fits
    assert store.read_json(run_dir / "run.json")["thresholds"] == [[1.0, 10.0]]
    for job in run_dir.glob("jobs/*"):
        record = store.read_json(job / "job.json")
        frame = store.read_predictions(job / "predictions.csv")
        row = metrics[metrics["localizer"] == record["localizer"]].iloc[0]
        assert row["median_translation_m"] == np.median(frame["translation_error_m"])
        assert row["median_rotation_deg"] == np.median(frame["rotation_error_deg"])


def test_a_results_file_is_matched_as_it_is_read(scene, tmp_path):
    # line 2 names no test query: that is the error, though the bytes after it are not
    # even text (the whole file was decoded, then parsed, then matched)
    name, pose = sorted(scene.test.items())[0]
    path = tmp_path / "r.txt"
    path.write_bytes(
        format_pose_lines([(name, pose.quat, pose.t), ("nope.png", pose.quat, pose.t)]).encode()
        + b"\xff\xfe" * 1000
    )
    with pytest.raises(
        LocbenchError,
        match=r"r.txt:2: 'nope.png' is neither a test query nor a training image of Toy",
    ):
        evaluate(_config(scene, tmp_path, [path], ["m"]))
    assert not (tmp_path / "run").exists()


def test_published_estimates_with_a_bom_crlf_and_extra_columns_are_scored(
    scene, tmp_path, capsys, caplog
):
    # as Brachmann et al. publish DSAC* estimates: name, pose, two error columns; saved
    # by an editor that adds a byte-order mark and CRLF line ends
    names = sorted(scene.test)
    rows = [
        f"{name} "
        + " ".join(f"{v:.17g}" for v in [*scene.test[name].quat, *scene.test[name].t])
        + " 0.5 0.02"
        for name in names
    ]
    path = tmp_path / "chess_dsac_rgb.txt"
    path.write_bytes(b"\xef\xbb\xbf" + "".join(r + "\r\n" for r in rows).encode())
    run_dir = tmp_path / "run"
    code, _, err = call(
        capsys, "evaluate", "--dataset", "cambridge", "--root", scene.root, "--out", run_dir,
        "--predictions", path, "--name", "dsac",
    )  # fmt: skip
    assert code == 0, err
    warnings = [r.getMessage() for r in caplog.records if "column(s) after" in r.getMessage()]
    # one warning per file, not per line
    assert warnings == [
        f"{path}:1: 2 column(s) after 'name qw qx qy qz tx ty tz' ignored "
        "(only columns 1-8 are read)"
    ]
    metrics = store.read_csv(run_dir / "metrics.csv").set_index("localizer").loc["dsac"]
    assert metrics["localized_fraction"] == 1.0
    assert metrics["median_translation_m"] == pytest.approx(0, abs=1e-9)
    # the run folder says which format was read
    assert store.read_json(run_dir / "run.json")["localizers"]["dsac"]["format"] == "hloc"
    (job,) = run_dir.glob("jobs/*/job.json")
    assert store.read_json(job)["source"]["format"] == "hloc"


@pytest.mark.parametrize(
    "written, closest",
    [
        ("Toy/{name}\u200b", "Toy/{name}"),  # a zero-width space pasted after the name
        ("{stem}.jpg", "{name}"),  # another extension
        ("Tyo/{name}", "Toy/{name}"),  # the scene misspelt
    ],
)
def test_a_name_that_matches_no_query_shows_it_and_the_closest(
    scene, tmp_path, capsys, written, closest
):
    name = sorted(scene.test)[3]
    pose = scene.test[name]
    values = " ".join(f"{v:.17g}" for v in [*pose.quat, *pose.t])
    fields = {"name": name, "stem": name.rsplit(".", 1)[0]}
    path = tmp_path / "r.txt"
    path.write_text(f"# mine\n{written.format(**fields)} {values}\n", encoding="utf-8")
    code, _, err = call(
        capsys, "evaluate", "--dataset", "cambridge", "--root", scene.root,
        "--out", tmp_path / "run", "--predictions", path, "--name", "m", "--format", "hloc",
    )  # fmt: skip
    assert_one_error(
        code,
        err,
        f"{path}:2: {written.format(**fields)!r} is neither a test query nor a training "
        f"image of Toy; the closest is {closest.format(**fields)!r}",
    )
    assert not (tmp_path / "run").exists()


def test_a_folder_that_is_no_results_format_is_one_error(scene, tmp_path, capsys):
    (tmp_path / "out").mkdir()
    code, _, err = call(
        capsys, "evaluate", "--dataset", "cambridge", "--root", scene.root,
        "--out", tmp_path / "run", "--predictions", tmp_path / "out", "--name", "m",
    )  # fmt: skip
    assert_one_error(code, err, f"{tmp_path / 'out'}: a folder, but neither a COLMAP model")


def test_a_results_folders_digest_covers_its_model_files_not_its_images(tmp_path):
    from locbench.evaluate import source_sha256

    sensors = tmp_path / "query" / "sensors"
    (sensors / "records_data" / "seq1").mkdir(parents=True)
    (sensors / "trajectories.txt").write_text("0, cam, 1, 0, 0, 0, 0, 0, 0\n")
    (sensors / "records_camera.txt").write_text("0, cam, seq1/a.png\n")
    (sensors / "records_data" / "seq1" / "a.png").write_bytes(b"image")
    single = tmp_path / "r.txt"
    single.write_bytes(b"a.png 1 0 0 0 0 0 0\n")
    assert source_sha256(single) == hashlib.sha256(single.read_bytes()).hexdigest()
    before = source_sha256(tmp_path / "query")
    (sensors / "records_data" / "seq1" / "a.png").write_bytes(b"another image")
    assert source_sha256(tmp_path / "query") == before
    (sensors / "records_camera.txt").write_text("0, cam, seq1/b.png\n")
    assert source_sha256(tmp_path / "query") != before


def test_thresholds_that_round_alike_are_columns_of_their_own(scene, tmp_path, capsys):
    """Two thresholds that %g writes alike (2.0000001 and 2.0000002 m), or one that it
    writes as a default one (5.0000001 m, 10°), each keep a column of their own."""
    results = _write_results(tmp_path / "truth.txt", list(scene.test.items()))
    extra = ["--threshold", "2.0000001,10", "--threshold", "2.0000002,10"]
    code, _, err = call(
        capsys, "evaluate", "--dataset", "cambridge", "--root", scene.root, "--out",
        tmp_path / "run", "--predictions", results, "--name", "oracle", *extra,
        "--threshold", "5.0000001,10",
    )  # fmt: skip
    assert code == 0, err
    columns = [c for c in store.read_csv(tmp_path / "run" / "metrics.csv").columns if "recall" in c]
    assert sorted(columns) == [
        "recall_0.25m_2deg", "recall_0.5m_5deg", "recall_2.0000001m_10deg",
        "recall_2.0000002m_10deg", "recall_5.0000001m_10deg", "recall_5m_10deg",
    ]  # fmt: skip
    details = (tmp_path / "run" / "details.md").read_text()
    for header in ("<2.0000001m, 10°", "<2.0000002m, 10°", "<5.0000001m, 10°", "<5m, 10°"):
        assert header in details


def test_results_from_a_pipe_are_refused_not_read_twice_and_scored_empty(scene, tmp_path, capsys):
    """``--predictions /dev/stdin`` or ``<(cat poses.txt)``: the pipe's bytes come once,
    and a second reading would find it empty (every query a failure)."""
    text = format_pose_lines((name, pose.quat, pose.t) for name, pose in scene.test.items())
    read_end, write_end = os.pipe()
    os.write(write_end, text.encode())
    os.close(write_end)
    pipe = f"/dev/fd/{read_end}"
    try:
        code, _, err = call(
            capsys, "evaluate", "--dataset", "cambridge", "--root", scene.root, "--scenes",
            "Toy", "--out", tmp_path / "run", "--predictions", pipe, "--name", "piped",
        )  # fmt: skip
    finally:
        os.close(read_end)
    assert_one_error(code, err, f"{pipe}: results file is a pipe (FIFO), not a regular file")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("fmt", [None, "hloc", "kapture"])
def test_an_empty_results_file_is_an_error_not_a_column_of_failures(scene, tmp_path, capsys, fmt):
    empty = tmp_path / "empty.txt"
    empty.write_bytes(b"")
    chosen = [] if fmt is None else ["--format", fmt]
    code, _, err = call(
        capsys, "evaluate", "--dataset", "cambridge", "--root", scene.root, "--scenes", "Toy",
        "--out", tmp_path / "run", "--predictions", empty, "--name", "none", *chosen,
    )  # fmt: skip
    assert_one_error(code, err, f"{empty}: results file is empty")
    assert not (tmp_path / "run").exists()


def test_a_bare_name_of_two_sequences_of_one_scene_names_the_sequences(scene, tmp_path):
    name = sorted(scene.test)[0]  # seq3/frame00001.png; seq4/frame00001.png is a query too
    bare = name.split("/")[-1]
    results = _write_results(tmp_path / "bare.txt", [(bare, scene.test[name])])
    with pytest.raises(LocbenchError) as caught:
        evaluate(_config(scene, tmp_path, [results], ["bare"]))
    assert str(caught.value) == (
        f"{results}:1: {bare} names a test image of several sequences of Toy "
        f"(seq3/{bare}, seq4/{bare}); write it as one of those"
    )


def _model_of(frames, folder, fmt):
    from colmapdata import write_model

    write_model(folder, frames, fmt)
    return folder


@pytest.mark.parametrize("fmt", ["txt", "bin"])
def test_a_colmap_model_holding_the_mapping_images_scores_its_queries(scene, tmp_path, caplog, fmt):
    """What COLMAP's image_registrator or ``mapper --input_path`` writes: the training
    images beside the registered queries."""
    from locbench.datasets import get_dataset

    loaded = get_dataset("cambridge").load_scene(scene.root, "Toy")
    model = _model_of([*loaded.train_frames, *loaded.test_frames], tmp_path / "model", fmt)
    with caplog.at_level(logging.INFO, logger="locbench"):
        (record,) = evaluate(_config(scene, tmp_path, [model], ["registered"])).records
    assert record["metrics"]["localized_fraction"] == 1.0
    assert record["metrics"]["median_translation_m"] == pytest.approx(0, abs=1e-9)
    skipped = [r.getMessage() for r in caplog.records if "training image" in r.getMessage()]
    assert skipped == [
        f"{model}: {len(loaded.train_frames)} training image(s) of Toy skipped (not test queries)"
    ]


@pytest.mark.parametrize("fmt", ["txt", "bin"])
def test_an_error_inside_a_colmap_model_names_its_file_and_line(scene, tmp_path, fmt):
    import dataclasses

    from locbench.datasets import get_dataset

    loaded = get_dataset("cambridge").load_scene(scene.root, "Toy")
    stray = dataclasses.replace(loaded.test_frames[1], name="seq9/frame00001.png")
    model = _model_of([loaded.test_frames[0], stray], tmp_path / "model", fmt)
    with pytest.raises(LocbenchError) as caught:
        evaluate(_config(scene, tmp_path, [model], ["m"], format="colmap"))
    where = f"{model / 'images.txt'}:7" if fmt == "txt" else f"{model / 'images.bin'} (image id 2)"
    assert str(caught.value) == (
        f"{where}: 'seq9/frame00001.png' is neither a test query nor a training image of "
        "Toy; the closest is 'seq4/frame00001.png'"
    )


def test_a_kapture_with_mapping_records_is_scored_and_its_errors_name_the_file(
    scene, tmp_path, caplog
):
    sensors = tmp_path / "kfull" / "sensors"
    sensors.mkdir(parents=True)
    poses = [*scene.train.items(), *scene.test.items()]
    records = [f"{i}, cam, {name}" for i, (name, _) in enumerate(poses)]
    rows = [
        f"{i}, cam, " + ", ".join(f"{v:.17g}" for v in [*pose.quat, *pose.t])
        for i, (_, pose) in enumerate(poses)
    ]
    (sensors / "records_camera.txt").write_text("\n".join(records) + "\n")
    (sensors / "trajectories.txt").write_text("\n".join(rows) + "\n")
    with caplog.at_level(logging.INFO, logger="locbench"):
        (record,) = evaluate(_config(scene, tmp_path, [tmp_path / "kfull"], ["k"])).records
    assert record["metrics"]["localized_fraction"] == 1.0
    assert f"{len(scene.train)} training image(s) of Toy skipped" in caplog.text
    records[2] = "2, cam, seq9/frame00003.png"
    (sensors / "records_camera.txt").write_text("\n".join(records) + "\n")
    with pytest.raises(LocbenchError) as caught:
        evaluate(_config(scene, tmp_path, [tmp_path / "kfull"], ["k2"]))
    assert str(caught.value).startswith(
        f"{sensors / 'trajectories.txt'}:3: 'seq9/frame00003.png' is neither a test query nor "
        "a training image of Toy"
    )
