"""The kapture loader, results reader and job export, checked against the kapture package
and kapture-localization's own evaluation (both on the package index)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from kapturedata import write_kapture_scene
from runfolders import assert_one_error, call
from testdata import QUICK_RETRIEVAL

from locbench.datasets import get_dataset
from locbench.datasets.cambridge import CambridgeDataset
from locbench.datasets.kapture import (
    KaptureDataset,
    import_kapture,
    read_kapture_results,
    to_kapture_objects,
)
from locbench.errors import DatasetError, LocbenchError
from locbench.geometry import Pose
from locbench.runner import RunConfig, run
from locbench.testing import tiny_scene

pytest.importorskip("kapture", reason="the kapture extra: pip install 'locbench[kapture]'")


# --- a generated scene, round trip ----------------------------------------------------


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """A `locbench generate` scene (Cambridge layout), its kapture copy, and a mean-pose +
    retrieval run on each: {"cambridge"/"kapture": (root, scene, run folder)}."""
    from locbench.datasets.synthetic import SyntheticConfig, generate_scene

    base = tmp_path_factory.mktemp("kapture-roundtrip")
    tiny = SyntheticConfig(
        width=64, height=48, supersample=1, train_sequences=2, train_frames=4,
        test_sequences=1, test_frames=3, frame_spacing_m=1.5,
    )  # fmt: skip
    folder = generate_scene(base / "gen" / "indoor-250", "indoor", "perspective-90", tiny)
    cambridge = CambridgeDataset().load_scene(folder.parent, folder.name)
    write_kapture_scene(cambridge, base / "kap" / "indoor-250")
    out = {}
    for dataset, root in (("cambridge", folder.parent), ("kapture", base / "kap")):
        config = RunConfig(
            dataset=dataset,
            root=root,
            scenes=("indoor-250",),
            localizers=("mean-pose", "retrieval"),
            overrides={"retrieval": QUICK_RETRIEVAL},
            out=base / f"run-{dataset}",
            workdir=base / f"cache-{dataset}",
            device="cpu",
        )
        run(config)
        out[dataset] = (root, get_dataset(dataset).load_scene(root, "indoor-250"), config.out)
    return out


def test_a_generated_scene_round_trips_through_kapture(generated):
    _, cambridge, _ = generated["cambridge"]
    _, kapture, _ = generated["kapture"]
    assert kapture.environment == cambridge.environment == "indoor"
    for split in ("train", "test"):
        ours, theirs = getattr(kapture, split), getattr(cambridge, split)
        assert [s.name for s in ours] == [s.name for s in theirs]
        assert [len(s) for s in ours] == [len(s) for s in theirs]
        for a, b in zip(
            getattr(kapture, f"{split}_frames"), getattr(cambridge, f"{split}_frames"), strict=True
        ):
            assert a.name == b.name
            assert a.image_path.read_bytes() == b.image_path.read_bytes()
            np.testing.assert_allclose(
                a.cam_from_world.matrix(), b.cam_from_world.matrix(), atol=1e-12
            )
            assert (a.camera.model, a.camera.width, a.camera.height) == (
                b.camera.model, b.camera.width, b.camera.height,
            )  # fmt: skip
            np.testing.assert_array_equal(a.camera.params, b.camera.params)
            assert (a.mask_path is None) == (b.mask_path is None)


def test_mean_pose_and_retrieval_give_identical_medians_on_both_copies(generated):
    tables = {
        name: pd.read_csv(run_dir / "metrics.csv") for name, (*_, run_dir) in generated.items()
    }
    columns = ["localizer", "queries", "median_translation_m", "median_rotation_deg"]
    a = tables["cambridge"][columns].sort_values("localizer").reset_index(drop=True)
    b = tables["kapture"][columns].sort_values("localizer").reset_index(drop=True)
    assert list(a["localizer"]) == ["mean-pose", "retrieval"]
    pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_kapture_reads_back_what_the_loader_read(generated):
    """kapture's own reader (kapture_from_dir) and the loader agree on the query kapture."""
    from kapture.io.csv import kapture_from_dir

    from locbench.datasets.kapture import read_kapture

    root, _, _ = generated["kapture"]
    folder = root / "indoor-250" / "query"
    theirs = kapture_from_dir(str(folder))
    ours = to_kapture_objects(read_kapture(folder))
    assert dict(theirs.records_camera.items()) == dict(ours.records_camera.items())
    assert sorted(theirs.trajectories.key_pairs()) == sorted(ours.trajectories.key_pairs())
    for key in theirs.trajectories.key_pairs():
        assert theirs.trajectories[key] == ours.trajectories[key]  # kapture's own tolerance
    assert {k: s.sensor_params for k, s in theirs.sensors.items()} == {
        k: s.sensor_params for k, s in ours.sensors.items()
    }


