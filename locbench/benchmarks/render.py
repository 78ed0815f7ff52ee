"""``locbench bench render``: renderer throughput, scene generation time, SIFT counts.

Prints, for every world and camera: frames per second at 640x480 with 2x2
supersampling (wall clock, and frames per second of process CPU time summed
over the renderer's threads; on a shared machine the CPU figure is the steadier
one), and the median number of SIFT keypoints
(``cv2.SIFT_create()`` defaults) per frame; then the time to generate one
default scene end to end.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from locbench.datasets.synthetic.generator import (
    CAMERAS,
    SyntheticConfig,
    generate_scene,
    parse_camera,
    plan_scene,
    scene_renderer,
)
from locbench.datasets.synthetic.render import Renderer, image_circle_deg
from locbench.datasets.synthetic.world import WORLDS


def measure(world: str, camera: str, frames: int, config: SyntheticConfig) -> dict:
    """Render ``frames`` frames spread over the first training walk; time and count SIFT."""
    import cv2

    planned = plan_scene(world, config)
    lens = parse_camera(camera, config.width, config.height)
    circle = image_circle_deg(lens)
    renderer = Renderer(planned.world.geometry, lens, config.supersample, circle)
    walk = planned.train[0]
    picks = np.linspace(0, len(walk) - 1, frames).round().astype(int)
    sift = cv2.SIFT_create()
    mask = lens.angle_mask(circle).astype(np.uint8) * 255 if circle is not None else None
    renderer.render(walk[0], planned.world.lighting_train)  # warm-up
    wall = cpu = 0.0
    features = []
    for k in picks:
        t0, c0 = time.perf_counter(), time.process_time()
        result = renderer.render(walk[k], planned.world.lighting_train)
        wall += time.perf_counter() - t0
        cpu += time.process_time() - c0
        grey = cv2.cvtColor(result.finish((128, 128, 128)), cv2.COLOR_RGB2GRAY)
        features.append(len(sift.detect(grey, mask)))
    return {
        "world": world,
        "camera": camera,
        "fps_wall": frames / wall,
        "fps_cpu": frames / cpu,
        "sift_median": statistics.median(features),
        "sift_min": min(features),
    }


def save_frames(folder: Path, size: tuple[int, int] = (320, 240)) -> list[Path]:
    """One frame per world and camera, same pose for the three cameras (README figures).

    Rendered at 640x480 with the default options and reduced to ``size``.
    """
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    config = SyntheticConfig()
    written = []
    for world in WORLDS:
        planned = plan_scene(world, config)
        pose = planned.train[0][len(planned.train[0]) // 3]
        for camera in CAMERAS:
            lens = parse_camera(camera, config.width, config.height)
            renderer, fill = scene_renderer(planned, lens, config)
            image = renderer.render(pose, planned.world.lighting_train).finish(fill)
            small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
            path = folder / f"{world}-{camera}.png"
            cv2.imwrite(str(path), small[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])
            written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="locbench bench render", description=__doc__)
    parser.add_argument("--frames", type=int, default=10, help="frames per world and camera")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--supersample", type=int, default=2)
    parser.add_argument("--no-scene", action="store_true", help="skip the default-scene timing")
    parser.add_argument("--scene", default="urban-canyon-perspective-90",
                        help="scene to generate for the end-to-end timing")  # fmt: skip
    parser.add_argument(
        "--save-frames",
        type=Path,
        metavar="DIR",
        help="only write one 320x240 frame per world and camera into DIR",
    )
    args = parser.parse_args(argv)
    if args.save_frames:
        for path in save_frames(args.save_frames):
            print(path)
        return 0
    import numba

    config = SyntheticConfig(width=args.width, height=args.height, supersample=args.supersample)
    s = args.supersample
    threads = numba.get_num_threads()
    print(f"render {args.width}x{args.height}, {s}x{s} supersampling, {threads} threads")
    print(f"{'world':14s} {'camera':16s} {'fps wall':>9s} {'fps cpu':>8s} {'SIFT median':>12s}")
    for world in WORLDS:
        for camera in CAMERAS:
            r = measure(world, camera, args.frames, config)
            print(f"{world:14s} {camera:16s} {r['fps_wall']:9.2f} {r['fps_cpu']:8.2f} "
                  f"{r['sift_median']:12.0f}")  # fmt: skip
    if not args.no_scene:
        world = next(w for w in WORLDS if args.scene.startswith(w + "-"))
        camera = args.scene[len(world) + 1 :]
        with tempfile.TemporaryDirectory() as tmp:
            t0, c0 = time.perf_counter(), time.process_time()
            generate_scene(Path(tmp) / args.scene, world, camera, SyntheticConfig(), progress=True)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        frames = SyntheticConfig().train_sequences * SyntheticConfig().train_frames
        frames += SyntheticConfig().test_sequences * SyntheticConfig().test_frames
        print(f"default scene {args.scene} ({frames} frames): {wall:.1f} s wall, {cpu:.1f} s CPU")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
