"""``locbench bench executors``: one CPU-bound job matrix, serial against Ray.

Renders (once, into ``--root``) four synthetic scenes at the studies' size
(320x240, 4 training walks of 40 frames, 2 test walks of 25), then runs
mean-pose, retrieval and sfm-sift on all four with ``--executor serial`` and with
``--executor ray`` (a local instance of ``--workers`` CPUs), each from an empty
model cache, and prints both wall times, their ratio, and whether the two
``metrics.csv`` have the same medians.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from locbench.datasets.synthetic.generator import SyntheticConfig, ensure_scene
from locbench.executors import RayExecutor, SerialExecutor
from locbench.runner import RunConfig, run
from locbench.store import read_csv

SCENES = (
    ("urban-canyon", "perspective-90"),
    ("urban-canyon", "fisheye-180"),
    ("indoor", "perspective-90"),
    ("indoor", "fisheye-180"),
)
LOCALIZERS = ("mean-pose", "retrieval", "sfm-sift")
MEDIANS = ["median_translation_m", "median_rotation_deg", "localized_fraction"]


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="locbench bench executors", description=__doc__)
    parser.add_argument("--root", type=Path, help="scene folder (default: a temporary one)")
    parser.add_argument("--workers", type=int, default=2, help="CPUs of the Ray instance")
    parser.add_argument(
        "--only",
        choices=("serial", "ray"),
        help="run one executor (to time the two as separate processes)",
    )
    args = parser.parse_args(argv)
    config = SyntheticConfig(width=320, height=240, train_frames=40, test_frames=25)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.root or Path(tmp) / "scenes"
        t0 = time.perf_counter()
        for world, camera in SCENES:
            ensure_scene(root / f"{world}-{camera}", world, camera, config, required=config)
        print(f"scenes ready in {time.perf_counter() - t0:.1f} s under {root}", flush=True)
        walls = {}
        executors = {"serial": SerialExecutor(), "ray": RayExecutor(workers=args.workers)}
        for name, executor in executors.items():
            if args.only and name != args.only:
                continue
            out = Path(tmp) / name
            t0 = time.perf_counter()
            run(
                RunConfig(
                    dataset="synthetic",
                    root=root,
                    scenes=tuple(f"{w}-{c}" for w, c in SCENES),
                    localizers=LOCALIZERS,
                    out=out,
                    workdir=Path(tmp) / f"cache-{name}",
                ),
                executor,
            )
            walls[name] = time.perf_counter() - t0
            print(f"{name:>6}: {walls[name]:.1f} s wall for 12 jobs", flush=True)
        if args.only:
            return 0
        medians = [
            read_csv(Path(tmp) / n / "metrics.csv").set_index(["scene", "localizer"])[MEDIANS]
            for n in ("serial", "ray")
        ]
        serial, ray = (m.sort_index() for m in medians)
        same = serial.equals(ray)
        if not same:
            differ = (serial != ray).any(axis=1)
            print("cells that differ (serial, then ray):")
            print(serial[differ].to_string(float_format=repr))
            print(ray[differ].to_string(float_format=repr))
    print(
        f"ray with {args.workers} workers is {walls['serial'] / walls['ray']:.2f}x the serial "
        f"speed; medians identical: {same}"
    )
    return 0 if same else 1