@pytest.mark.parametrize("dataset", ["cambridge", "kapture"])
def test_kapture_localization_scores_the_job_export_as_metrics_csv(generated, dataset):
    """Each job's kapture/ export, scored by kapture-localization's own evaluation against
    the query kapture as ground truth, has the medians of metrics.csv (to 1e-9)."""
    evaluation = pytest.importorskip(
        "kapture_localization.evaluation",
        reason="kapture-localization (pip install --no-deps kapture-localization)",
    )
    from kapture.io.csv import kapture_from_dir

    kapture_root, _, _ = generated["kapture"]
    truth = kapture_from_dir(str(kapture_root / "indoor-250" / "query"))
    _, scene, run_dir = generated[dataset]
    names = [frame.name for frame in scene.test_frames]
    metrics = pd.read_csv(run_dir / "metrics.csv").set_index("localizer")
    for localizer in ("mean-pose", "retrieval"):
        job = run_dir / "jobs" / f"{dataset}__indoor-250__{localizer}__seed0"
        exported = kapture_from_dir(str(job / "kapture"))
        assert sorted(exported.records_camera.data_list()) == sorted(names)
        errors = evaluation.evaluate(exported, truth, names)
        stats = evaluation.EvaluationStatistics(errors, [(0.25, 2.0)])
        row = metrics.loc[localizer]
        assert stats.median_all_positions == pytest.approx(row["median_translation_m"], abs=1e-9)
        assert stats.median_all_rotations == pytest.approx(row["median_rotation_deg"], abs=1e-9)
        # and the export read back as a results file is poses.txt
        poses = {p.name: p for p in read_kapture_results(job / "kapture")}
        for line in (job / "poses.txt").read_text().splitlines():
            name, *values = line.split()
            np.testing.assert_array_equal(
                np.r_[poses[name].quat, poses[name].t], np.array(values, dtype=np.float64)
            )


# --- the loader's contract, on a small scene ---------------------------------------------


@pytest.fixture
def kapture_root(tmp_path) -> Path:
    """A Toy scene (2 training sequences, 1 test, pinhole camera) as kapture under
    tmp_path/kapture/Toy."""
    scene = tiny_scene(tmp_path / "cambridge")
    write_kapture_scene(scene, tmp_path / "kapture" / "Toy")
    return tmp_path / "kapture"


def sensors_file(root: Path, kapture: str = "query", name: str = "trajectories.txt") -> Path:
    return root / "Toy" / kapture / "sensors" / name


def data_lines(path: Path) -> list[tuple[int, str]]:
    """(1-based line number, text) of the lines that are not comments."""
    lines = path.read_text().splitlines()
    return [(i + 1, line) for i, line in enumerate(lines) if line.strip() and line[0] != "#"]


def replace_line(path: Path, number: int, text: str) -> None:
    lines = path.read_text().splitlines()
    lines[number - 1] = text
    path.write_text("\n".join(lines) + "\n")


def load(root: Path, scene: str = "Toy"):
    return KaptureDataset().load_scene(root, scene)


