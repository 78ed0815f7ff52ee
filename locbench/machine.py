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
import resource
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import IO, Any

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


def peak_memory_mb() -> float:
    """This process's peak resident memory since it started its program, MB (2**20 bytes).

    Linux's ``VmHWM`` (the high-water mark of this program's address space). Not
    ``getrusage``'s ``ru_maxrss``: a child keeps the peak of the process it was forked
    from across ``exec``, so a small child of a large parent would report the parent's
    peak. Elsewhere ``ru_maxrss`` (kilobytes on Linux and the BSDs, bytes on macOS).
    """
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024  # kB
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024


@dataclass(frozen=True)
class ChildRun:
    """How a child process ran: its exit status, wall and CPU seconds (user + system),
    and ``getrusage``'s ``ru_maxrss`` in MB (which also counts the resident memory its
    parent had when it forked: see :func:`peak_memory_mb`)."""

    status: int
    wall_s: float
    cpu_s: float
    max_rss_mb: float


def run_child(command: Sequence[str], stdout: int | IO[Any] | None = None) -> ChildRun:
    """Run ``command`` to its end (``stdout`` as for :class:`subprocess.Popen`) and
    measure it (Linux and the BSDs: ``ru_maxrss`` in kilobytes)."""
    start = time.perf_counter()
    child = subprocess.Popen(list(command), stdout=stdout)
    _, status, usage = os.wait4(child.pid, 0)
    return ChildRun(
        status=os.waitstatus_to_exitcode(status),
        wall_s=time.perf_counter() - start,
        cpu_s=usage.ru_utime + usage.ru_stime,
        max_rss_mb=usage.ru_maxrss / 1024,
    )
