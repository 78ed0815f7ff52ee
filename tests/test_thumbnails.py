"""Thumbnails of the test frames: written when a job runs, once per scene, the same bytes
for the same image; the results page links them."""

import json
import re

import cv2
import numpy as np

from locbench import store
from locbench.report import render_report
from locbench.runner import RunConfig, run
from locbench.thumbnails import WIDTH, thumbnail_jpeg


def test_a_job_writes_its_scenes_thumbnails_and_the_page_links_them(cambridge_scene, tmp_path):
    config = RunConfig(
        dataset="cambridge",
        root=cambridge_scene.root,
        localizers=("mean-pose",),
        out=tmp_path / "run",
        workdir=tmp_path / "cache",
        device="cpu",
    )
    result = run(config)
    (record,) = result.records
    paths = [
        result.run_dir / store.thumbnail_path("cambridge", record["scene"], i)
        for i in range(record["queries"])
    ]
    assert all(path.is_file() for path in paths)
    image = cv2.imdecode(np.frombuffer(paths[0].read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert image.shape[1] == WIDTH
    render_report(result.run_dir)
    text = (result.run_dir / "index.html").read_text()
    data = json.loads(re.search(r'id="frames-data">(.*?)</script>', text).group(1))
    (job,) = data.values()
    shown = [frame[5] for frame in job["frames"]]
    assert [result.run_dir / path for path in shown] == paths  # relative, in test order


def test_a_thumbnail_is_small_and_the_same_bytes_each_time():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    data = thumbnail_jpeg(image)
    assert data == thumbnail_jpeg(image.copy()) and data[:2] == b"\xff\xd8"
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (90, WIDTH, 3)


def test_evaluate_writes_the_thumbnails_of_the_scenes_it_scores(cambridge_scene, tmp_path):
    """``locbench evaluate`` loads the scene to score a results file: its page gets
    thumbnails too, committed with its jobs."""
    from runfolders import write_results

    from locbench.evaluate import EvaluateConfig, evaluate

    results = write_results(tmp_path / "results.txt", dict(cambridge_scene.test))
    config = EvaluateConfig(
        dataset="cambridge",
        root=cambridge_scene.root,
        predictions=(results,),
        names=("oracle",),
        out=tmp_path / "run",
    )
    (record,) = evaluate(config).records
    paths = [
        tmp_path / "run" / store.thumbnail_path("cambridge", record["scene"], i)
        for i in range(record["queries"])
    ]
    assert paths and all(path.is_file() for path in paths)