def test_poses_are_device_from_world_and_sequences_are_cameras_in_timestamp_order(
    kapture_root,
):
    path = sensors_file(kapture_root)
    number, line = data_lines(path)[0]
    fields = [f.strip() for f in line.split(",")]
    # a known pose: world point (1, 2, 3) lands at R p + t in the camera
    q = np.array([np.cos(0.3), 0.0, np.sin(0.3), 0.0])
    replace_line(
        path, number, ", ".join([*fields[:2], *(repr(float(v)) for v in q), "0.5", "-1", "2"])
    )
    records = sensors_file(kapture_root, name="records_camera.txt")
    # records listed out of order: the sequence is still in timestamp order
    lines = records.read_text().splitlines()
    records.write_text("\n".join([*lines[:2], *reversed(lines[2:])]) + "\n")
    scene = load(kapture_root)
    frame = scene.test[0].frames[0]
    assert frame.name == fields_name(records, fields[0])
    expected = Pose.from_quat_t(q, np.array([0.5, -1.0, 2.0]))
    np.testing.assert_allclose(frame.cam_from_world.matrix(), expected.matrix(), atol=1e-15)
    assert [f.name for f in scene.test[0]] == sorted(f.name for f in scene.test[0])
    assert [s.name for s in scene.train] == ["seq1", "seq2"]


def fields_name(records: Path, timestamp: str) -> str:
    for _, line in data_lines(records):
        fields = [f.strip() for f in line.split(",")]
        if fields[0] == timestamp:
            return fields[2]
    raise AssertionError(timestamp)


def test_scene_listing_other_query_kaptures_and_unknown_scenes(kapture_root):
    toy = kapture_root / "Toy"
    shutil.copytree(toy / "query", toy / "query_night")
    dataset = KaptureDataset()
    assert dataset.scene_names(kapture_root) == ["Toy", "Toy@query_night"]
    assert dataset.default_scenes(dataset.scene_names(kapture_root)) == ["Toy"]
    night = load(kapture_root, "Toy@query_night")
    assert night.name == "Toy@query_night" and len(night.test_frames) == 4
    with pytest.raises(DatasetError, match=r"unknown scene 'Toy@day'.*found: Toy, Toy@query_night"):
        load(kapture_root, "Toy@day")
    with pytest.raises(DatasetError, match="this is a scene folder; pass its parent"):
        dataset.scene_names(toy)


def test_a_query_without_a_pose_is_an_error_naming_it(kapture_root):
    path = sensors_file(kapture_root)
    number, line = data_lines(path)[1]
    replace_line(path, number, "# " + line)
    records = sensors_file(kapture_root, name="records_camera.txt")
    record_line, record = data_lines(records)[1]
    name = record.split(",")[2].strip()
    with pytest.raises(DatasetError) as info:
        load(kapture_root)
    message = str(info.value)
    assert message.startswith(f"{records}:{record_line}: image {name} ")
    assert f"has no pose in {path}" in message and "\n" not in message


@pytest.mark.parametrize(
    ("file", "edit", "message"),
    [
        ("trajectories.txt", lambda f: [*f[:2], "nan", *f[3:]], "pose value 'nan' is not a finite"),
        ("trajectories.txt", lambda f: [*f[:2], "1_0", *f[3:]], "pose value '1_0' is not a number"),
        ("trajectories.txt", lambda f: f[:8], "expected 9 comma-separated fields"),
        ("trajectories.txt", lambda f: [f[0], f[1], "", *f[3:]], "lacks its rotation"),
        ("trajectories.txt", lambda f: [f[0], f[1], "0", "0", "0", "0", *f[6:]], "zero quaternion"),
        ("trajectories.txt", lambda f: ["1.5", *f[1:]], "timestamp '1.5' is not an integer"),
        ("records_camera.txt", lambda f: [f[0], "cam9", f[2]], "camera 'cam9' is not a camera of"),
        ("records_camera.txt", lambda f: [f[0], f[1], ""], "empty image path"),
        ("records_camera.txt", lambda f: [f[0], f[1], "../../x.png"],
         "image name '../../x.png' leaves records_data/ "),
        ("sensors.txt", lambda f: [*f[:6], "x", *f[7:]], "camera parameter 'x' is not a number"),
        ("sensors.txt", lambda f: [*f[:4], "640", *f[5:]], "is 64x48 but its camera seq3"),
        ("sensors.txt", lambda f: [*f[:3], "UNKNOWN_CAMERA", f[4], f[5]],
         "camera seq3 of model UNKNOWN_CAMERA"),
        ("sensors.txt", lambda f: [*f[:3], "PINHOLE", *f[4:9]], "no camera model PINHOLE with 3"),
        ("sensors.txt", lambda f: [*f[:3], "FISH", *f[4:]], "kapture has no camera model FISH"),
    ],
)  # fmt: skip
def test_bad_lines_are_one_error_naming_file_and_line(kapture_root, file, edit, message):
    path = sensors_file(kapture_root, name=file)
    number, line = data_lines(path)[0]
    replace_line(path, number, ", ".join(edit([f.strip() for f in line.split(",")])))
    with pytest.raises(DatasetError) as info:
        load(kapture_root)
    text = str(info.value)
    assert message in text and "\n" not in text
    if "is 64x48" not in message:  # the image size names the image and the sensor's line
        assert text.startswith(f"{path}:{number}: "), text
    else:
        assert f"{path}:{number})" in text


