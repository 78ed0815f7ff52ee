"""``locbench bench structure``: its options, scenes and tables (the figures are measured,
not tested)."""

import re
from pathlib import Path

import numpy as np
import pytest

from locbench import store
from locbench.benchmarks import structure
from locbench.benchmarks.structure import markdown
from locbench.datasets.synthetic import SyntheticConfig
from locbench.errors import LocbenchError


def test_markdown_prints_the_recalls_the_mapping_split_and_the_ratio_to_opencv_sift():
    row = {
        "scene": "s",
        "preset": None,
        "train": 300,
        "test": 100,
        "localized_fraction": 1.0,
        "median_translation_m": 0.0062,
        "median_rotation_deg": 0.024,
        "recall_2cm_2deg": 0.99,
        "recall_1cm_1deg": 0.874,
        "mapping_s": 71.8,
        "fit_features_s": 40.7,
        "fit_matching_s": 17.6,
        "fit_reconstruction_s": 8.8,
        "fit_vocabulary_s": 3.7,
        "points3D": 55242,
        "vocabulary_words": 4962,
        "median_features_ms": 90.0,
        "median_after_features_ms": 8.0,
        "median_matching_ms": 6.5,
        "median_ransac_ms": 1.5,
        "median_total_ms": 98.0,
        "median_opencv_sift_ms": 60.0,
        "median_ratio_to_opencv": 1.63,
    }
    failed = {"scene": "f", "preset": "paper", "train": 4, "test": 2, "failed": "no pairs"}
    accuracy, speed = markdown([row, failed]).split("\n\n")
    assert (
        "| s | default | 300/100 | 100.0% | 0.62 | 0.024 | 99% / 87% | 71.8 "
        "| 40.7 / 17.6 / 8.8 / 3.7 |"
    ) in accuracy
    assert "| f | paper | 4/2 | failed: no pairs |" in accuracy
    assert speed.splitlines()[-1] == "| s | default | 90.0 | 8.0 | 6.5 | 1.5 | 98.0 | 60.0 | 1.63 |"


TINY = SyntheticConfig(
    width=64, height=48, supersample=1, train_sequences=2, train_frames=4, test_sequences=1,
    test_frames=3, frame_spacing_m=1.5,
)  # fmt: skip


@pytest.fixture
def calls(monkeypatch, tmp_path):
    """main's scene folders and sfm-sift runs, recorded instead of rendered and fitted."""
    seen = {"scene": [], "run": []}

    def scene_dir(data, world, camera, config):
        seen["scene"].append((data, world, camera, config))
        return tmp_path / f"{world}-{camera}"

    def run_scene(folder, conf, seed, preset):
        seen["run"].append((folder.name, conf, seed, preset))
        return {"scene": folder.name, "preset": preset, "train": 8, "test": 3, "failed": "x"}

    monkeypatch.setattr(structure, "scene_dir", scene_dir)
    monkeypatch.setattr(structure, "run_scene", run_scene)
    return seen


def test_by_default_the_default_scene_with_sfm_sifts_defaults(calls, capsys):
    assert structure.main([]) == 1  # the recorded rows are failures
    assert calls["scene"] == [
        (Path("bench_data/structure"), "urban-canyon", "perspective-90", SyntheticConfig())
    ]
    assert calls["run"] == [("urban-canyon-perspective-90", {}, 0, None)]
    assert "| urban-canyon-perspective-90 | default | 8/3 | failed: x |" in capsys.readouterr().out


def test_the_options_reach_the_scene_and_sfm_sift(calls, tmp_path):
    structure.main([
        "--data", str(tmp_path), "--worlds", "indoor", "urban-canyon", "--cameras", "fisheye-130",
        "--width", "64", "--height", "48", "--train-sequences", "2", "--train-frames", "4",
        "--test-sequences", "1", "--test-frames", "3", "--seed", "7", "--preset", "paper",
        "--set", "ratio_test=0.8", "--set", "dlt_refine=false", "--set", "a.b=[1, 2]",
    ])  # fmt: skip
    config = SyntheticConfig(
        seed=7, width=64, height=48, train_sequences=2, train_frames=4, test_sequences=1,
        test_frames=3,
    )  # fmt: skip
    assert calls["scene"] == [
        (tmp_path, "indoor", "fisheye-130", config),
        (tmp_path, "urban-canyon", "fisheye-130", config),
    ]
    # --set as everywhere else (locbench.config.parse_assignments): dotted keys nest, and
    # the values stay text for sfm-sift's merge to type
    conf = {"ratio_test": "0.8", "dlt_refine": "false", "a": {"b": "[1, 2]"}}
    assert [run[1:] for run in calls["run"]] == [(conf, 7, "paper")] * 2


@pytest.mark.parametrize(
    "args, message",
    [
        (["--set", "ratio_test"], "option --set 'ratio_test': expected key=value"),
        (["--width", "4"], "option width: must be at least 8 pixels"),
    ],
)
def test_bad_options_are_errors_before_any_scene(calls, args, message):
    with pytest.raises(LocbenchError, match=re.escape(message)):
        structure.main(args)
    assert calls["scene"] == []


def test_scene_dir_renders_once_and_renders_a_damaged_scene_again(tmp_path):
    folder = structure.scene_dir(tmp_path, "indoor", "perspective-90", TINY)
    assert folder == tmp_path / "indoor-perspective-90-e252a4aad6"  # the tables' scene name
    frame = folder / "seq1" / "frame00001.png"
    stamp = frame.stat().st_mtime_ns
    assert structure.scene_dir(tmp_path, "indoor", "perspective-90", TINY) == folder
    assert frame.stat().st_mtime_ns == stamp  # reused
    frame.write_bytes(b"damaged")
    assert structure.scene_dir(tmp_path, "indoor", "perspective-90", TINY) == folder
    store.verify_entry(folder)  # rendered again: the files match the manifest
    assert frame.read_bytes() != b"damaged"


def test_a_panel_runs_its_scenes_with_their_own_options(calls, tmp_path):
    from locbench.benchmarks.panels import panel

    structure.main(["--panel", "tuning", "--data", str(tmp_path), "--preset", "paper"])
    expected = [(tmp_path, s.world, s.camera, s.config()) for s in panel("tuning")]
    assert calls["scene"] == expected
    assert {run[2:] for run in calls["run"]} == {(0, "paper")}  # the run seed: the default


def test_query_figures_give_the_recalls_failures_included():
    translation = np.array([0.005, 0.015, 0.015, np.inf])
    rotation = np.array([0.5, 0.5, 1.5, 180.0])
    figures = structure.query_figures(translation, rotation, np.full((4, 4), 0.01))
    assert figures["recall_2cm_2deg"] == 0.75
    assert figures["recall_1cm_1deg"] == 0.25
