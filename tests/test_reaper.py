"""The local Ray instance's watchdog (locbench/reaper.py), run as RayExecutor runs it,
on stand-in processes: one holding a log file in the instance's folder open, one
running from it, one naming it on its command line, the spared driver, a stranger."""

import subprocess
import sys
import time
from pathlib import Path

import locbench.reaper as reaper

HOLD = (
    "import sys, time; f = open(sys.argv[1], 'w') if len(sys.argv) > 1 else None; time.sleep(120)"
)


def _start(*args, cwd=None):
    return subprocess.Popen([sys.executable, "-c", HOLD, *map(str, args)], cwd=cwd)


def test_end_of_file_kills_the_instances_processes_and_removes_its_folder(tmp_path):
    folder = tmp_path / "locbench-ray-x"
    (folder / "session" / "logs").mkdir(parents=True)
    # a folder whose name only begins with the instance's is another's
    (tmp_path / "locbench-ray-xy").mkdir()
    log = _start(folder / "session" / "logs" / "raylet.out")
    cwd = _start(cwd=folder / "session")
    named = subprocess.Popen(
        [sys.executable, "-c", "import time; time.sleep(120)", f"--temp-dir={folder}"]
    )
    driver = _start(folder / "session" / "logs" / "driver.log")
    stranger = _start(tmp_path / "locbench-ray-xy" / "other.log")
    everyone = (log, cwd, named, driver, stranger)
    try:
        deadline = time.time() + 60  # the stand-ins have opened their files
        while len(reaper.instance_processes(folder, spare=[driver.pid])) < 3:
            assert time.time() < deadline
            time.sleep(0.1)
        assert sorted(reaper.instance_processes(folder, spare=[driver.pid])) == sorted(
            p.pid for p in (log, cwd, named)
        )
        watchdog = subprocess.Popen(
            [sys.executable, "-I", str(Path(reaper.__file__)), str(folder), str(driver.pid)],
            stdin=subprocess.PIPE,
        )
        watchdog.stdin.close()  # as when the driver ends
        assert watchdog.wait(timeout=60) == 0
        for process in (log, cwd, named):
            assert process.wait(timeout=10) == -9
        assert driver.poll() is None and stranger.poll() is None
        assert not folder.exists() and (tmp_path / "locbench-ray-xy").exists()
    finally:
        for process in everyone:
            process.kill()
            process.wait()