@pytest.mark.parametrize("file", ["trajectories.txt", "records_camera.txt", "sensors.txt"])
def test_a_repeated_line_names_both_lines(kapture_root, file):
    path = sensors_file(kapture_root, name=file)
    lines = path.read_text().splitlines()
    number, line = data_lines(path)[0]
    path.write_text("\n".join([*lines, line]) + "\n")
    with pytest.raises(DatasetError, match=rf"{path}:{len(lines) + 1}: .* at line {number}"):
        load(kapture_root)


def test_an_image_in_both_kaptures_is_an_error_naming_both_lines(kapture_root):
    train = sensors_file(kapture_root, "mapping", "records_camera.txt")
    test = sensors_file(kapture_root, "query", "records_camera.txt")
    number, line = data_lines(train)[0]
    name = line.split(",")[2].strip()
    test_number, test_line = data_lines(test)[0]
    fields = [f.strip() for f in test_line.split(",")]
    replace_line(test, test_number, ", ".join([*fields[:2], name]))
    expected = rf"{test}:{test_number}: image {name} is also recorded in {train}:{number} "
    with pytest.raises(DatasetError, match=expected):
        load(kapture_root)


def test_missing_files_and_images_are_named(kapture_root):
    image = next((kapture_root / "Toy" / "query" / "sensors" / "records_data").rglob("*.png"))
    image.unlink()
    expected = rf"{image}: image recorded at .*records_camera.txt:\d+ does not exist"
    with pytest.raises(DatasetError, match=expected):
        load(kapture_root)
    sensors_file(kapture_root, "mapping").unlink()
    expected = r"mapping/sensors/trajectories.txt: trajectories file is missing"
    with pytest.raises(DatasetError, match=expected):
        load(kapture_root)


def test_crlf_and_a_byte_order_mark_load_identically(kapture_root):
    before = load(kapture_root)
    for path in (kapture_root / "Toy").rglob("*.txt"):
        path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))
    after = load(kapture_root)
    assert after.fingerprint() == before.fingerprint()


def test_a_newer_kapture_format_is_refused_naming_the_line(kapture_root):
    path = sensors_file(kapture_root, name="sensors.txt")
    replace_line(path, 1, "# kapture format: 2.0")
    with pytest.raises(DatasetError, match=rf"{path}:1: kapture format 2.0 is newer than 1.1"):
        load(kapture_root)


