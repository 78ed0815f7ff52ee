"""Thumbnails for a finished synthetic run folder whose jobs ran before jobs wrote them.

``python tools/synthetic_thumbnails.py reports/compare`` renders each synthetic scene's
test walks again from the world's seed (the generator's own code path, the training walks
skipped), checks every frame's name and ground-truth centre against the run's
``predictions.csv`` (a scene rendered with other options is refused), and writes the
thumbnails a job writes now (:mod:`locbench.thumbnails`), then ``locbench report`` links
them. Seconds per scene (100 test frames at 640x480: about 25 s on 2 cores); nothing is
fitted or scored. Repository tooling: it is not part of the installed package.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from locbench import store
from locbench.datasets.synthetic import generator
from locbench.errors import LocbenchError
from locbench.runfolder import Predictions, load_run
from locbench.thumbnails import thumbnail_jpeg


def scene_thumbnails(run_dir: Path, scene: str, truth) -> int:
    """Write the thumbnails of synthetic ``scene``'s test frames into ``run_dir``;
    ``truth``: a job's predictions table (its frame names and ground-truth centres, in
    test order). Returns how many were written.

    Raises:
        LocbenchError: the scene's test walks are not the run's (other options).
    """
    world, camera = generator.split_scene_name(scene)
    config = generator.SyntheticConfig()
    lens = generator.parse_camera(camera, config.width, config.height)
    planned = generator.plan_scene(world, config)
    renderer, fill = generator.scene_renderer(planned, lens, config)
    names = list(truth["frame"])
    centres = truth[["gt_cx", "gt_cy", "gt_cz"]].to_numpy(dtype=np.float64)
    poses = []
    for w, walk in enumerate(planned.test):  # test walks are numbered after training walks
        sequence = f"seq{len(planned.train) + w + 1}"
        poses += [(f"{sequence}/frame{k + 1:05d}.png", pose) for k, pose in enumerate(walk)]
    if [n for n, _ in poses] != names or not np.allclose(
        [p.centre for _, p in poses], centres, atol=1e-6
    ):
        raise LocbenchError(f"{run_dir}: {scene}: not the default scene's test walks")
    with store.Transaction(run_dir) as tx:
        for i, (_, pose) in enumerate(poses):
            image = renderer.render(pose, planned.world.lighting_train, None).finish(fill)
            tx.write_bytes(
                run_dir / store.thumbnail_path("synthetic", scene, i), thumbnail_jpeg(image)
            )
    return len(poses)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path)
    args = parser.parse_args(argv)
    try:
        run = load_run(args.run_dir)
        predictions = Predictions(run)
        done = {}
        for job_id, record in run.jobs:
            scene = str(record.get("scene"))
            if record.get("dataset") == "synthetic" and scene not in done:
                frame = predictions.get(job_id)
                if frame is not None:
                    done[scene] = scene_thumbnails(run.run_dir, scene, frame)
    except LocbenchError as exc:
        print(f"synthetic_thumbnails: error: {exc}", file=sys.stderr)
        return 2
    for scene, count in done.items():
        print(f"{scene}: {count} thumbnails")
    return 0


if __name__ == "__main__":
    sys.exit(main())
