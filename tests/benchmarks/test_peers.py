"""``locbench bench peers``: without hloc, its pure parts, and (hloc installed) one run of
hloc's pipeline on a tiny scene. CI has no hloc: the last test skips there."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from numpy import inf

from locbench.benchmarks import peers
from locbench.cameras import EquidistantFisheyeCamera, PinholeCamera
from locbench.datasets.base import Frame
from locbench.datasets.synthetic import SyntheticConfig
from locbench.geometry import Pose

ROOT = Path(__file__).resolve().parents[2]


def test_without_hloc_the_command_says_so_in_one_line_with_exit_code_2():
    # sys.modules[name] = None is Python's own "not importable" (find_spec returns None,
    # import raises ImportError), whether or not hloc is installed here.
    script = (
        "import sys; sys.modules['hloc'] = None; from locbench.cli import main; "
        "sys.exit(main(['bench', 'peers', '--data', 'nowhere']))"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, check=False
    )
    assert done.returncode == 2
    assert done.stdout == "== locbench bench peers ==\n"
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("locbench: error: hloc is not importable: install it with pip")
    assert "Hierarchical-Localization@c13273b" in lines[0] and "--no-deps" in lines[0]
    assert not Path("nowhere").exists()  # nothing rendered


def test_thumbnail_descriptors_are_zero_mean_unit_correlations():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    d = peers.thumbnail_descriptor(image, width=16)
    assert d.shape == (16 * 12,) and d.dtype == np.float32
    assert abs(d.mean()) < 1e-6 and np.linalg.norm(d) == pytest.approx(1.0, abs=1e-6)
    # brightness and contrast do not move it; another image does
    brighter = np.clip(image.astype(float) * 0.5 + 60, 0, 255).astype(np.uint8)
    assert peers.thumbnail_descriptor(brighter, width=16) @ d > 0.99
    other = rng.integers(0, 256, (48, 64), dtype=np.uint8)
    assert peers.thumbnail_descriptor(other, width=16) @ d < 0.5
    assert not np.isnan(peers.thumbnail_descriptor(np.full((48, 64), 7, np.uint8))).any()


def test_thumbnail_retrieval_pairs_in_hlocs_layout(tmp_path):
    pytest.importorskip("h5py")
    pairs_from_retrieval = pytest.importorskip("hloc.pairs_from_retrieval")
    rng = np.random.default_rng(1)
    db = {f"seq1/frame{i:05d}.png": rng.integers(0, 256, (24, 32), np.uint8) for i in range(5)}
    query = np.clip(db["seq1/frame00003.png"].astype(int) + rng.integers(-5, 6, (24, 32)), 0, 255)
    names = {**db, "seq9/frame00001.png": query.astype(np.uint8)}
    path = tmp_path / "thumbnails.h5"
    peers.write_global_descriptors(
        path, {n: peers.thumbnail_descriptor(g) for n, g in names.items()}
    )
    out = tmp_path / "pairs.txt"
    pairs_from_retrieval.main(path, out, 2, query_list=["seq9/frame00001.png"], db_list=list(db))
    first = out.read_text().splitlines()[0]
    assert first == "seq9/frame00001.png seq1/frame00003.png"


def _frames(camera) -> list[Frame]:
    rng = np.random.default_rng(2)
    frames = []
    for i in range(3):
        angle = rng.uniform(-0.5, 0.5, 3)
        pose = Pose.from_quat_t(np.r_[1.0, angle], rng.normal(size=3))
        frames.append(Frame(f"seq1/frame{i + 1:05d}.png", Path("x"), pose, camera))
    return frames


@pytest.mark.parametrize(
    "camera",
    [
        PinholeCamera(64, 48, 50.0, 52.0, 32.0, 24.0),
        EquidistantFisheyeCamera(64, 48, 20, 20, 32, 24),
    ],
)
def test_the_reference_model_holds_the_known_poses_and_one_camera(camera, tmp_path):
    frames = _frames(camera)
    model = peers.reference_model(frames)
    assert len(model.cameras) == 1 and model.num_points3D() == 0
    point = np.array([0.1, -0.2, 4.0])
    for image_id, frame in enumerate(frames, start=1):
        image = model.images[image_id]
        assert image.name == frame.name and image.has_pose
        matrix = image.cam_from_world().matrix()
        np.testing.assert_allclose(matrix[:, :3], frame.cam_from_world.R, atol=1e-12)
        np.testing.assert_allclose(matrix[:, 3], frame.cam_from_world.t, atol=1e-12)
        local = frame.cam_from_world.R @ point + frame.cam_from_world.t
        pixel = model.cameras[image.camera_id].img_from_cam(local[None])
        uv, valid = camera.project(local[None])
        assert valid[0]
        np.testing.assert_allclose(pixel[0], uv[0], atol=1e-9)
    model.write_binary(str(tmp_path))  # what pairs_from_poses and triangulation read
    assert (tmp_path / "images.bin").is_file()


def test_the_two_view_fix_makes_verified_matches_calibrated():
    import pycolmap

    matches = np.array([[0, 1], [2, 3]], dtype=np.uint32)
    plain = pycolmap.TwoViewGeometry(inlier_matches=matches)
    assert plain.config == pycolmap.TwoViewGeometryConfiguration.UNDEFINED  # hloc's, skipped
    fixed = peers.calibrated_two_view_geometry(pycolmap, inlier_matches=matches)
    assert fixed.config == pycolmap.TwoViewGeometryConfiguration.CALIBRATED
    np.testing.assert_array_equal(fixed.inlier_matches, matches)
    empty = peers.calibrated_two_view_geometry(pycolmap)
    assert empty.config == pycolmap.TwoViewGeometryConfiguration.UNDEFINED


HLOC_MESSAGE = textwrap.dedent("""\
    Results for file results.txt:
    Median errors: 0.009m, 0.032deg
    Percentage of test images localized within:
    \t1cm, 1deg : 58.00%
    \t2cm, 2deg : 96.00%
    \t3cm, 3deg : 98.00%
    \t5cm, 5deg : 99.00%
    \t25cm, 2deg : 100.00%
    \t50cm, 5deg : 100.00%
    \t500cm, 10deg : 100.00%""")


def test_hlocs_evaluation_message_is_parsed_and_compared_to_its_precision():
    hloc = peers.parse_hloc_evaluation(HLOC_MESSAGE)
    assert hloc["median_translation_m"] == 0.009 and hloc["median_rotation_deg"] == 0.032
    assert hloc["recall_1cm_1deg"] == 0.58 and hloc["recall_2cm_2deg"] == 0.96
    assert hloc["recall_500cm_10deg"] == 1.0
    ours = {"median_translation_m": 0.00912, "median_rotation_deg": 0.0322}
    ours |= {"recall_2cm_2deg": 0.96, "recall_1cm_1deg": 0.58}
    assert peers.disagreements(hloc, ours) == []
    worse = ours | {"median_translation_m": 0.0101, "recall_1cm_1deg": 0.57}
    assert [d.split(":")[0] for d in peers.disagreements(hloc, worse)] == [
        "median_translation_m",
        "recall_1cm_1deg",
    ]
    failed = peers.parse_hloc_evaluation("Median errors: infm, 180.000deg")
    assert np.isinf(failed["median_translation_m"])
    with pytest.raises(ValueError, match="no median errors"):
        peers.parse_hloc_evaluation("nothing")


def test_pnp_failures_are_the_queries_hloc_gave_a_fallback_pose():
    logs = {"loc": {"a": {"PnP_ret": {"num_inliers": 325}}, "b": {"PnP_ret": None}}}
    assert peers.pnp_outcomes(logs) == {"a": 325, "b": None}


def test_the_default_scenes_and_the_options():
    assert peers.scenes_from_args(None, None) == [
        ("urban-canyon", "perspective-90"),
        ("urban-canyon", "fisheye-130"),
        ("urban-canyon", "fisheye-180"),
        ("indoor", "perspective-90"),
    ]
    assert peers.scenes_from_args(["indoor"], None) == [("indoor", "perspective-90")]
    assert peers.scenes_from_args(None, ["fisheye-130", "fisheye-180"]) == [
        ("urban-canyon", "fisheye-130"),
        ("urban-canyon", "fisheye-180"),
    ]


def test_a_panel_runs_its_scenes_with_their_own_options(monkeypatch, tmp_path):
    from locbench.benchmarks.panels import panel

    seen = []

    def scene_dir(data, world, camera, config):
        seen.append((data, world, camera, config))
        return tmp_path / f"{world}-{camera}"

    def measure(pipeline, folder, conf, seed):
        return {"pipeline": pipeline, "scene": folder.name, "seed": seed, "failed": "x"}

    monkeypatch.setattr(peers, "scene_dir", scene_dir)
    monkeypatch.setattr(peers, "measure", measure)
    out = tmp_path / "rows.json"
    argv = ["--panel", "test", "--pipelines", "sfm-sift", "--data", str(tmp_path), "--json"]
    assert peers.main([*argv, str(out)]) == 1  # the recorded rows are failures
    assert seen == [(tmp_path, s.world, s.camera, s.config()) for s in panel("test")]
    rows = json.loads(out.read_text(encoding="utf-8"))
    assert [(r["panel"], r["seed"]) for r in rows] == [("test", 0)] * len(panel("test"))


def _row(pipeline: str, **extra) -> dict:
    row = {
        "pipeline": pipeline,
        "hloc_evaluate": {"median_translation_m": 0.009, "median_rotation_deg": 0.032}
        | {"recall_2cm_2deg": 0.96, "recall_1cm_1deg": 0.58},
        "locbench_evaluate": {"median_translation_m": 0.00884, "median_rotation_deg": 0.0321}
        | {"recall_2cm_2deg": 0.96, "recall_1cm_1deg": 0.58},
        "evaluations_disagree": [],
        "localized_fraction": 0.99,
        "points3D": 1234,
        "mapping_s": 158.2,
        "per_query_ms": 510.4,
        "peak_memory_mb": 970.2,
        "process_threads": 1.4,
    }
    return row | extra


def test_the_table_has_a_column_per_pipeline_and_says_what_localized_means():
    sfm = _row("sfm-sift", cpus=1, threads=1.0, median_total_ms=98.2)
    hloc = _row(
        "hloc", median_inliers=325, fallback_poses=1, retrieval_ms=2.5, mapping_threads=1.4,
        query_threads=1.1,
    )  # fmt: skip
    lines = peers.markdown("s", [sfm, hloc]).splitlines()
    assert lines[2] == "| | `sfm-sift` (default) | hloc, SIFT |"
    # locbench's unrounded figures (hloc's evaluate prints whole millimetres)
    assert lines[4] == "| median error | 0.88 cm, 0.032° | 0.88 cm, 0.032° |"
    assert lines[5] == "| recall (2 cm, 2°) / (1 cm, 1°) | 96 % / 58 % | 96 % / 58 % |"
    assert "99 % (12-inlier gate)" in lines[6]
    assert "99 % (median 325 inliers; 1 PnP failures given hloc's fallback pose" in lines[6]
    assert lines[8] == "| map building | 158 s | 158 s |"
    assert "| 510 ms (mean; median 98 ms) |" in lines[9]
    assert "510 ms (mean: the query phase's wall time; + 2.5 ms retrieval)" in lines[9]
    assert lines[11] == (
        "| threads (CPU time / wall) | 1.0 (1 declared CPU) | 1.4 mapping, 1.1 queries |"
    )
    assert lines[-1] == "| hloc's `evaluate` on the same results.txt | agrees | agrees |"
    assert "query by query" not in "\n".join(lines)  # without the per-query errors
    sfm["query_errors"] = {"a": [0.01, 0.1], "b": [0.02, 0.1], "c": [inf, inf], "d": [0.5, 1]}
    hloc["query_errors"] = {"a": [0.02, 0.1], "b": [0.01, 0.1], "c": [inf, inf], "d": [0.4, 1]}
    paired = peers.markdown("s", [sfm, hloc]).splitlines()[-1]
    assert (
        paired == "| lower translation error, query by query | 1 of 4 (1 ties) | 2 of 4 (1 ties) |"
    )
    failed = peers.markdown("s", [{"pipeline": "hloc", "failed": "exit status 1"}])
    assert "| median error | failed: exit status 1 |" in failed


def test_the_summary_sets_both_pipelines_side_by_side_with_the_time_ratios():
    sfm = _row("sfm-sift", width=960, height=540, per_query_ms=170.0, mapping_s=45.0)
    hloc = _row("hloc", retrieval_ms=30.0, per_query_ms=650.0, mapping_s=90.0)
    sfm["query_errors"] = {"a": [0.01, 0.1], "b": [0.01, 0.1]}
    hloc["query_errors"] = {"a": [0.02, 0.1], "b": [0.01, 0.1]}
    for row in (sfm, hloc):
        row["scene"] = "s"
    lines = peers.summary([sfm, hloc, {"scene": "t", "pipeline": "hloc"}]).splitlines()
    assert lines[0].startswith("| scene | size | median t (cm) |")
    assert lines[2] == (
        "| s | 960x540 | 0.88 / 0.88 | 0.032 / 0.032 | 96 % / 96 % | 1 / 0 of 2 "
        "| 170 / 680 (0.25) | 45 / 90 (0.50) |"
    )  # scene t has no sfm-sift row: not summarized
    assert len(lines) == 5 and lines[-1].startswith("Each cell: sfm-sift (defaults) / hloc")
    assert peers.summary([sfm]) == ""


def _peers(*argv: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "locbench.benchmarks.peers", *argv],
        capture_output=True, text=True, env=env, check=False,
    )  # fmt: skip


def test_tables_from_an_earlier_run_print_its_tables_and_nothing_runs(tmp_path):
    sfm = _row("sfm-sift", cpus=1, threads=1.0, median_total_ms=98.2, scene="s")
    rows = tmp_path / "rows.json"
    rows.write_text(json.dumps([sfm]), encoding="utf-8")
    done = _peers("--tables-from", str(rows))
    assert done.returncode == 0, done.stderr
    assert done.stdout == peers.tables_text([sfm]) + "\n"
    assert done.stdout.startswith("**s**\n")
    for bad, message in [("{", "cannot read the rows"), ('{"a": 1}', "not the rows")]:
        rows.write_text(bad, encoding="utf-8")
        done = _peers("--tables-from", str(rows))
        assert done.returncode == 2
        assert done.stderr == f"locbench: error: {rows}: {message}" + done.stderr.split(message)[1]
        assert len(done.stderr.strip().splitlines()) == 1
    # a query not localized (inf) goes through --json as standard JSON and comes back
    sfm["query_errors"] = {"c": [inf, inf]}
    peers.store.write_json(rows, [sfm])
    assert "Infinity" not in rows.read_text(encoding="utf-8")
    assert peers.read_rows(rows)[0]["query_errors"] == {"c": [inf, inf]}
    done = _peers("--tables-from", str(rows), "--panel", "test")
    assert done.returncode == 2
    assert done.stderr == (
        "locbench: error: option --tables-from: runs nothing, so --panel would be ignored\n"
    )


def test_the_committed_test_panel_tables_are_what_the_landed_code_prints_of_its_rows():
    rows = peers.read_rows(ROOT / "reports/peers/test-panel.json")
    text = (ROOT / "reports/peers/test-panel.md").read_text(encoding="utf-8")
    assert text == peers.tables_text(rows) + "\n"
    assert {r["panel"] for r in rows} == {"test"}


def test_per_query_errors_come_from_locbench_evaluate_and_count_a_missing_query(tmp_path):
    from locbench.datasets.cambridge import CambridgeDataset
    from locbench.results import format_pose_lines

    folder = peers.scene_dir(tmp_path / "data", "urban-canyon", "perspective-90", TINY)
    first, second = CambridgeDataset().load_scene(folder.parent, folder.name).test_frames
    shifted = first.cam_from_world.t + np.array([0.0, 0.0, 0.3])  # 30 cm along the axis
    results = tmp_path / "results.txt"
    results.write_text(format_pose_lines([(first.name, first.cam_from_world.quat, shifted)]))
    peers.locbench_evaluation(folder, results, tmp_path)
    errors = peers.read_query_errors(tmp_path / "locbench-run")
    assert errors.keys() == {first.name, second.name}
    assert errors[first.name] == pytest.approx([0.3, 0.0], abs=1e-9)
    assert errors[second.name] == [np.inf, np.inf]  # not in results.txt: not localized


TINY = SyntheticConfig(
    width=160, height=120, supersample=1, train_sequences=2, train_frames=6, test_sequences=1,
    test_frames=2,
)  # fmt: skip


@pytest.mark.slow  # about a minute on a quiet 2-core machine: hloc's worker processes
def test_hlocs_pipeline_maps_only_with_the_fix_and_both_evaluations_agree(tmp_path):
    pytest.importorskip("hloc.extractors.dog")  # hloc with its SIFT dependencies
    from hloc import triangulation

    folder = peers.scene_dir(tmp_path / "data", "urban-canyon", "perspective-90", TINY)
    work = tmp_path / "work"
    work.mkdir()
    row = peers.run_hloc(folder, work)
    assert row["points3D"] > 0 and row["two_view_fix"]
    assert 0 <= row["fallback_poses"] <= row["test"] == 2
    # the same inputs without the fix: COLMAP 4 skips the UNDEFINED geometries
    unfixed = triangulation.main(
        work / "unfixed", work / "sfm_reference", folder, work / "pairs-db-poses.txt",
        work / "feats-sift.h5", work / "m-db.h5",
    )  # fmt: skip
    assert unfixed.num_points3D() == 0
    from locbench.datasets.cambridge import CambridgeDataset

    test = CambridgeDataset().load_scene(folder.parent, folder.name).test_frames
    hloc = peers.hloc_evaluation(test, work / "results.txt", work)
    ours = peers.locbench_evaluation(folder, work / "results.txt", work)
    assert peers.disagreements(hloc, ours) == []