def test_a_rig_places_its_cameras_as_kaptures_rigs_remove_does(kapture_root, capsys):
    """Trajectories of a rig: each camera's pose is sensor_from_rig @ rig_from_world, the
    same as kapture.rigs_remove gives; `locbench datasets` says the rig offsets apply."""
    import kapture
    from kapture.io.csv import kapture_from_dir

    before = load(kapture_root)
    code, listing, _ = call(capsys, "datasets", "--dataset", "kapture", "--root", kapture_root)
    assert code == 0 and "scenes: Toy" in listing and "rig offsets" not in listing
    sensors = kapture_root / "Toy" / "query" / "sensors"
    cam_from_rig = Pose.from_quat_t(np.array([np.cos(0.2), np.sin(0.2), 0, 0]), [0.1, 0.0, -0.3])
    placement = ", ".join(repr(float(v)) for v in np.r_[cam_from_rig.quat, cam_from_rig.t])
    (sensors / "rigs.txt").write_text(
        "# kapture format: 1.1\n# rig_id, sensor_id, qw, qx, qy, qz, tx, ty, tz\n"
        f"rig, seq3, {placement}\n"
    )
    trajectories = sensors / "trajectories.txt"
    lines = trajectories.read_text().splitlines()
    out = lines[:2]
    for line in lines[2:]:  # the rig's pose: rig_from_world = rig_from_cam @ cam_from_world
        stamp, _, *values = [f.strip() for f in line.split(",")]
        cam = Pose.from_quat_t(np.array(values[:4], float), np.array(values[4:], float))
        rig = cam_from_rig.inverse() @ cam
        out.append(", ".join([stamp, "rig", *(repr(float(v)) for v in np.r_[rig.quat, rig.t])]))
    trajectories.write_text("\n".join(out) + "\n")
    after = load(kapture_root)
    theirs = kapture_from_dir(str(sensors.parent))
    reference = kapture.rigs_remove(theirs.trajectories, theirs.rigs)
    keys = {theirs.records_camera[key]: key for key in theirs.records_camera.key_pairs()}
    for a, b in zip(after.test_frames, before.test_frames, strict=True):
        np.testing.assert_allclose(a.cam_from_world.matrix(), b.cam_from_world.matrix(), atol=1e-12)
        placed = reference[keys[a.name]]
        np.testing.assert_allclose(a.cam_from_world.t, placed.t.ravel(), atol=1e-12)
        np.testing.assert_allclose(a.cam_from_world.R, _rotmat(placed), atol=1e-12)
    # the results reader places the rig's cameras the same way
    poses = {p.name: p for p in read_kapture_results(trajectories)}
    for frame in after.test_frames:
        np.testing.assert_allclose(
            poses[frame.name].cam_from_world.matrix(), frame.cam_from_world.matrix(), atol=1e-12
        )
    code, listing, _ = call(capsys, "datasets", "--dataset", "kapture", "--root", kapture_root)
    rig_lines = [line for line in listing.splitlines() if "rig offsets apply" in line]
    assert code == 0 and len(rig_lines) == 1, listing  # one line per scene with a rig
    assert rig_lines[0].strip().startswith("Toy: rig offsets apply")
    assert str(sensors / "rigs.txt") in rig_lines[0]


@pytest.mark.parametrize("rig_first", [False, True])
def test_a_camera_posed_itself_and_through_its_rig_at_one_timestamp_is_refused(
    kapture_root, rig_first
):
    sensors = kapture_root / "Toy" / "query" / "sensors"
    (sensors / "rigs.txt").write_text("rig, seq3, 1, 0, 0, 0, 0, 0, 0\n")
    trajectories = sensors / "trajectories.txt"
    lines = trajectories.read_text().splitlines()
    (own, line), *_ = data_lines(trajectories)
    stamp, _, *values = [f.strip() for f in line.split(",")]
    rig_line = ", ".join([stamp, "rig", *values])
    if rig_first:  # the rig's line above the camera's own: refused the same way
        lines.insert(own - 1, rig_line)
        first, second, via_first, via_second = own, own + 1, " through rig rig", ""
    else:
        lines.append(rig_line)
        first, second, via_first, via_second = own, len(lines), "", " through rig rig"
    trajectories.write_text("\n".join(lines) + "\n")
    message = (
        f"{trajectories}:{second}: timestamp {stamp} gives camera seq3 a pose{via_second}, "
        f"and line {first} gives it one{via_first}: a pose given twice"
    )
    for read in (load, lambda root: read_kapture_results(trajectories)):
        with pytest.raises(DatasetError) as info:
            read(kapture_root)
        assert str(info.value) == message


