"""The watchdog of a run's local Ray instance: when the process that started the
instance is gone, however it ended (``kill -9`` included), the instance goes too.

Usage: ``python -I reaper.py FOLDER DRIVER_PID`` (``FOLDER``: the instance's ``_temp_dir``),
started by :class:`locbench.executors.RayExecutor` with its stdin a pipe from the
driver; end of file there ends the instance. Why Ray's own fate sharing does not
suffice: docs/clusters.md.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import sys
import time
from collections.abc import Iterable
from pathlib import Path


def instance_processes(folder: str | Path, spare: Iterable[int] = ()) -> list[int]:
    """PIDs of the processes of the Ray instance in ``folder``: those that hold a file
    under it open (every Ray process writes its logs there, the driver too), run from it
    or name it on their command line; not this process, nor those in ``spare``."""
    root = os.path.realpath(folder)
    skip = {os.getpid(), *spare}

    def under(path: str) -> bool:
        return path == root or path.startswith(root + "/")

    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) in skip:
            continue
        try:
            words = (proc / "cmdline").read_bytes().decode(errors="replace").split("\0")
            links = [proc / "cwd", *(proc / "fd").iterdir()]
        except OSError:  # gone, or not ours to read
            continue
        if any(under(part) for word in words for part in word.split("=")):
            pids.append(int(proc.name))
            continue
        for link in links:
            try:
                target = os.readlink(link)
            except OSError:
                continue
            if under(target):
                pids.append(int(proc.name))
                break
    return pids


def reap(folder: str | Path, driver: int, timeout_s: float = 30.0) -> None:
    """Kill every process of the instance in ``folder`` but its ``driver`` (until none is
    left, or ``timeout_s``), then remove ``folder``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pids = instance_processes(folder, spare=(driver,))
        if not pids:
            break
        for pid in pids:
            with contextlib.suppress(OSError):  # already gone
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.2)
    shutil.rmtree(folder, ignore_errors=True)


def main(argv: list[str]) -> None:
    """Wait for end of file on stdin, then :func:`reap` the folder ``argv[1]`` of the
    driver ``argv[2]`` (a PID: spared, as it holds its own log files there, in case it
    is the one that closed stdin)."""
    while sys.stdin.buffer.read(4096):
        pass
    reap(argv[1], int(argv[2]))


if __name__ == "__main__":
    main(sys.argv)
