"""The facts of the machine a run is made on: its device, its platform, the package versions.

:func:`resolve_device` turns ``--device`` into the device this machine gives (``auto``
is ``cuda`` when torch sees a GPU, else ``cpu``); :func:`machine_info` and
:func:`package_versions` are what a run's ``run.json`` and a study's ``study.json``
record of where and with what it ran.
"""

from __future__ import annotations

import glob
import os
import platform
import sys
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from locbench import __version__
from locbench.errors import ConfigError

TRACKED_PACKAGES = (
    "numpy",
    "scipy",
    "pandas",
    "torch",
    "torchvision",
    "pycolmap",
    "opencv-contrib-python-headless",
    "matplotlib",
)


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when torch sees a GPU here, else ``cpu``; ``cpu`` and ``cuda``
    as given (whether a ``cuda`` job gets a GPU is the executor's to say: see
    :meth:`locbench.runner.Runner.plan`).

    Raises:
        ConfigError: ``device`` is none of ``auto``, ``cpu``, ``cuda`` (names ``--device``).
    """
    if device not in ("auto", "cpu", "cuda"):
        raise ConfigError(f"option --device: expected auto, cpu or cuda, got {device!r}")
    if device != "auto":
        return device
    if not glob.glob("/dev/nvidia*"):
        return "cpu"  # no NVIDIA device node: skip importing torch just to learn that
    try:
        import torch
    except ImportError:
        return "cpu"
    return "cuda" if torch.cuda.is_available() else "cpu"


def machine_info(device: str) -> dict[str, Any]:
    """Platform, processor, CPU count, Python version and ``device``; with ``cuda``, the
    name of GPU 0 too."""
    info = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "device": device,
    }
    if device == "cuda":
        import torch

        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def package_versions() -> dict[str, str]:
    """locbench's version and each of :data:`TRACKED_PACKAGES`' (``not installed`` when
    it is not)."""
    out = {"locbench": __version__}
    for name in TRACKED_PACKAGES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out