def test_a_query_folder_without_its_sensors_file_is_named(kapture_root, capsys, tmp_path):
    sensors = sensors_file(kapture_root, name="sensors.txt")
    sensors.unlink()
    message = (
        f"{sensors}: does not exist (scene 'Toy' tests on {sensors.parent.parent}, "
        "a kapture that needs it)"
    )
    with pytest.raises(DatasetError) as info:
        load(kapture_root)
    assert str(info.value) == message
    code, _, err = call(
        capsys, "compare", "--dataset", "kapture", "--root", kapture_root, "--scenes", "Toy",
        "--localizers", "mean-pose", "--out", tmp_path / "run", "--workdir", tmp_path / "cache",
    )  # fmt: skip
    assert assert_one_error(code, err) == f"locbench: error: {message}"
    # the mapping kapture the same way; a query kapture that is not there is an unknown scene
    shutil.copy(sensors_file(kapture_root, "mapping", "sensors.txt"), sensors)
    mapping = sensors_file(kapture_root, "mapping", "sensors.txt")
    mapping.unlink()
    with pytest.raises(DatasetError, match=rf"^{mapping}: does not exist \(scene 'Toy' trains"):
        load(kapture_root)
    with pytest.raises(DatasetError, match=r"^unknown scene 'Toy@day'"):
        load(kapture_root, "Toy@day")


def _rotmat(pose) -> np.ndarray:
    import quaternion

    return quaternion.as_rotation_matrix(pose.r)


# --- results files ------------------------------------------------------------------------


def test_results_reader_names_images_by_their_record_and_lines_by_the_trajectory(kapture_root):
    path = sensors_file(kapture_root)
    poses = read_kapture_results(path)
    assert [p.line for p in poses] == [number for number, _ in data_lines(path)]
    scene = load(kapture_root)
    assert [p.name for p in poses] == [f.name for f in scene.test_frames]
    for pose, frame in zip(poses, scene.test_frames, strict=True):
        np.testing.assert_allclose(
            pose.cam_from_world.matrix(), frame.cam_from_world.matrix(), atol=1e-15
        )  # noqa: E501
    folder = [p.name for p in read_kapture_results(kapture_root / "Toy" / "query")]
    assert folder == [p.name for p in poses]


def test_a_result_pose_without_an_image_names_the_line(kapture_root):
    path = sensors_file(kapture_root)
    number, line = data_lines(path)[0]
    replace_line(path, number, ", ".join(["77", *[f.strip() for f in line.split(",")][1:]]))
    expected = rf"{path}:{number}: timestamp 77 of device seq3 has no image in"
    with pytest.raises(DatasetError, match=expected):
        read_kapture_results(path)


def test_the_results_reader_needs_no_kapture_package(kapture_root, monkeypatch):
    monkeypatch.setitem(sys.modules, "kapture", None)
    assert len(read_kapture_results(sensors_file(kapture_root))) == 4


# --- without the extra ---------------------------------------------------------------------


def test_without_kapture_the_loader_names_the_extra(kapture_root, monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "kapture", None)  # `import kapture` raises ImportError
    with pytest.raises(LocbenchError, match=r"pip install 'locbench\[kapture\]'"):
        import_kapture()
    code, _, err = call(
        capsys, "compare", "--dataset", "kapture", "--root", kapture_root,
        "--localizers", "mean-pose", "--out", tmp_path / "run", "--workdir", tmp_path / "cache",
    )  # fmt: skip
    assert_one_error(
        code, err, "the kapture dataset needs the kapture package", "locbench[kapture]"
    )


