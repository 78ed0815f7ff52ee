"""locbench bench scale: a tiny run built from generated results files and reported."""

import json

import pandas as pd
import pytest

from locbench.benchmarks import scale
from locbench.datasets.cambridge import CambridgeDataset
from locbench.datasets.synthetic.generator import SyntheticConfig
from locbench.errors import LocbenchError
from locbench.localizer import RunContext, load_localizer_class


def test_the_report_part_builds_a_run_of_every_seed_and_measures_its_report(tmp_path, capsys):
    rows_file = tmp_path / "rows.json"
    argv = ["--parts", "report", "--scenes", "2", "--queries", "30", "--localizers", "2"]
    argv += ["--seeds", "2"]
    argv += ["--workdir", str(tmp_path / "work"), "--json", str(rows_file)]
    assert scale.main(argv) == 0
    out = capsys.readouterr().out
    assert "| report | 2 scenes x 30 queries x 2 localizers x 2 seeds |" in out
    assert "| – | – | – | – | – | – | tables, plots, bootstrap |" in out  # no fit
    [row] = json.loads(rows_file.read_text())
    assert row["part"] == "report" and row["wall_s"] > 0 and row["peak_mb"] > 0
    run_dir = tmp_path / "work" / "s2-q30-l2-r2" / "run"
    metrics = pd.read_csv(run_dir / "metrics.csv")
    assert len(metrics) == 2 * 2 * 2 and set(metrics["seed"]) == {0, 1}
    assert set(metrics["localizer"]) == {"replay-0", "replay-1"}
    assert (metrics["status"] == "done").all() and (metrics["queries"] == 30).all()
    table = pd.read_csv(run_dir / "table.csv")
    assert set(table["scene"]) == {"Scene00", "Scene01", "Average"}
    # the input is cached: built once
    before = (run_dir / "metrics.csv").stat().st_mtime_ns
    assert scale.build_run(tmp_path / "work", 2, 30, 2, 2) == run_dir
    assert (run_dir / "metrics.csv").stat().st_mtime_ns == before


def test_a_replayed_localizer_fails_the_queries_its_file_leaves_out(tmp_path):
    import numpy as np

    rng = np.random.default_rng(0)
    truth = scale.write_scene(tmp_path / "data" / "Toy", 12, rng)
    lines = list(scale.result_lines("Toy", truth, 0.1, 0.0, rng))
    (tmp_path / "replay-3__seed1.txt").write_text("".join(lines[:-2]))  # two queries left out
    scene = CambridgeDataset().load_scene(tmp_path / "data", "Toy")
    cls = load_localizer_class("locbench.benchmarks.scale:Replay3")
    assert cls.name == "replay-3"
    localizer = cls({"results": str(tmp_path)}, RunContext(seed=1, scene="cambridge/Toy"))
    localizer.fit(scene.train, tmp_path)
    predictions = [p for sequence in scene.test for p in localizer.localize(sequence)]
    assert [p.localized for p in predictions] == [True] * 10 + [False] * 2
    first = predictions[0].cam_from_world
    assert np.linalg.norm(first.centre - truth["centres"][0]) < 2.0  # near its truth


def test_an_unknown_part_is_a_one_line_error():
    with pytest.raises(LocbenchError, match="unknown part"):
        scale.main(["--parts", "report,nope"])


SMALL = scale.SceneSpec(
    "indoor",
    "perspective-90",
    SyntheticConfig(
        width=160, height=120, supersample=1, train_sequences=2, train_frames=8,
        test_sequences=1, test_frames=4, frame_spacing_m=0.3,
    ),
)  # fmt: skip


def test_a_localizer_row_is_a_fresh_compare_of_it_on_a_rendered_scene(tmp_path):
    folder = scale.render(tmp_path, SMALL)  # in a child process, cached
    assert folder.parent == tmp_path and (folder / "dataset_train.txt").is_file()
    assert scale.render(tmp_path, SMALL) == folder
    row = scale.localizer_row("sfm-sift", SMALL, folder, [])
    assert row.part == "sfm-sift" and row.train_images == 16 and row.notes == ""
    assert row.size == "indoor 160x120, 16 training / 4 test"
    assert row.fit_s > 0 and row.peak_mb > 0 and row.wall_s > row.fit_s
    assert set(row.fit_split_s) == {"features", "matching", "reconstruction", "vocabulary"}
    assert 0 < row.localized_fraction <= 1 and row.query_ms > 0
    assert row.median_translation_m >= 0 and row.median_rotation_deg >= 0
    line = scale.markdown([row], header=False)
    assert line.startswith("| sfm-sift | indoor 160x120, 16 training / 4 test |")
    assert "| features " in line


def test_a_failed_job_is_a_row_that_says_so(tmp_path):
    folder = scale.render(tmp_path, SMALL)
    row = scale.localizer_row("sfm-sift", SMALL, folder, ["min_points=1000000"])
    assert "failed: sfm-sift: only" in row.notes and "min_points=1000000" in row.notes
    assert row.median_translation_m is None and row.fit_s is None


def test_the_localizer_parts_run_every_size_and_the_full_scene_for_sfm_sift(monkeypatch, tmp_path):
    seen = []

    def localizer_row(localizer, scene, folder, sets):
        seen.append((localizer, scene.train_images, scene.config.width, folder, sets))
        return scale.Row(localizer, "s", 1.0, 2.0, train_images=scene.train_images)

    monkeypatch.setattr(scale, "localizer_row", localizer_row)
    monkeypatch.setattr(scale, "render", lambda data, scene: data / scene.world)
    argv = ["--parts", "sfm-sift,posenet", "--sizes", "12,40", "--full", "--data", str(tmp_path)]
    assert scale.main([*argv, "--learner-epochs", "2"]) == 0
    indoor, outdoor = tmp_path / "indoor", tmp_path / "urban-canyon"
    assert seen == [
        ("sfm-sift", 12, 640, indoor, []),
        ("sfm-sift", 40, 640, indoor, []),
        ("sfm-sift", 1500, 1920, outdoor, []),
        ("posenet", 12, 640, indoor, ["train.epochs=2"]),
        ("posenet", 40, 640, indoor, ["train.epochs=2"]),
    ]


def test_the_scenes_are_the_issues_walks():
    config = scale.indoor_scene(4000, 80).config
    assert (config.train_sequences, config.train_frames, config.test_frames) == (4, 1000, 80)
    assert config.frame_spacing_m == 50 / 4000 and config.supersample == 1
    full = scale.full_scene(80).config
    assert (full.width, full.height, full.train_sequences * full.train_frames) == (1920, 1080, 1500)
    assert full.frame_spacing_m * full.train_frames == 2.0 * 75  # the default walk's length
