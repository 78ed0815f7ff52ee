"""``locbench generate synthetic``: write one synthetic scene explicitly."""

from __future__ import annotations

import argparse
from pathlib import Path

from locbench.datasets.synthetic.generator import (
    CAMERAS,
    SyntheticConfig,
    generate_scene,
    parse_camera,
)
from locbench.datasets.synthetic.world import WORLDS
from locbench.errors import LocbenchError

_DEFAULTS = SyntheticConfig()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``locbench generate synthetic``."""
    parser.add_argument("--world", required=True, help=f"one of {', '.join(WORLDS)}")
    parser.add_argument(
        "--camera",
        required=True,
        help=f"one of {', '.join(CAMERAS)} (or perspective-<fov>, fisheye-<fov>)",
    )
    parser.add_argument("--out", required=True, type=Path, help="scene folder to write")
    parser.add_argument(
        "--fov", type=float, help="override the camera's horizontal field of view (degrees)"
    )
    parser.add_argument("--seed", type=int, default=_DEFAULTS.seed)
    parser.add_argument("--width", type=int, default=_DEFAULTS.width)
    parser.add_argument("--height", type=int, default=_DEFAULTS.height)
    parser.add_argument(
        "--supersample",
        type=int,
        default=_DEFAULTS.supersample,
        help="anti-aliasing samples per pixel along each axis (1 = none)",
    )
    parser.add_argument("--train-sequences", type=int, default=_DEFAULTS.train_sequences)
    parser.add_argument("--train-frames", type=int, default=_DEFAULTS.train_frames)
    parser.add_argument("--test-sequences", type=int, default=_DEFAULTS.test_sequences)
    parser.add_argument("--test-frames", type=int, default=_DEFAULTS.test_frames)
    parser.add_argument(
        "--frame-spacing",
        type=float,
        default=None,
        metavar="M",
        help="metres between training frames (default: the world's)",
    )
    parser.add_argument(
        "--occluder",
        action="store_true",
        help="a car (indoors a person) crosses in front of every test walk",
    )
    parser.add_argument("--occluder-frames", type=int, default=_DEFAULTS.occluder_frames)
    parser.add_argument(
        "--illumination-change",
        action="store_true",
        help="light the test walks differently from the training walks",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> SyntheticConfig:
    config = SyntheticConfig(
        seed=args.seed,
        width=args.width,
        height=args.height,
        supersample=args.supersample,
        train_sequences=args.train_sequences,
        train_frames=args.train_frames,
        test_sequences=args.test_sequences,
        test_frames=args.test_frames,
        frame_spacing_m=args.frame_spacing,
        occluder=args.occluder,
        occluder_frames=args.occluder_frames,
        illumination_change=args.illumination_change,
    )
    config.validate()
    return config


def camera_name(args: argparse.Namespace) -> str:
    """The camera name, with ``--fov`` applied; validated (LocbenchError names the option)."""
    name = args.camera
    if args.fov is not None:
        kind = name.split("-", 1)[0]
        if kind not in ("perspective", "fisheye"):
            raise LocbenchError(f"--camera {name!r}: unknown camera (known: {', '.join(CAMERAS)})")
        if args.fov <= 0:
            raise LocbenchError(f"--fov: must be positive (got {args.fov:g})")
        name = f"{kind}-{args.fov:g}"
    parse_camera(name, max(args.width, 8), max(args.height, 8))
    return name


def run(args: argparse.Namespace) -> int:
    """Generate the scene; returns the exit code (errors raise LocbenchError)."""
    if args.world not in WORLDS:
        raise LocbenchError(f"--world {args.world!r}: unknown world (known: {', '.join(WORLDS)})")
    camera = camera_name(args)
    config = config_from_args(args)
    out = generate_scene(args.out, args.world, camera, config, progress=not args.no_progress)
    print(out)
    return 0