def test_a_scene_converted_by_kaptures_own_7scenes_importer_loads(tmp_path):
    """kapture's kapture_import_7scenes writes a rig (the Kinect) and its RGB camera on it;
    the loader's RGB poses are the rig's placement of the camera composed with the
    7-Scenes loader's poses (rig_from_world: the .pose.txt inverted)."""
    from testdata import write_seven_scenes

    try:  # kapture's converters are its top-level `tools` package (kapture_import_7scenes)
        from kapture.io.records import TransferAction
        from tools.kapture_import_7scenes import import_7scenes
    except ImportError as exc:
        pytest.skip(f"kapture's 7-Scenes importer is not importable ({exc})")
    write_seven_scenes(tmp_path / "7Scenes", "chess", (1,), (2,), frames=2, size=(640, 480))
    for partition in ("mapping", "query"):
        import_7scenes(
            str(tmp_path / "7Scenes" / "chess"),
            str(tmp_path / "kapture" / "chess" / partition),
            images_import_method=TransferAction.link_absolute,
            partition=partition,
        )
    seven = get_dataset("7scenes").load_scene(tmp_path / "7Scenes", "chess")
    scene = load(tmp_path / "kapture", "chess")
    rig = (tmp_path / "kapture" / "chess" / "query" / "sensors" / "rigs.txt").read_text()
    row = next(line for line in rig.splitlines() if line.startswith("kinect, kinect_rgb,"))
    values = np.array([f.strip() for f in row.split(",")[2:]], dtype=np.float64)
    rgb_from_rig = Pose.from_quat_t(values[:4] / np.linalg.norm(values[:4]), values[4:])
    for split in ("train_frames", "test_frames"):
        ours, theirs = getattr(scene, split), getattr(seven, split)
        assert [f.name for f in ours] == [f.name for f in theirs]
        for a, b in zip(ours, theirs, strict=True):
            expected = rgb_from_rig @ b.cam_from_world
            np.testing.assert_allclose(a.cam_from_world.matrix(), expected.matrix(), atol=1e-9)
            assert (a.camera.model, *a.camera.params) == ("PINHOLE", 525, 525, 320, 240)
    assert [s.name for s in scene.test] == ["kinect_rgb"]


def test_an_evaluated_results_file_exports_the_same_kapture(generated, tmp_path):
    """`locbench evaluate` of a job's poses.txt on the kapture scene writes, in its job
    folder, the kapture export the job itself wrote, byte for byte."""
    from locbench.evaluate import EvaluateConfig, evaluate

    root, _, run_dir = generated["kapture"]
    job = run_dir / "jobs" / "kapture__indoor-250__retrieval__seed0"
    config = EvaluateConfig(
        dataset="kapture",
        predictions=(job / "poses.txt",),
        names=("again",),
        out=tmp_path / "evaluated",
        root=root,
        scenes=("indoor-250",),
    )
    evaluate(config)
    again = tmp_path / "evaluated" / "jobs" / "kapture__indoor-250__again__seed0" / "kapture"
    for name in ("sensors.txt", "records_camera.txt", "trajectories.txt"):
        assert (again / "sensors" / name).read_bytes() == (
            job / "kapture" / "sensors" / name
        ).read_bytes()


def test_an_unlocalized_query_is_recorded_without_a_pose(tmp_path):
    """A query a localizer gave up on is recorded but has no trajectory: kapture-
    localization then counts it as not localized (nan), as locbench counts inf m."""
    evaluation = pytest.importorskip("kapture_localization.evaluation")
    from kapture.io.csv import kapture_from_dir

    from locbench.cameras import PinholeCamera
    from locbench.datasets.kapture import kapture_export

    camera = PinholeCamera(64, 48, 50.0, 50.0, 32.0, 24.0)
    pose = Pose.from_quat_t(np.array([np.cos(0.1), 0.0, np.sin(0.1), 0.0]), [1.0, 2.0, 3.0])
    rows = [
        ("a.png", True, pose.quat, pose.t),
        ("b.png", False, np.full(4, np.nan), np.full(3, np.nan)),
    ]
    for name, text in kapture_export(rows, {"a.png": camera, "b.png": camera}).items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    exported = kapture_from_dir(str(tmp_path))
    assert sorted(exported.records_camera.data_list()) == ["a.png", "b.png"]
    assert len(exported.trajectories.key_pairs()) == 1
    errors = dict(
        (name, (t, r)) for name, t, r in evaluation.evaluate(exported, exported, ["a.png", "b.png"])
    )
    assert errors["a.png"] == (0.0, 0.0) and np.isnan(errors["b.png"][0])
    assert exported.sensors["cam0"].sensor_params == ["PINHOLE", "64", "48", "50", "50", "32", "24"]
    assert [p.name for p in read_kapture_results(tmp_path)] == ["a.png"]


def test_sensors_other_than_cameras_are_ignored(kapture_root):
    path = sensors_file(kapture_root, name="sensors.txt")
    path.write_text(
        path.read_text() + "wifi0, , wifi\ndepth0, , depth, PINHOLE, 8, 6, 1, 1, 4, 3\n"
    )
    assert len(load(kapture_root).test_frames) == 4


