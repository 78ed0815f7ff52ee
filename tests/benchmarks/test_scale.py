"""locbench bench scale: a tiny run built from generated results files and reported."""

import json

import pandas as pd
import pytest

from locbench.benchmarks import scale
from locbench.datasets.cambridge import CambridgeDataset
from locbench.errors import LocbenchError
from locbench.localizer import RunContext, load_localizer_class


def test_the_report_part_builds_a_run_of_every_seed_and_measures_its_report(tmp_path, capsys):
    rows_file = tmp_path / "rows.json"
    argv = ["--scenes", "2", "--queries", "30", "--localizers", "2", "--seeds", "2"]
    argv += ["--workdir", str(tmp_path / "work"), "--json", str(rows_file)]
    assert scale.main(argv) == 0
    out = capsys.readouterr().out
    assert "| report | 2 scenes x 30 queries x 2 localizers x 2 seeds |" in out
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