def test_a_bad_kapture_scene_is_one_cli_error_naming_file_and_line(kapture_root, capsys, tmp_path):
    path = sensors_file(kapture_root)
    number, line = data_lines(path)[2]
    replace_line(path, number, line + ", 7")
    code, _, err = call(
        capsys, "compare", "--dataset", "kapture", "--root", kapture_root,
        "--localizers", "mean-pose", "--out", tmp_path / "run", "--workdir", tmp_path / "cache",
    )  # fmt: skip
    assert_one_error(code, err, f"{path}:{number}: expected 9 comma-separated fields")
    assert not (tmp_path / "run" / "metrics.csv").exists()


def test_a_name_kaptures_csv_cannot_hold_skips_the_export_not_the_job(caplog, tmp_path):
    from locbench.cameras import PinholeCamera
    from locbench.datasets.base import Frame, Scene, Sequence
    from locbench.datasets.kapture import job_export

    camera = PinholeCamera(64, 48, 50.0, 50.0, 32.0, 24.0)
    frame = Frame("a,b.png", tmp_path / "a,b.png", Pose.identity(), camera)
    scene = Scene("cambridge", "x", tmp_path, (), (Sequence("s", (frame,)),))
    table = pd.DataFrame(
        [{"frame": "a,b.png", "localized": True, "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0,
          "tx": 0.0, "ty": 0.0, "tz": 0.0}]
    )  # fmt: skip
    assert job_export(scene, table) == {}
    assert "no kapture export (image name 'a,b.png' cannot be written" in caplog.text
    frame = Frame("a.png", tmp_path / "a.png", Pose.identity(), camera)
    scene = Scene("cambridge", "x", tmp_path, (), (Sequence("s", (frame,)),))
    exported = job_export(scene, table.assign(frame="a.png"))
    assert sorted(exported) == [
        "kapture/sensors/records_camera.txt", "kapture/sensors/sensors.txt",
        "kapture/sensors/trajectories.txt",
    ]  # fmt: skip


def test_unreadable_folders_are_one_error(tmp_path):
    from testdata import readable_tmp_dir, unprivileged

    with readable_tmp_dir() as base:
        scene = tiny_scene(tmp_path / "cambridge", frames=2, size=(32, 24))
        write_kapture_scene(scene, base / "kapture" / "Toy")
        base.joinpath("kapture").chmod(0o755)
        for folder in (base / "kapture").rglob("*"):
            folder.chmod(0o755 if folder.is_dir() else 0o644)
        data = base / "kapture" / "Toy" / "query" / "sensors" / "records_data" / "seq3"
        data.chmod(0o000)
        try:
            with unprivileged(), pytest.raises(DatasetError) as image:
                load(base / "kapture")
            (base / "kapture" / "Toy").chmod(0o000)
            with unprivileged(), pytest.raises(DatasetError) as listing:
                KaptureDataset().scene_names(base / "kapture")
        finally:
            data.chmod(0o755)
            (base / "kapture" / "Toy").chmod(0o755)
    assert "seq3/frame00001.png: image recorded at" in str(image.value)
    assert "cannot be read (Permission denied)" in str(image.value)
    assert "Toy/mapping: cannot be read (Permission denied)" in str(listing.value)


def test_a_kapture_scene_is_metric_only_when_its_scene_file_says_so(kapture_root):
    scene = load(kapture_root)
    assert (scene.metric, scene.metres_per_unit, scene.units) == (False, 1.0, "u")
    info = kapture_root / "Toy" / "locbench_scene.json"
    info.write_text('{"environment": "indoor", "metres_per_unit": 2}')
    scaled = load(kapture_root)
    assert (scaled.metric, scaled.metres_per_unit, scaled.environment) == (True, 2.0, "indoor")
    info.write_text('{"metric": true}')
    assert load(kapture_root).units == "m"
    info.write_text('{"metres_per_unit": -3}')
    with pytest.raises(DatasetError, match=f"^{info}: metres_per_unit -3 is not a positive"):
        load(kapture_root)
